"""Telemetry streams: which messages a vehicle sends, how often, and how each is built.

Default rates are those of a PX4 v1.16 SIH instance observed on its offboard API link
(DESIGN.md section 6); SET_MESSAGE_INTERVAL changes them (interval_us -1 off, 0 default)
and REQUEST_MESSAGE sends one at once. LOCAL_POSITION_NED and GLOBAL_POSITION_INT are sent
only while the vehicle has a position estimate, as PX4 publishes no position it does not have.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from companion import frames

if TYPE_CHECKING:  # pragma: no cover
    from .vehicle import Vehicle

__all__ = ["GeoRef", "TelemetryScheduler", "DEFAULT_RATES_HZ", "PX4_STREAM_RATES_HZ", "PX4_VERSION", "vehicle_phase"]

M = mavlink2
EARTH_RADIUS_M = 6_371_000.0
PX4_VERSION = (1, 16, 0)
FAST_STREAM_S = 0.1   # default streams faster than this thin out when the world is busy
PHASE_SPREAD_S = 0.1  # vehicles' first samples are spread over at most this much (see TelemetryScheduler)
GOLDEN_FRACTION = 0.6180339887498949


@dataclass(frozen=True)
class GeoRef:
    """The global position of the world origin (PX4 SITL's default home, Zurich)."""

    lat0_deg: float = 47.397742
    lon0_deg: float = 8.545594
    alt0_m: float = 488.0

    def to_global(self, p_world) -> tuple[float, float, float]:
        """World [m] -> (lat [deg], lon [deg], altitude AMSL [m]); flat earth, fine over a room."""
        n, e, d = frames.world_to_ned(p_world)
        lat = self.lat0_deg + math.degrees(n / EARTH_RADIUS_M)
        lon = self.lon0_deg + math.degrees(e / (EARTH_RADIUS_M * math.cos(math.radians(self.lat0_deg))))
        return lat, lon, self.alt0_m - d

    def to_world(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> np.ndarray:
        n = math.radians(lat_deg - self.lat0_deg) * EARTH_RADIUS_M
        e = math.radians(lon_deg - self.lon0_deg) * EARTH_RADIUS_M * math.cos(math.radians(self.lat0_deg))
        return frames.ned_to_world(np.array([n, e, self.alt0_m - alt_amsl_m]))


DEFAULT_RATES_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 100.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 0.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    M.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    M.MAVLINK_MSG_ID_ODOMETRY: 0.0,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: 0.0,
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 0.0,
}


# ``streams: px4`` (sitl.profile): what a PX4 v1.16 SIH adds on its API link ("onboard" mode),
# so that a client meets about the same number of messages and bytes as on PX4.
PX4_STREAM_RATES_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    M.MAVLINK_MSG_ID_HIGHRES_IMU: 50.0,
    M.MAVLINK_MSG_ID_ODOMETRY: 30.0,
    M.MAVLINK_MSG_ID_ALTITUDE: 10.0,
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10.0,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 10.0,
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 10.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 10.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 8.0,
}


def _q_from_yaw(yaw: float, roll: float = 0.0, pitch: float = 0.0) -> list[float]:
    q = frames.euler_zyx_to_quat(roll, pitch, yaw)
    return [q.w, q.x, q.y, q.z]


def _heartbeat(v: "Vehicle", now: float):
    v.send_heartbeat(now)   # the vehicle sends it (and notes when), so mode-change beats count
    return None


def _sys_status(v: "Vehicle", now: float):
    sensors = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
               | M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
               | M.MAV_SYS_STATUS_SENSOR_BATTERY)
    present = enabled = health = sensors
    if v.gps_is_position_source:
        present |= M.MAV_SYS_STATUS_SENSOR_GPS
        enabled |= M.MAV_SYS_STATUS_SENSOR_GPS
        health |= M.MAV_SYS_STATUS_SENSOR_GPS
    if v.vision_is_position_source:
        present |= M.MAV_SYS_STATUS_SENSOR_VISION_POSITION
        enabled |= M.MAV_SYS_STATUS_SENSOR_VISION_POSITION
        if v.vision_fresh(now):
            health |= M.MAV_SYS_STATUS_SENSOR_VISION_POSITION
    present |= M.MAV_SYS_STATUS_PREARM_CHECK
    enabled |= M.MAV_SYS_STATUS_PREARM_CHECK
    if v.position_valid(now) and not v.armed:
        health |= M.MAV_SYS_STATUS_PREARM_CHECK
    return M.MAVLink_sys_status_message(present, enabled, health, 200, 16200, 1000 if v.armed else 50,
                                        _battery_percent(v, now), 0, 0, 0, 0, 0, 0)


