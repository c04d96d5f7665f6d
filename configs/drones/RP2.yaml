# RP2: physical SpaceDrone (agent 3; flew the formation test of 3.3 with M1 and RP1, not the 4-agent lab swarm), Pixhawk on the Pi's UART,
# pose from OptiTrack (rigid body "RP2" in Motive, Y-up), forwarded to PX4 as vision.
# Install on its Pi: scripts/install-service configs/drones/RP2.yaml
agent: {id: 3, name: RP2, slot: 2}
swarm: {name: spacedrones, members: [1, 2, 3]}
scenario: ../scenarios/lab-formation-flight.yaml   # 3.3: M1, RP1, RP2 on a rotating circle
autopilot: {url: "serial:///dev/ttyAMA0:921600", system_id: 3}
pose:
  source: mocap
  mocap:
    server_address: 192.168.1.10        # the Motive PC
    local_address: 192.168.1.13           # this Pi on the lab network
    multicast_group: 239.255.42.99
    rigid_body_name: RP2
    up_axis: y
    forward_to_autopilot: true
mesh:
  listen: ["tcp/192.168.1.13:7447"]
  connect: ["tcp/192.168.1.11:7447", "tcp/192.168.1.12:7447"]
flight: {altitude_m: 1.0, mission_timeout_s: 180}
control: {rate_hz: 20}
failsafe: {pose_stale_hold_s: 0.5, pose_stale_land_s: 3.0, link_lost_s: 1.5,
           neighbours_lost_hold_s: 3.0, watchdog_periods: 3, on_sigterm: land}
start: {barrier_timeout_s: 120, wait_for_command: true}
records: {directory: /var/lib/companion/records}
