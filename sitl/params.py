"""The stub's parameter table: real PX4 (v1.16) names and defaults, for those that change
what the stub does, plus a few that MAVSDK or a ground station commonly read.

PX4 sends INT32 parameters "bytewise" (the int's four bytes reinterpreted as the float
field of PARAM_VALUE, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), and MAVSDK decodes
them that way for PX4; :func:`encode_value` / :func:`decode_value` do the same.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

__all__ = ["ParamDef", "PX4_PARAMS", "ParamTable", "encode_value", "decode_value",
           "MAV_PARAM_TYPE_INT32", "MAV_PARAM_TYPE_REAL32"]

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9


@dataclass(frozen=True)
class ParamDef:
    name: str
    default: float | int
    kind: int  # MAV_PARAM_TYPE_INT32 or MAV_PARAM_TYPE_REAL32
    used_for: str  # what the stub does with it ("" = reported only)
    lo: float = -math.inf
    hi: float = math.inf


_I, _F = MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32

PX4_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("COM_OF_LOSS_T", 1.0, _F, "offboard setpoint timeout before COM_OBL_RC_ACT [s]", 0.0, 60.0),
    ParamDef("COM_OBL_RC_ACT", 0, _I, "offboard-loss action: 0 Position, 1 Altitude, 2 Stabilized (both as "
             "Position here), 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm", 0, 7),
    ParamDef("COM_DISARM_LAND", 2.0, _F, "auto-disarm this long after landing [s] (<=0: never)", -1.0, 20.0),
    ParamDef("COM_DISARM_PRFLT", 10.0, _F, "auto-disarm if armed on the ground without taking off [s] (<=0: never)",
             -1.0, 20.0),
    ParamDef("MIS_TAKEOFF_ALT", 2.5, _F, "takeoff altitude above home when NAV_TAKEOFF has no altitude [m]", 0.0, 80.0),
    ParamDef("MPC_XY_VEL_MAX", 12.0, _F, "horizontal speed limit, every mode [m/s]", 0.0, 20.0),
    ParamDef("MPC_XY_CRUISE", 5.0, _F, "horizontal speed for position setpoints and RTL [m/s]", 3.0, 20.0),
    ParamDef("MPC_ACC_HOR", 3.0, _F, "horizontal acceleration limit in auto modes [m/s^2]", 2.0, 15.0),
    ParamDef("MPC_ACC_HOR_MAX", 5.0, _F, "horizontal acceleration limit in offboard (PX4: tilt-limited) [m/s^2]",
             2.0, 15.0),
    ParamDef("MPC_Z_VEL_MAX_UP", 3.0, _F, "ascent speed limit [m/s]", 0.5, 8.0),
    ParamDef("MPC_Z_VEL_MAX_DN", 1.5, _F, "descent speed limit [m/s]", 0.5, 4.0),
    ParamDef("MPC_TKO_SPEED", 1.5, _F, "takeoff climb speed [m/s]", 1.0, 5.0),
    ParamDef("MPC_TKO_RAMP_T", 3.0, _F, "takeoff: time the climb speed takes to ramp up (timings: px4 only) [s]",
             0.1, 10.0),
    ParamDef("NAV_MC_ALT_RAD", 0.8, _F, "takeoff done this close to its altitude, then hold (timings: px4 only) [m]",
             0.05, 200.0),
    ParamDef("MPC_LAND_ALT3", 1.0, _F, "landing: crawl below this height above ground (timings: px4 only) [m]",
             0.0, 10.0),
    ParamDef("MPC_LAND_CRWL", 0.3, _F, "landing: crawl speed below MPC_LAND_ALT3 (timings: px4 only) [m/s]",
             0.1, 10.0),
    ParamDef("MPC_LAND_SPEED", 0.7, _F, "landing descent speed [m/s]", 0.6, 4.0),
    ParamDef("MPC_ACC_UP_MAX", 4.0, _F, "vertical acceleration limit [m/s^2]", 1.0, 15.0),
    ParamDef("EKF2_EV_CTRL", 0, _I, "external vision aiding bitmask: bit 0 horizontal position (1) makes "
             "VISION_POSITION_ESTIMATE/ODOMETRY the position source", 0, 15),
    ParamDef("EKF2_GPS_CTRL", 7, _I, "GNSS aiding bitmask: 0 means no GPS position (needs vision)", 0, 15),
    ParamDef("EKF2_HGT_REF", 1, _I, "height reference: 0 baro, 1 GNSS, 2 range, 3 vision (reported only)", 0, 3),
    ParamDef("EKF2_EV_DELAY", 0.0, _F, "", 0.0, 300.0),
    ParamDef("EKF2_NOAID_TOUT", 5000000, _I, "vision-only: local position invalid this long after the last "
             "vision message [us]", 500000, 10000000),
    ParamDef("RTL_RETURN_ALT", 60.0, _F, "", 0.0, 150.0),
    ParamDef("NAV_DLL_ACT", 0, _I, "", 0, 6),
    ParamDef("COM_RC_IN_MODE", 3, _I, "", 0, 4),
    ParamDef("SYS_AUTOSTART", 10040, _I, ""),
    ParamDef("MAV_TYPE", 2, _I, ""),
)

_BY_NAME = {p.name: p for p in PX4_PARAMS}


def encode_value(value: float | int, kind: int) -> float:
    """The float to put in PARAM_VALUE.param_value (bytewise for INT32, as PX4 does)."""
    if kind == MAV_PARAM_TYPE_INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_value(raw: float, kind: int) -> float | int:
    """Inverse of :func:`encode_value` for a PARAM_SET's param_value."""
    if kind == MAV_PARAM_TYPE_INT32:
        return struct.unpack("<i", struct.pack("<f", raw))[0]
    return float(raw)


class ParamTable:
    """One vehicle's parameters (defaults from :data:`PX4_PARAMS`, overridable per vehicle)."""

    def __init__(self, overrides: dict[str, float | int] | None = None) -> None:
        self._values: dict[str, float | int] = {p.name: p.default for p in PX4_PARAMS}
        for name, value in (overrides or {}).items():
            self.set(name, value)

    @property
    def names(self) -> list[str]:
        return [p.name for p in PX4_PARAMS]

    def index(self, name: str) -> int:
        return self.names.index(name)

    def definition(self, name: str) -> ParamDef:
        try:
            return _BY_NAME[name]
        except KeyError:
            raise KeyError(f"unknown parameter {name!r}; the stub knows {self.names}") from None

    def get(self, name: str) -> float | int:
        self.definition(name)
        return self._values[name]

    def set(self, name: str, value: float | int) -> float | int:
        """Store a value (PX4 stores out-of-range values too, it only warns); returns it."""
        d = self.definition(name)
        if d.kind == MAV_PARAM_TYPE_INT32:
            v: float | int = int(value)
        else:
            v = float(value)
            if not math.isfinite(v):
                raise ValueError(f"parameter {name} must be finite, got {value!r}")
        self._values[name] = v
        return v

    def __getitem__(self, name: str) -> float | int:
        return self.get(name)