def _battery_percent(v: "Vehicle", now: float) -> int:
    return max(5, 100 - int((now - v.boot_time) / 60.0))   # 1 % a minute; nothing depends on it


def _extended_sys_state(v: "Vehicle", now: float):
    return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, v.landed_state(now))


def _local_position_ned(v: "Vehicle", now: float):
    if not v.position_valid(now):
        return None
    p, vel = v.local_ned(now)
    return M.MAVLink_local_position_ned_message(v.time_boot_ms(now), *map(float, p), *map(float, vel))


def _global_position_int(v: "Vehicle", now: float):
    if not v.position_valid(now):
        return None
    pw = v.estimated_position(now)
    lat, lon, alt = v.georef.to_global(pw)
    _, vel = v.local_ned(now)
    hdg = int(round(math.degrees(v.yaw_ned) % 360.0 * 100)) % 36000
    return M.MAVLink_global_position_int_message(
        v.time_boot_ms(now), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
        int(round((pw[2] - v.home[2]) * 1000)), *(int(round(c * 100)) for c in vel), hdg)


def _attitude(v: "Vehicle", now: float):
    return M.MAVLink_attitude_message(v.time_boot_ms(now), v.roll, v.pitch, v.yaw_ned, 0.0, 0.0, 0.0)


def _attitude_quaternion(v: "Vehicle", now: float):
    return M.MAVLink_attitude_quaternion_message(v.time_boot_ms(now), *_q_from_yaw(v.yaw_ned, v.roll, v.pitch),
                                                 0.0, 0.0, 0.0,
                                                 [0.0, 0.0, 0.0, 0.0])


def _gps_raw_int(v: "Vehicle", now: float):
    usec = int(time.time() * 1e6)
    if not v.gps_is_position_source:
        return M.MAVLink_gps_raw_int_message(usec, M.GPS_FIX_TYPE_NO_GPS, 0, 0, 0, 65535, 65535, 65535, 65535, 0)
    lat, lon, alt = v.georef.to_global(v.dyn.position)
    speed = float(np.hypot(v.dyn.velocity[0], v.dyn.velocity[1]))
    _, vel = v.local_ned(now)
    cog = int(round(math.degrees(math.atan2(vel[1], vel[0])) % 360.0 * 100)) % 36000 if speed > 0.2 else 65535
    return M.MAVLink_gps_raw_int_message(usec, M.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                         int(round(alt * 1000)), 80, 120, int(round(speed * 100)), cog, 12)


def _home_position(v: "Vehicle", now: float):
    if not v.home_set:
        return None
    lat, lon, alt = v.georef.to_global(v.home)
    x, y, z = frames.world_to_ned(v.home)
    return M.MAVLink_home_position_message(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                                           float(x), float(y), float(z), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                           int(time.time() * 1e6))


def _gps_global_origin(v: "Vehicle", now: float):
    """The EKF origin: the stub's local NED is the world's, so it is the georeference itself."""
    if not v.position_valid(now):
        return None                      # PX4: no origin before the estimator has a position
    g = v.georef
    return M.MAVLink_gps_global_origin_message(int(round(g.lat0_deg * 1e7)), int(round(g.lon0_deg * 1e7)),
                                               int(round(g.alt0_m * 1000)), int(time.time() * 1e6))


def _battery_status(v: "Vehicle", now: float):
    cells = [4050] * 4 + [65535] * 6
    return M.MAVLink_battery_status_message(0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 32767, cells,
                                            1000 if v.armed else 50, -1, -1, _battery_percent(v, now))


