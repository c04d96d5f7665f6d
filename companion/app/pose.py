"""Pose sources of the agent: where "my position" comes from.

- :class:`AutopilotPose`: the autopilot's own LOCAL_POSITION_NED (virtual drones on the SITL
  stub, or a drone that localises itself). World frame via companion.frames in the flight edge.
- :class:`MocapPose`: this drone's OptiTrack rigid body (NatNet), Motive axes mapped to the world
  by configuration; each frame is forwarded to PX4 as a vision estimate when configured, and
  the rigid bodies named in ``sensing.obstacles_from_mocap`` become sensed obstacles.
"""

from __future__ import annotations

import logging

import numpy as np

from companion.app.ports import PoseSample

log = logging.getLogger("companion.pose")

MOCAP_OBSTACLE_ID_BASE = 1000  # obstacle ids of mocap bodies: 1000 + index in the config list


class AutopilotPose:
    """Position from the flight edge's telemetry (``flight.telemetry.position``, world [m])."""

    def __init__(self, flight) -> None:
        self._flight = flight

    def open(self) -> None:
        pass

    def close(self) -> None:
        pass

    def latest(self) -> PoseSample | None:
        tel = self._flight.telemetry
        if tel.position is None or tel.position_t is None:
            return None
        return PoseSample(np.asarray(tel.position, dtype=float).copy(), tel.position_t)

    def obstacles(self) -> list[tuple[int, np.ndarray]]:
        return []
