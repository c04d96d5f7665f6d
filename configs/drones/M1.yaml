# M1: physical SpaceDrone (agent 1 of the thesis' lab swarm), Pixhawk on the Pi's UART,
# pose from OptiTrack (rigid body "M1" in Motive, Y-up), forwarded to PX4 as vision.
# Install on its Pi: scripts/install-service configs/drones/M1.yaml
agent: {id: 1, name: M1, slot: 0}
swarm: {name: spacedrones, members: [1, 2, 4, 5]}
scenario: ../scenarios/lab-1.yaml     # the lab (Table 6 room), one obstacle; lab-0/2/3 for the others
autopilot: {url: "serial:///dev/ttyAMA0:921600", system_id: 1}
pose:
  source: mocap
  mocap:
    server_address: 192.168.1.10        # the Motive PC
    local_address: 192.168.1.11           # this Pi on the lab network
    multicast_group: 239.255.42.99
    rigid_body_name: M1
    up_axis: y
    forward_to_autopilot: true
mesh:
  listen: ["tcp/192.168.1.11:7447"]
  connect: ["tcp/192.168.1.12:7447"]
flight: {altitude_m: 1.0, mission_timeout_s: 180}
control: {rate_hz: 20}
failsafe: {pose_stale_hold_s: 0.5, pose_stale_land_s: 3.0, link_lost_s: 1.5,
           neighbours_lost_hold_s: 3.0, watchdog_periods: 3, on_sigterm: land}
start: {barrier_timeout_s: 120, wait_for_command: true}
records: {directory: /var/lib/companion/records}