def _vfr_hud(v: "Vehicle", now: float):
    vel = v.dyn.velocity
    speed = float(np.hypot(vel[0], vel[1]))
    heading = int(round(math.degrees(v.yaw_ned))) % 360
    return M.MAVLink_vfr_hud_message(speed, speed, heading, 50 if v.armed and not v.on_ground else 0,
                                     float(v.dyn.position[2] + v.georef.alt0_m), float(vel[2]))


def _system_time(v: "Vehicle", now: float):
    return M.MAVLink_system_time_message(int(time.time() * 1e6), v.time_boot_ms(now))


def _odometry(v: "Vehicle", now: float):
    if not v.position_valid(now):
        return None
    p, vel = v.local_ned(now)
    c, s = math.cos(v.yaw_ned), math.sin(v.yaw_ned)
    v_body = [c * vel[0] + s * vel[1], -s * vel[0] + c * vel[1], float(vel[2])]
    nan21 = [math.nan] + [0.0] * 20
    return M.MAVLink_odometry_message(int((now - v.boot_time) * 1e6), M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD,
                                      *map(float, p), _q_from_yaw(v.yaw_ned, v.roll, v.pitch), *v_body, 0.0, 0.0, 0.0,
                                      nan21, nan21, 0, M.MAV_ESTIMATOR_TYPE_NAIVE, 100)


def _highres_imu(v: "Vehicle", now: float):
    usec = int((now - v.boot_time) * 1e6)
    return M.MAVLink_highres_imu_message(usec, 0.0, 0.0, -9.81, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4,
                                         1013.0 - 0.12 * float(v.dyn.position[2]), 0.0,
                                         float(v.dyn.position[2] + v.georef.alt0_m), 25.0, 0x1FFF, 0)


def _altitude(v: "Vehicle", now: float):
    p = v.estimated_position(now)
    amsl = float(p[2] + v.georef.alt0_m)
    return M.MAVLink_altitude_message(int((now - v.boot_time) * 1e6), amsl, amsl, float(p[2]),
                                      float(p[2] - v.home[2]), float(p[2] - v.ground_z), math.nan)


def _attitude_target(v: "Vehicle", now: float):
    return M.MAVLink_attitude_target_message(v.time_boot_ms(now), 0, _q_from_yaw(v.yaw_ned, v.roll, v.pitch),
                                             0.0, 0.0, 0.0, 0.5 if v.armed else 0.0)


def _position_target_local_ned(v: "Vehicle", now: float):
    p, _ = v.local_ned(now)
    vel = frames.world_velocity_to_ned(v.v_cmd)
    return M.MAVLink_position_target_local_ned_message(v.time_boot_ms(now), M.MAV_FRAME_LOCAL_NED, 0,
                                                       *map(float, p), *map(float, vel), 0.0, 0.0, 0.0,
                                                       v.yaw_ned, 0.0)


def _servo_output_raw(v: "Vehicle", now: float):
    pwm = 1500 if v.armed else 900
    return M.MAVLink_servo_output_raw_message(int((now - v.boot_time) * 1e6) & 0xFFFFFFFF, 0,
                                              pwm, pwm, pwm, pwm, 0, 0, 0, 0)


def _autopilot_version(v: "Vehicle", now: float):
    caps = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
            | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT)
    major, minor, patch = PX4_VERSION
    sw = (major << 24) | (minor << 16) | (patch << 8) | 255      # 255: FIRMWARE_VERSION_TYPE_OFFICIAL
    return M.MAVLink_autopilot_version_message(caps, sw, 0, 0, 0, list(b"sitlstub"), [0] * 8, [0] * 8,
                                               0, 0, 0x5157_0000 + v.sysid, [0] * 18)


_BUILDERS: dict[int, Callable] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: _heartbeat,
    M.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _extended_sys_state,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position_ned,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position_int,
    M.MAVLINK_MSG_ID_ATTITUDE: _attitude,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: _attitude_quaternion,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: _gps_raw_int,
    M.MAVLINK_MSG_ID_HOME_POSITION: _home_position,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: _battery_status,
    M.MAVLINK_MSG_ID_VFR_HUD: _vfr_hud,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: _system_time,
    M.MAVLINK_MSG_ID_ODOMETRY: _odometry,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: _autopilot_version,
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: _gps_global_origin,
    M.MAVLINK_MSG_ID_HIGHRES_IMU: _highres_imu,
    M.MAVLINK_MSG_ID_ALTITUDE: _altitude,
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: _attitude_target,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: _position_target_local_ned,
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: _servo_output_raw,
}


