"""`companion swarm`: fly a virtual swarm on one machine (SITL world + one agent process each).

Modules: `ports` (unique loopback ports), `procs` (child processes in their own groups, always
ended), `table` (live view), `trajectory` (observed tracks and path comparison), `configs`
(drone configs generated from a scenario), `observer` (the launcher's mesh session),
`launcher` (the supervisor that ties them together), `cli`.
"""
