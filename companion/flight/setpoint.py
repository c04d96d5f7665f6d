"""What one offboard setpoint says: horizontal velocity, where that velocity has taken the
vehicle, and the altitude to hold.

PX4 does not hold an altitude on velocity-only setpoints with vz = 0: its estimate of height
(GPS height by default) wanders, and a zero vertical velocity follows the wander. So once the
altitude target is known, every setpoint is a mixed one: position (NaN, NaN, down) and
velocity (north, east, 0). PX4's position controller treats a NaN position axis as "velocity
only" and adds a position correction on the axes that have one (PositionControl: the velocity
setpoint is the feed-forward plus the position error times the gain where the position is a
number), so the vehicle flies the velocity horizontally and holds the target height. The SITL
stub flies the same mixed setpoint the same way.

Horizontally the same position correction holds the vehicle on its commanded track
(:class:`HorizontalHold`): PX4 flies its *estimate* of velocity, and with GPS-grade estimation
that estimate is off by a slowly wandering bias, so a velocity-only vehicle drifts with it and a
commanded zero never rests. The commanded velocity integrated over time is where the law means
the vehicle to be; sent as the position beside the velocity feed-forward, PX4's position loop
takes the bias out. The integrated track stays within a short lead of the vehicle, so that the
correction can never outweigh the law (a reversal, a vehicle that cannot keep up). A failsafe's
zero (hold, the watchdog) goes out without the track: a stop must not pull the vehicle back to
where the command stopped while its brakes carried it on.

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
    """One setpoint in PX4's local NED: ``down_m`` None = velocity only (no altitude target),
    ``north_m``/``east_m`` None = velocity only horizontally (no track to hold)."""

    north_m_s: float
    east_m_s: float
    down_m_s: float
    down_m: float | None
    yaw_deg: float
    north_m: float | None = None
    east_m: float | None = None

    @property
    def position_ned(self) -> tuple[float, float, float] | None:
        """(north, east, down) [m] for MAVSDK's PositionNedYaw, or None for velocity only."""
        has_track = self.north_m is not None and self.east_m is not None
        if self.down_m is None and not has_track:
            return None
        north, east = (self.north_m, self.east_m) if has_track else (math.nan, math.nan)
        return (north, east, math.nan if self.down_m is None else self.down_m)


def compose(north_m_s: float, east_m_s: float, down_m_s: float, down_target_m: float | None,
            yaw_deg: float, track_ne: tuple[float, float] | None = None) -> OffboardSetpoint:
    """The setpoint for a velocity [m/s, NED] at the altitude target [m, local NED down], on
    the horizontal track ``track_ne`` [m, local NED] (None: velocity only horizontally).

    With a target, the vertical velocity is the target's business: its feed-forward is zero.
    """
    for name, v in (("north", north_m_s), ("east", east_m_s), ("down", down_m_s)):
        if not math.isfinite(v):
            raise ValueError(f"non-finite {name} velocity {v!r}")
    north_m = east_m = None
    if track_ne is not None:
        if not all(math.isfinite(x) for x in track_ne):
            raise ValueError(f"non-finite horizontal track {track_ne!r} m (local NED)")
        north_m, east_m = float(track_ne[0]), float(track_ne[1])
    if down_target_m is None:
        return OffboardSetpoint(float(north_m_s), float(east_m_s), float(down_m_s), None, float(yaw_deg),
                                north_m, east_m)
    if not math.isfinite(down_target_m):
        raise ValueError(f"non-finite altitude target {down_target_m!r} m (local NED down)")
    return OffboardSetpoint(float(north_m_s), float(east_m_s), 0.0, float(down_target_m), float(yaw_deg),
                            north_m, east_m)


# How far the horizontal track may lead the vehicle by default [m] (the drone config's
# flight.hold_lead_m): PX4's position gain (MPC_XY_P) times it bounds the correction, small
# beside the law's speeds but enough to hold against the estimate's velocity error.
HOLD_LEAD_M = 0.25


class HorizontalHold:
    """Where the commanded horizontal velocities have taken the vehicle [m, local NED]: each
    command integrated over the time it was in force, kept within ``max_lead_m`` of the
    vehicle's estimated position (see the module docstring).

    Called from the control loop and the watchdog alike (under the setpoint gate's lock).
    ``max_lead_m`` 0 switches the track off: velocity-only setpoints horizontally.
    """

    def __init__(self, max_lead_m: float) -> None:
        if not (math.isfinite(max_lead_m) and max_lead_m >= 0.0):
            raise ValueError(f"hold lead must be a finite number >= 0 [m], got {max_lead_m!r}")
        self.max_lead_m = float(max_lead_m)
        self.reset()

    def reset(self) -> None:
        """Forget the track: the next command starts it where the vehicle is."""
        self._track: tuple[float, float] | None = None
        self._velocity = (0.0, 0.0)
        self._t: float | None = None

    def advance(self, north_m_s: float, east_m_s: float, now: float,
                here_ne: tuple[float, float] | None) -> tuple[float, float] | None:
        """The track at ``now`` for the command (north, east) [m/s] that starts now, the vehicle
        estimated at ``here_ne`` [m] (None: not known yet, no track)."""
        if self.max_lead_m == 0.0 or here_ne is None or not all(math.isfinite(x) for x in here_ne):
            self.reset()
            return None
        if self._track is None or self._t is None:
            north, east = here_ne
        else:
            dt = max(now - self._t, 0.0)  # the previous command was in force until now
            north = self._track[0] + self._velocity[0] * dt
            east = self._track[1] + self._velocity[1] * dt
        lead_n, lead_e = north - here_ne[0], east - here_ne[1]
        lead = math.hypot(lead_n, lead_e)
        if lead > self.max_lead_m:
            scale = self.max_lead_m / lead
            north, east = here_ne[0] + lead_n * scale, here_ne[1] + lead_e * scale
        self._track = (north, east)
        self._velocity = (float(north_m_s), float(east_m_s))
        self._t = now
        return self._track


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
