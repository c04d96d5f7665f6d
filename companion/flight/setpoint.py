"""What one offboard setpoint says: horizontal velocity, and the altitude to hold.

PX4 does not hold an altitude on velocity-only setpoints with vz = 0: its estimate of height
(GPS height by default) wanders, and a zero vertical velocity follows the wander. So once the
altitude target is known, every setpoint is a mixed one: position (NaN, NaN, down) and
velocity (north, east, 0). PX4's position controller treats a NaN position axis as "velocity
only" and adds a position correction on the axes that have one (PositionControl: the velocity
setpoint is the feed-forward plus the position error times the gain where the position is a
number), so the vehicle flies the velocity horizontally and holds the target height. The SITL
stub flies the same mixed setpoint the same way.

The NaN here is a *position* component that PX4 reads as "not controlled"; a velocity is never
NaN (companion.flight.gate refuses one before it gets here).
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class OffboardSetpoint:
    """One setpoint in PX4's local NED: ``down_m`` None = velocity only (no altitude target)."""

    north_m_s: float
    east_m_s: float
    down_m_s: float
    down_m: float | None
    yaw_deg: float

    @property
    def position_ned(self) -> tuple[float, float, float] | None:
        """(north, east, down) [m] for MAVSDK's PositionNedYaw, or None for velocity only."""
        return None if self.down_m is None else (math.nan, math.nan, self.down_m)


def compose(north_m_s: float, east_m_s: float, down_m_s: float, down_target_m: float | None,
            yaw_deg: float) -> OffboardSetpoint:
    """The setpoint for a velocity [m/s, NED] at the altitude target [m, local NED down].

    With a target, the vertical velocity is the target's business: its feed-forward is zero.
    """
    for name, v in (("north", north_m_s), ("east", east_m_s), ("down", down_m_s)):
        if not math.isfinite(v):
            raise ValueError(f"non-finite {name} velocity {v!r}")
    if down_target_m is None:
        return OffboardSetpoint(float(north_m_s), float(east_m_s), float(down_m_s), None, float(yaw_deg))
    if not math.isfinite(down_target_m):
        raise ValueError(f"non-finite altitude target {down_target_m!r} m (local NED down)")
    return OffboardSetpoint(float(north_m_s), float(east_m_s), 0.0, float(down_target_m), float(yaw_deg))


def altitude_target_down(home_down_m: float, altitude_m: float) -> float:
    """Local NED down of ``altitude_m`` above home, home being at ``home_down_m`` [m]."""
    if not (math.isfinite(home_down_m) and math.isfinite(altitude_m)):
        raise ValueError(f"altitude target from home down {home_down_m!r} m and altitude {altitude_m!r} m")
    return home_down_m - altitude_m


class HomeDown:
    """Home's local NED down [m], from pairs of local down and height above home.

    The two come in different messages (LOCAL_POSITION_NED, GLOBAL_POSITION_INT): a pair is
    taken only when they arrived within ``max_skew_s`` of each other and the vehicle moves
    vertically slower than ``max_climb_m_s`` (in a climb the skew would bias every pair the same
    way). The estimate is the median of the last ``samples`` pairs, so GPS height noise and
    an odd pair do not move it.
    """

    def __init__(self, samples: int = 50, max_skew_s: float = 0.1, max_climb_m_s: float = 0.2) -> None:
        self._pairs: deque[float] = deque(maxlen=samples)
        self.max_skew_s = max_skew_s
        self.max_climb_m_s = max_climb_m_s

    def add(self, down_m: float, down_t: float, relative_alt_m: float, relative_alt_t: float,
            climb_m_s: float | None) -> float | None:
        """Offer a pair; returns the estimate (None before the first pair)."""
        usable = (climb_m_s is not None and abs(climb_m_s) < self.max_climb_m_s
                  and abs(relative_alt_t - down_t) <= self.max_skew_s
                  and math.isfinite(down_m) and math.isfinite(relative_alt_m))
        if usable:
            self._pairs.append(down_m + relative_alt_m)
        return self.estimate

    @property
    def estimate(self) -> float | None:
        return statistics.median(self._pairs) if self._pairs else None
