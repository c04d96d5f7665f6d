"""How closely a vehicle imitates a real PX4 SIH instance where the stub is simpler by default.

The stub's defaults are fast and exact, so that tests fly whole swarms in seconds. A real
PX4 v1.16 SIH differs where an agent can notice (``scripts/px4-vs-stub`` measures it; the
table in ``sitl/README.md``). Each difference can be switched on, per vehicle
(``autopilot:`` in a vehicles file) or for all (``sitl --px4-timings``, ``--px4-like``, ...):

- ``timings: px4``: PX4's pace: motors spool up for ``PX4_SPOOL_UP_S`` after arming and
  after the takeoff command; the takeoff climb speed ramps up over MPC_TKO_RAMP_T and the
  takeoff is done within NAV_MC_ALT_RAD of its altitude (the hold climbs the rest); an
  offboard velocity setpoint is reached horizontally with a first-order lag of
  ``PX4_OFFBOARD_LAG_S`` (SIH answers that slowly); the landing crawls the last
  MPC_LAND_ALT3 at MPC_LAND_CRWL (SIH has a distance sensor); the land detector needs
  ``PX4_LAND_DETECT_S`` to declare a touchdown (auto-disarm counts from then); after an
  auto-disarm the mode reads the one before takeoff/landing again (PX4 shows OFFBOARD).
- ``heartbeat_on_change: false``: no extra heartbeat on a mode or arming change: a change
  shows in the next 1 Hz heartbeat, up to a second later.
- ``acks_to_sender: true``: a COMMAND_ACK goes only to the address the command came from,
  not to the GCS link as well.
- ``gps_height_noise_m``: the estimate's height error, slow and random-walk-like as an EKF
  fusing SIH's noisy GPS altitude (height reference GPS) makes it: the ground reads a few
  decimetres off zero and home is not at z = 0 (:mod:`sitl.estimator`).
- ``ekf_position_noise_m``: the same for the horizontal position.
- ``ekf_velocity_noise_mps``: the same for the horizontal velocity estimate, which PX4 flies:
  a velocity setpoint then moves the truth off by the error, and a vehicle commanded to stand
  still drifts unless the setpoint also holds a position.
- ``streams: px4``: PX4's extra streams on the API link (HIGHRES_IMU, ATTITUDE_QUATERNION,
  ODOMETRY, ALTITUDE, ...): about PX4's message and byte rates (measured in sitl/README.md).

The vehicle flies its estimate, as PX4 does: a position hold holds the estimate still, so
with estimator noise the truth wanders by the error; a velocity setpoint with vz = 0 holds
no height at all, and the reported height wanders.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

__all__ = ["AutopilotProfile", "PX4_LIKE", "PX4_SPOOL_UP_S", "PX4_LAND_DETECT_S", "PX4_OFFBOARD_LAG_S"]

PX4_SPOOL_UP_S = 3.0       # SIH: armed -> climbing (COM_SPOOLUP_TIME, the takeoff idle and thrust build-up)
PX4_LAND_DETECT_S = 1.5    # touchdown -> land detector says landed (maybe-landed, then landed)
PX4_OFFBOARD_LAG_S = 1.5   # SIH's horizontal answer to an offboard velocity setpoint (first order)
STUB_SPOOL_UP_S = 0.5


@dataclass(frozen=True)
class AutopilotProfile:
    """One vehicle's choices (see the module docstring); the defaults are the fast stub."""

    timings: str = "stub"                 # "stub" | "px4"
    heartbeat_on_change: bool = True
    acks_to_sender: bool = False
    gps_height_noise_m: float = 0.0       # stationary standard deviation of the height error [m]
    ekf_position_noise_m: float = 0.0     # the same, each horizontal axis [m]
    ekf_velocity_noise_mps: float = 0.0   # the same for the horizontal velocity estimate [m/s]
    streams: str = "stub"                 # "stub" | "px4"

    def __post_init__(self) -> None:
        if self.timings not in ("stub", "px4"):
            raise ValueError(f"autopilot timings must be 'stub' or 'px4', got {self.timings!r}")
        if self.streams not in ("stub", "px4"):
            raise ValueError(f"autopilot streams must be 'stub' or 'px4', got {self.streams!r}")
        for name in ("gps_height_noise_m", "ekf_position_noise_m", "ekf_velocity_noise_mps"):
            v = getattr(self, name)
            unit = "m/s" if name.endswith("mps") else "m"
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
                raise ValueError(f"autopilot {name} must be a finite number >= 0 [{unit}], got {v!r}")
        for name in ("heartbeat_on_change", "acks_to_sender"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"autopilot {name} must be true or false, got {getattr(self, name)!r}")

    @property
    def px4_timings(self) -> bool:
        return self.timings == "px4"

    @property
    def spool_up_s(self) -> float:
        return PX4_SPOOL_UP_S if self.px4_timings else STUB_SPOOL_UP_S

    @property
    def land_detect_s(self) -> float:
        return PX4_LAND_DETECT_S if self.px4_timings else 0.0

    @staticmethod
    def from_dict(d: dict, base: "AutopilotProfile | None" = None) -> "AutopilotProfile":
        """From a mapping with the field names above, on top of ``base`` (unknown keys: error)."""
        known = {f.name for f in fields(AutopilotProfile)}
        extra = set(d) - known
        if extra:
            raise ValueError(f"unknown autopilot keys {sorted(extra)}; known: {sorted(known)}")
        b = base or AutopilotProfile()
        return AutopilotProfile(**{**{k: getattr(b, k) for k in known}, **d})


# ``--px4-like``: everything at once, noise as measured on PX4 v1.16 SIH (sitl/README.md).
PX4_LIKE = AutopilotProfile(timings="px4", heartbeat_on_change=False, acks_to_sender=True,
                            gps_height_noise_m=0.3, ekf_position_noise_m=0.2,
                            ekf_velocity_noise_mps=0.2, streams="px4")