def vehicle_phase(index: int) -> float:
    """Telemetry phase of vehicle ``index`` (0-based): the fractional part of index times the
    golden ratio, which keeps any number of consecutive vehicles nearly evenly spread over
    [0, 1), vehicle 0 at 0 (a lone vehicle streams exactly as before)."""
    return (index * GOLDEN_FRACTION) % 1.0


class TelemetryScheduler:
    """Per-vehicle stream intervals and due times (world clock, seconds).

    ``phase`` (0 <= phase < 1) shifts this vehicle's first sample of each stream by that
    fraction of its interval (of ``PHASE_SPREAD_S`` at most, so that no stream starts
    noticeably late): vehicles of one world that all started at once would otherwise send
    every stream on the same physics tick, and the tick on which the slow streams fall due
    together would be several times longer than the others, delaying every command that
    waits behind it. :func:`vehicle_phase` gives well-spread phases for any number of them.
    """

    def __init__(self, now: float, px4_streams: bool = False, phase: float = 0.0) -> None:
        if not (0.0 <= phase < 1.0):
            raise ValueError(f"telemetry phase {phase!r} is not in [0, 1)")
        self._interval: dict[int, float | None] = {}
        self._due: dict[int, float] = {}
        self._once: set[int] = set()
        self._requested: set[int] = set()   # rates a client set: always kept
        self.rate_scale = 1.0               # the world's interval multiplier for the others
        self._defaults = {**DEFAULT_RATES_HZ, **(PX4_STREAM_RATES_HZ if px4_streams else {})}
        for msg_id in _BUILDERS:
            hz = self._defaults.get(msg_id, 0.0)
            self._interval[msg_id] = 1.0 / hz if hz > 0 else None
            self._due[msg_id] = now + phase * min(1.0 / hz, PHASE_SPREAD_S) if hz > 0 else now

    @staticmethod
    def knows(msg_id: int) -> bool:
        return msg_id in _BUILDERS

    def set_interval(self, msg_id: int, interval_us: float, now: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics: -1 stop, 0 default rate, >0 that interval [us]."""
        if math.isfinite(interval_us) and interval_us > 0:
            self._requested.add(msg_id)
        else:
            self._requested.discard(msg_id)
        if not math.isfinite(interval_us) or interval_us < 0:
            self._interval[msg_id] = None
        elif interval_us == 0:
            hz = self._defaults.get(msg_id, 0.0)
            self._interval[msg_id] = 1.0 / hz if hz > 0 else None
        else:
            self._interval[msg_id] = max(interval_us * 1e-6, 0.002)   # PX4 caps at the link's budget
        self._due[msg_id] = now

    def interval_us(self, msg_id: int) -> int:
        iv = self._interval.get(msg_id)
        return -1 if iv is None else int(round(iv * 1e6))

    def request_once(self, msg_id: int) -> None:
        self._once.add(msg_id)

    def send_now(self, vehicle: "Vehicle", msg_id: int, now: float) -> None:
        msg = _BUILDERS[msg_id](vehicle, now)
        if msg is not None:
            vehicle.out(msg)

    def send_due(self, vehicle: "Vehicle", now: float) -> None:
        for msg_id in list(self._once):
            self._once.discard(msg_id)
            self.send_now(vehicle, msg_id, now)
        for msg_id, iv in self._interval.items():
            if iv is None or now < self._due[msg_id]:
                continue
            if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT and now - vehicle.last_heartbeat_sent < 0.5 * iv:
                self._due[msg_id] = vehicle.last_heartbeat_sent + iv   # a mode change just sent one
                continue
            if msg_id not in self._requested and iv < FAST_STREAM_S:
                iv *= self.rate_scale          # a busy world thins the fast default streams
            self.send_now(vehicle, msg_id, now)
            nxt = self._due[msg_id] + iv
            self._due[msg_id] = nxt if nxt > now else now + iv
