"""The autopilot edge: PX4 via MAVSDK 4.x, world-frame in and out.

- :mod:`companion.flight.mavsdk_link`: :class:`MavsdkFlight` (connect, arm, takeoff, offboard
  velocity, hold, land, disarm, telemetry, vision forwarding) and why a second thread may stop it.
- :mod:`companion.flight.gate`: :class:`SetpointGate`, the locked door all setpoints pass.
- :mod:`companion.flight.setpoint`: what one setpoint says (horizontal velocity at the altitude
  target, on the track the commanded velocity has flown) and home's local height.
The world frame the edge reports in comes from the vehicle's EKF origin placed in the swarm's
world frame by :mod:`companion.geo` (PX4's azimuthal equidistant projection).
"""

from companion.flight.gate import NonFiniteVelocity, SetpointGate
from companion.flight.mavsdk_link import FlightError, MavsdkFlight, Telemetry

__all__ = ["FlightError", "MavsdkFlight", "NonFiniteVelocity", "SetpointGate", "Telemetry"]
