# Virtual agent 5 of the thesis' lab swarm (3.4): runs the same agent on a physical drone's Pi
# beside the real one, flying a vehicle of the SITL stub (sitl --vehicles 2 on that Pi:
# vehicle 1 sends MAVLink to UDP 14541 with system id 2). Pose from that vehicle's telemetry.
agent: {id: 5, name: V5, slot: 3}
swarm: {name: spacedrones, members: [1, 2, 4, 5]}
scenario: ../scenarios/lab-1.yaml     # the lab (Table 6 room), one obstacle; lab-0/2/3 for the others
autopilot: {url: "udpin://127.0.0.1:14541", system_id: 2}
pose: {source: autopilot, origin: {lat_deg: 47.397742, lon_deg: 8.545594}}   # the stub's world origin (its georeference)
mesh:
  listen: ["tcp/192.168.1.12:7448"]
  connect: ["tcp/192.168.1.11:7447", "tcp/192.168.1.12:7447", "tcp/192.168.1.11:7448"]
flight: {altitude_m: 1.0, mission_timeout_s: 180}
control: {rate_hz: 20}
failsafe: {on_sigterm: land}
start: {barrier_timeout_s: 120, wait_for_command: true}
records: {directory: /var/lib/companion/records}
