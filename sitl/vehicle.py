"""One virtual vehicle that behaves, over MAVLink, like a PX4 v1.16 multicopter.

This module is the vehicle's "firmware": commander (arming, modes, failsafes), navigator
(takeoff, hold, land, return), a position/velocity controller with PX4's limits, the
estimator's choice of position source (GPS or external vision), and the parameter and
command protocols. It has no sockets and no clock of its own: the world calls
:meth:`Vehicle.handle` with each decoded message, :meth:`Vehicle.step` every physics tick
and :meth:`Vehicle.send_due_telemetry` after it, always passing ``now`` (seconds, the
world's monotonic clock), and gives the vehicle an ``out(msg)`` to send MAVLink through.

Frames: the truth lives in the world frame (x, y horizontal, z up, metres); everything on
the MAVLink side is a world-aligned local NED frame whose origin is the world origin
(DESIGN/BRIEF "Frames"), converted only through :mod:`companion.frames`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from companion import frames

from .dynamics import Dynamics, DynamicsSpec, make_dynamics
from .estimator import EstimatorError
from .params import ParamTable, decode_value, encode_value
from .profile import PX4_OFFBOARD_LAG_S, AutopilotProfile
from .px4 import ModeNotFlown, NavState, base_mode, custom_mode, nav_state_from_custom
from .telemetry import GeoRef, TelemetryScheduler, vehicle_phase

__all__ = ["Vehicle", "VehicleConfig", "OffboardSetpoint"]

M = mavlink2
ACCEPTED = M.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = M.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = M.MAV_RESULT_DENIED
UNSUPPORTED = M.MAV_RESULT_UNSUPPORTED
FAILED = M.MAV_RESULT_FAILED

FORCE_MAGIC = 21196          # ARM_DISARM param2 that skips checks (PX4 and MAVSDK)
HOLD_GAIN = 1.0              # position P gain [1/s] (PX4 MPC_XY_P 0.95, MPC_Z_P 1.0)
TOUCHDOWN_TOL_M = 0.02
LIFTOFF_MIN_UP_MPS = 0.05    # an upward command below this does not lift the vehicle off
TAKEOFF_DONE_M = 0.1         # the fast stub's takeoff is done this close to its altitude
GRAVITY = 9.81
YAW_RATE_MAX = math.radians(60.0)  # PX4 MPC_YAWRAUTO_MAX is 45 deg/s; yaw is cosmetic here

# SET_POSITION_TARGET_LOCAL_NED.type_mask bits (MAVLink POSITION_TARGET_TYPEMASK)
IGNORE_X, IGNORE_Y, IGNORE_Z = 1, 2, 4
IGNORE_VX, IGNORE_VY, IGNORE_VZ = 8, 16, 32
IGNORE_YAW = 1024

_POSITION_FRAMES = {M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED}
_BODY_FRAMES = {M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED, M.MAV_FRAME_BODY_FRD}
_VISION_FRAMES = {M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_FRD}


@dataclass(frozen=True)
class VehicleConfig:
    """Everything that makes one vehicle different from another."""

    index: int                                 # 0-based; sysid = index + 1
    start: tuple[float, float, float]          # world [m]; z is the floor under it
    dynamics: DynamicsSpec = field(default_factory=DynamicsSpec)
    params: dict[str, float | int] = field(default_factory=dict)  # PX4 parameter overrides
    name: str = ""
    autopilot: AutopilotProfile = field(default_factory=AutopilotProfile)  # how PX4-like (sitl.profile)

    @property
    def sysid(self) -> int:
        return self.index + 1

    @property
    def body_name(self) -> str:
        return self.name or f"drone{self.index + 1}"


@dataclass
class OffboardSetpoint:
    """The last offboard setpoint, in local NED (None = that part not controlled)."""

    position: np.ndarray | None    # (3,) NED [m], NaN entries = axis not controlled
    velocity: np.ndarray | None    # (3,) NED [m/s], NaN entries = axis not controlled
    yaw: float | None              # NED yaw [rad]
    received: float                # world clock [s]


class Vehicle:
    """A PX4-like vehicle; see the module docstring for who calls what."""

    def __init__(self, config: VehicleConfig, now: float, out: Callable[[object], None],
                 georef: GeoRef | None = None) -> None:
        self.config = config
        self.sysid = config.sysid
        self.params = ParamTable(config.params)
        self.georef = georef or GeoRef()
        self.out = out
        self.boot_time = now
        self.ground_z = float(config.start[2])
        self.dyn: Dynamics = make_dynamics(config.dynamics, config.start)
        self.profile = config.autopilot
        seed = None if config.dynamics.seed is None else config.dynamics.seed + 7919 * config.index
        self.estimator = EstimatorError(self.profile.ekf_position_noise_m, self.profile.gps_height_noise_m, seed,
                                        self.profile.ekf_velocity_noise_mps)
        self.reply: Callable[[object], None] = out   # the world may answer only the sender
        self.armed = False
        self.armed_at = 0.0
        self.user_mode = NavState.LOITER       # PX4 SIH boots showing AUTO (0x1d disarmed)
        self.nav = NavState.LOITER
        self.on_ground = True
        self.touchdown_at: float | None = now
        self.takeoff_started_at = now
        self.mode_before_auto: NavState | None = None   # restored after an auto-disarm (timings: px4)
        self.hold_target = self.dyn.position.copy()
        self.takeoff_alt_z = self.ground_z
        self.rtl_phase_land = False
        self.setpoint: OffboardSetpoint | None = None
        self.yaw_ned = 0.0
        self.roll = 0.0   # [rad], from the acceleration (reported only)
        self.pitch = 0.0
        self.yaw_target: float | None = None
        self.v_cmd = np.zeros(3)
        self.offboard_xy = np.zeros(2)        # offboard velocity as PX4 answers it (timings: px4)
        self.speed_override: float | None = None
        self.vision_at: float | None = None
        self.vision_offset = np.zeros(3)      # estimate - truth while vision is the source
        self.vision_accepted = 0
        self.vision_rejected = 0
        self.home = self.estimated_position(now)
        self.home_set = True
        self.last_heartbeat_sent = -math.inf
        self.telemetry = TelemetryScheduler(now, px4_streams=self.profile.streams == "px4",
                                            phase=vehicle_phase(config.index))
        self.stats = {"commands": 0, "acks": 0, "setpoints": 0, "setpoints_ignored": 0}

    # ------------------------------------------------------------------ estimator

    @property
    def vision_is_position_source(self) -> bool:
        return bool(int(self.params["EKF2_EV_CTRL"]) & 1)

    @property
    def gps_is_position_source(self) -> bool:
        return int(self.params["EKF2_GPS_CTRL"]) & 1 != 0

    def vision_fresh(self, now: float) -> bool:
        return self.vision_at is not None and now - self.vision_at <= self.params["EKF2_NOAID_TOUT"] * 1e-6

    def position_valid(self, now: float) -> bool:
        """PX4's local_position valid: GPS aiding, or fresh external vision when configured."""
        if self.vision_is_position_source and self.vision_fresh(now):
            return True
        return self.gps_is_position_source

    def estimated_position(self, now: float) -> np.ndarray:
        """World [m]: the truth (GPS source) or the truth offset as vision last said (vision source)."""
        truth = self.dyn.measured_position()
        if self.vision_is_position_source and self.vision_fresh(now):
            return truth + self.vision_offset
        return truth + self.estimator.offset

    def local_ned(self, now: float) -> tuple[np.ndarray, np.ndarray]:
        """(position, velocity) in the shared world-aligned NED frame [m, m/s]."""
        p = frames.world_to_ned(self.estimated_position(now))
        v = frames.world_velocity_to_ned(self.estimated_velocity())
        return p, v

    def estimated_velocity(self) -> np.ndarray:
        """World [m/s]: the truth off by the velocity estimate's error while airborne (on the
        ground the estimate knows it stands still)."""
        v = self.dyn.measured_velocity()
        return v if self.on_ground else v + self.estimator.velocity_offset

    # ------------------------------------------------------------------ state helpers

    def landed_detected(self, now: float) -> bool:
        """On the ground, and (timings: px4) for as long as PX4's land detector needs."""
        if not self.on_ground:
            return False
        return self.touchdown_at is None or now - self.touchdown_at >= self.profile.land_detect_s

    def landed_state(self, now: float | None = None) -> int:
        if self.on_ground and (now is None or self.landed_detected(now)):
            return M.MAV_LANDED_STATE_ON_GROUND
        if self.on_ground:
            return M.MAV_LANDED_STATE_LANDING     # touched down, the land detector not sure yet
        if self.nav is NavState.TAKEOFF:
            return M.MAV_LANDED_STATE_TAKEOFF
        if self.nav is NavState.LAND or (self.nav is NavState.RTL and self.rtl_phase_land):
            return M.MAV_LANDED_STATE_LANDING
        return M.MAV_LANDED_STATE_IN_AIR

    def offboard_signal_ok(self, now: float) -> bool:
        """PX4 offboardCheck: a setpoint received within COM_OF_LOSS_T, and a position estimate."""
        sp = self.setpoint
        if sp is None or now - sp.received > self.params["COM_OF_LOSS_T"]:
            return False
        return self.position_valid(now)

    def statustext(self, severity: int, text: str) -> None:
        self.out(M.MAVLink_statustext_message(severity, text.encode()[:50]))

    def send_heartbeat(self, now: float) -> None:
        status = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
        self.out(M.MAVLink_heartbeat_message(
            M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base_mode(self.nav, self.armed),
            custom_mode(self.nav), status, 3))
        self.last_heartbeat_sent = now

    def _announce(self, now: float) -> None:
        """A mode or arming change: an extra heartbeat at once, unless the profile says not
        (PX4 v1.16 shows a change only in its next 1 Hz heartbeat)."""
        if self.profile.heartbeat_on_change:
            self.send_heartbeat(now)

    def _set_nav(self, nav: NavState, now: float) -> None:
        """Effective navigation state; a change is announced (see _announce)."""
        if nav is self.nav:
            return
        entering_hold = nav in (NavState.LOITER, NavState.POSCTL, NavState.ALTCTL)
        if nav is NavState.LAND:
            # PX4's AUTO_LAND descends where it is, not at the last hold point.
            self.hold_target = self.estimated_position(now)
        if entering_hold:
            self.hold_target = self.estimated_position(now)
            if not self.on_ground:
                self.hold_target[2] = max(self.hold_target[2], self.ground_z)
        if nav is NavState.RTL:
            self.rtl_phase_land = False
        if nav is NavState.TAKEOFF:
            self.takeoff_started_at = now
        self.nav = nav
        self._announce(now)

    def _arm(self, now: float) -> None:
        self.armed = True
        self.armed_at = now
        self.touchdown_at = now if self.on_ground else None
        self.home = self.estimated_position(now)     # PX4 sets home at arming
        self.home_set = True
        self.v_cmd = np.zeros(3)
        self._announce(now)
        self.telemetry.request_once(M.MAVLINK_MSG_ID_HOME_POSITION)

    def _disarm(self, now: float, why: str) -> None:
        if not self.armed:
            return
        self.armed = False
        self.v_cmd = np.zeros(3)
        if why:
            self.statustext(M.MAV_SEVERITY_INFO, f"Disarmed by {why}")
        self._announce(now)

    # ------------------------------------------------------------------ messages in

    def handle(self, msg, now: float) -> None:
        """Process one decoded MAVLink message from a client (any system id but ours)."""
        kind = msg.get_type()
        handler = _HANDLERS.get(kind)
        if handler is not None:
            handler(self, msg, now)

    def _addressed_to_us(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, self.sysid):
            return False
        return target_component is None or target_component in (0, M.MAV_COMP_ID_AUTOPILOT1)

    def _on_command_long(self, msg, now: float) -> None:
        if not self._addressed_to_us(msg.target_system, msg.target_component):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(msg.command, p, msg, now, is_int=False)

    def _on_command_int(self, msg, now: float) -> None:
        if not self._addressed_to_us(msg.target_system, msg.target_component):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        self._command(msg.command, p, msg, now, is_int=True, frame=msg.frame)

    def _ack(self, msg, command: int, result: int, progress: int = 0) -> None:
        self.stats["acks"] += 1
        self.reply(M.MAVLink_command_ack_message(command, result, progress, 0,
                                               msg.get_srcSystem(), msg.get_srcComponent()))

    def _command(self, command: int, p: tuple, msg, now: float, is_int: bool, frame: int = 0) -> None:
        self.stats["commands"] += 1
        handler = _COMMANDS.get(command)
        if handler is None:
            self._ack(msg, command, UNSUPPORTED)
            return
        acks = self.stats["acks"]
        try:
            result = handler(self, p, msg, now, is_int)
        except Exception:
            # Every command is answered, as PX4 answers it: a sender waiting for an ACK that
            # never comes retries and then reports a lost link, which is not what happened.
            if self.stats["acks"] == acks:
                self._ack(msg, command, FAILED)
            raise
        if result is not None:  # None: the handler acknowledged by itself
            self._ack(msg, command, result)

    # --- commands (each returns a MAV_RESULT, or None after acknowledging itself)

    def _cmd_arm_disarm(self, p, msg, now, is_int):
        action = round(p[0]) if math.isfinite(p[0]) else -1
        forced = math.isfinite(p[1]) and round(p[1]) == FORCE_MAGIC
        if action == 1:
            if self.armed:
                return ACCEPTED
            if not self.position_valid(now) and not forced:
                self.statustext(M.MAV_SEVERITY_CRITICAL, "Arming denied: no position estimate")
                return TEMPORARILY_REJECTED
            if self.user_mode is NavState.OFFBOARD and not self.offboard_signal_ok(now) and not forced:
                self.statustext(M.MAV_SEVERITY_CRITICAL, "Arming denied: offboard signal lost")
                return TEMPORARILY_REJECTED
            self._arm(now)
            return ACCEPTED
        if action == 0:
            if not self.armed:
                return ACCEPTED
            if not self.on_ground and not forced:
                self.statustext(M.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
                return TEMPORARILY_REJECTED
            self._disarm(now, "command" if not forced else "forced command")
            return ACCEPTED
        self.statustext(M.MAV_SEVERITY_ERROR, f"Unsupported ARM_DISARM param: {p[0]:.3f}")
        return DENIED

    def _change_user_mode(self, nav: NavState, now: float) -> bool:
        """PX4 UserModeIntention::change: always allowed disarmed, else only if the mode can run."""
        if self.armed and not self._mode_can_run(nav, now):
            return False
        landing_modes = (NavState.TAKEOFF, NavState.LAND, NavState.RTL)
        if nav in landing_modes and self.user_mode not in landing_modes:
            self.mode_before_auto = self.user_mode
        self.user_mode = nav
        if nav is NavState.TAKEOFF:
            self._prepare_takeoff(math.nan, now)
        return True

    def _mode_can_run(self, nav: NavState, now: float) -> bool:
        if nav is NavState.OFFBOARD:
            return self.offboard_signal_ok(now)
        if nav is NavState.LAND:
            return True
        return self.position_valid(now)

    def _cmd_do_set_mode(self, p, msg, now, is_int):
        base, main, sub = p[0], p[1], p[2]
        if not (math.isfinite(base) and int(base) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            return UNSUPPORTED  # only PX4 custom modes are understood (as MAVSDK sends them)
        try:
            nav = nav_state_from_custom(int(main), int(sub) if math.isfinite(sub) else 0)
        except ModeNotFlown as e:
            self.statustext(M.MAV_SEVERITY_WARNING, f"SITL stub does not fly {e}")
            return UNSUPPORTED
        except ValueError:
            return DENIED
        return ACCEPTED if self._change_user_mode(nav, now) else TEMPORARILY_REJECTED

    def _prepare_takeoff(self, alt_amsl: float, now: float) -> None:
        """Target altitude: param7 (AMSL) if given, else MIS_TAKEOFF_ALT above home."""
        if math.isfinite(alt_amsl):
            target_z = alt_amsl - self.georef.alt0_m
        else:
            target_z = self.home[2] + float(self.params["MIS_TAKEOFF_ALT"])
        if not self.on_ground:
            target_z = max(target_z, self.estimated_position(now)[2])  # never descend to "take off"
        self.takeoff_alt_z = target_z
        self.hold_target = self.estimated_position(now)

    def _cmd_takeoff(self, p, msg, now, is_int):
        if not self._change_user_mode(NavState.TAKEOFF, now):
            return TEMPORARILY_REJECTED
        self._prepare_takeoff(p[6], now)
        return ACCEPTED

    def _cmd_land(self, p, msg, now, is_int):
        return ACCEPTED if self._change_user_mode(NavState.LAND, now) else TEMPORARILY_REJECTED

    def _cmd_rtl(self, p, msg, now, is_int):
        return ACCEPTED if self._change_user_mode(NavState.RTL, now) else TEMPORARILY_REJECTED

    def _cmd_flight_termination(self, p, msg, now, is_int):
        if not (p[0] > 0.5):
            return DENIED
        if not self.armed:
            return DENIED
        self._disarm(now, "flight termination")
        return ACCEPTED

    def _cmd_change_speed(self, p, msg, now, is_int):
        speed = p[1]
        if math.isfinite(speed) and speed > 0:
            self.speed_override = float(speed)
        elif math.isfinite(speed) and speed == -2:
            self.speed_override = None       # -2: back to default (MAVLink spec)
        return ACCEPTED

    def _cmd_set_home(self, p, msg, now, is_int):
        if p[0] > 0.5:
            self.home = self.estimated_position(now)
        else:
            lat, lon, alt = (p[4] * 1e-7, p[5] * 1e-7, p[6]) if is_int else (p[4], p[5], p[6])
            if not all(math.isfinite(v) for v in (lat, lon, alt)):
                return DENIED
            self.home = self.georef.to_world(lat, lon, alt)
        self.telemetry.request_once(M.MAVLINK_MSG_ID_HOME_POSITION)
        return ACCEPTED

    def _cmd_reposition(self, p, msg, now, is_int):
        lat, lon, alt = (p[4] * 1e-7, p[5] * 1e-7, p[6]) if is_int else (p[4], p[5], p[6])
        here = self.estimated_position(now)
        target = here.copy()
        if math.isfinite(lat) and math.isfinite(lon):
            target[:2] = self.georef.to_world(lat, lon, 0.0)[:2]
        if math.isfinite(alt):
            target[2] = alt - self.georef.alt0_m
        if self.on_ground or not self.armed:
            return TEMPORARILY_REJECTED
        if not self._change_user_mode(NavState.LOITER, now):
            return TEMPORARILY_REJECTED
        self._set_nav(NavState.LOITER, now)
        self.hold_target = target
        if math.isfinite(p[0]) and p[0] > 0:
            self.speed_override = float(p[0])
        return ACCEPTED

    def _cmd_reboot(self, p, msg, now, is_int):
        return ACCEPTED if round(p[0]) == 0 else DENIED   # a stub cannot reboot; PX4 denies when armed

    def _cmd_set_message_interval(self, p, msg, now, is_int):
        msg_id, interval_us = int(p[0]), p[1]
        if not self.telemetry.knows(msg_id):
            return UNSUPPORTED
        self.telemetry.set_interval(msg_id, interval_us, now)
        return ACCEPTED

    def _cmd_get_message_interval(self, p, msg, now, is_int):
        msg_id = int(p[0])
        if not self.telemetry.knows(msg_id):
            return UNSUPPORTED
        self._ack(msg, M.MAV_CMD_GET_MESSAGE_INTERVAL, ACCEPTED)
        self.out(M.MAVLink_message_interval_message(msg_id, self.telemetry.interval_us(msg_id)))
        return None

    def _cmd_request_message(self, p, msg, now, is_int):
        msg_id = int(p[0])
        if not self.telemetry.knows(msg_id):
            return UNSUPPORTED
        self._ack(msg, M.MAV_CMD_REQUEST_MESSAGE, ACCEPTED)
        self.telemetry.send_now(self, msg_id, now)
        return None

    def _cmd_request_autopilot_capabilities(self, p, msg, now, is_int):
        self._ack(msg, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, ACCEPTED)
        self.telemetry.send_now(self, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now)
        return None

    def _cmd_request_protocol_version(self, p, msg, now, is_int):
        self._ack(msg, M.MAV_CMD_REQUEST_PROTOCOL_VERSION, ACCEPTED)
        self.out(M.MAVLink_protocol_version_message(200, 100, 200, bytes(8), bytes(8)))
        return None

    # --- other messages

    def _on_set_position_target_local_ned(self, msg, now: float) -> None:
        if not self._addressed_to_us(msg.target_system, msg.target_component):
            return
        mask = msg.type_mask
        pos = np.array([msg.x, msg.y, msg.z], dtype=float)
        vel = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
        for i, bit in enumerate((IGNORE_X, IGNORE_Y, IGNORE_Z)):
            if mask & bit:
                pos[i] = math.nan
        for i, bit in enumerate((IGNORE_VX, IGNORE_VY, IGNORE_VZ)):
            if mask & bit:
                vel[i] = math.nan
        frame = msg.coordinate_frame
        yaw_ned = self.yaw_ned
        if frame in _BODY_FRAMES:
            # body frames (MAVSDK set_velocity_body sends BODY_NED = forward, right, down): rotate by yaw
            c, s = math.cos(yaw_ned), math.sin(yaw_ned)
            vel[:2] = [c * vel[0] - s * vel[1], s * vel[0] + c * vel[1]]
            if not np.all(np.isnan(pos)):
                here, _ = self.local_ned(now)
                c, s = math.cos(yaw_ned), math.sin(yaw_ned)
                off = np.nan_to_num(pos)
                pos = np.where(np.isnan(pos), np.nan, here + np.array([c * off[0] - s * off[1],
                                                                        s * off[0] + c * off[1], off[2]]))
        elif frame == M.MAV_FRAME_LOCAL_OFFSET_NED:
            here, _ = self.local_ned(now)
            pos = here + pos
        elif frame not in _POSITION_FRAMES:
            self.stats["setpoints_ignored"] += 1
            return
        yaw = None if (mask & IGNORE_YAW) or not math.isfinite(msg.yaw) else float(msg.yaw)
        self._accept_setpoint(pos, vel, yaw, now)

    def _on_set_position_target_global_int(self, msg, now: float) -> None:
        if not self._addressed_to_us(msg.target_system, msg.target_component):
            return
        mask = msg.type_mask
        pos = np.full(3, math.nan)
        if not (mask & (IGNORE_X | IGNORE_Y)):
            w = self.georef.to_world(msg.lat_int * 1e-7, msg.lon_int * 1e-7, 0.0)
            pos[:2] = frames.world_to_ned(w)[:2]
        if not (mask & IGNORE_Z) and math.isfinite(msg.alt):
            if msg.coordinate_frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                pos[2] = -(self.home[2] + msg.alt)
            else:
                pos[2] = -(msg.alt - self.georef.alt0_m)
        vel = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
        for i, bit in enumerate((IGNORE_VX, IGNORE_VY, IGNORE_VZ)):
            if mask & bit:
                vel[i] = math.nan
        yaw = None if (mask & IGNORE_YAW) or not math.isfinite(msg.yaw) else float(msg.yaw)
        self._accept_setpoint(pos, vel, yaw, now)

    def _accept_setpoint(self, pos: np.ndarray, vel: np.ndarray, yaw: float | None, now: float) -> None:
        has_pos = bool(np.any(np.isfinite(pos)))
        has_vel = bool(np.any(np.isfinite(vel)))
        if not (has_pos or has_vel):
            self.stats["setpoints_ignored"] += 1   # attitude/acceleration-only: not flown here
            return
        self.stats["setpoints"] += 1
        self.setpoint = OffboardSetpoint(pos if has_pos else None, vel if has_vel else None, yaw, now)

    def _on_vision(self, x: float, y: float, z: float, now: float) -> None:
        p_ned = np.array([x, y, z], dtype=float)
        if not np.all(np.isfinite(p_ned)):
            self.vision_rejected += 1
            return
        self.vision_accepted += 1
        if self.vision_is_position_source:
            self.vision_offset = frames.ned_to_world(p_ned) - self.dyn.position
        self.vision_at = now

    def _on_vision_position_estimate(self, msg, now: float) -> None:
        self._on_vision(msg.x, msg.y, msg.z, now)   # PX4 reads it as MAV_FRAME_LOCAL_FRD

    def _on_odometry(self, msg, now: float) -> None:
        if msg.frame_id not in _VISION_FRAMES:
            self.vision_rejected += 1               # PX4 v1.16 accepts LOCAL_NED / LOCAL_FRD poses
            return
        self._on_vision(msg.x, msg.y, msg.z, now)

    def _on_att_pos_mocap(self, msg, now: float) -> None:
        self._on_vision(msg.x, msg.y, msg.z, now)

    def _on_param_request_list(self, msg, now: float) -> None:
        if not self._addressed_to_us(msg.target_system, msg.target_component):
            return
        for name in self.params.names:
            self._send_param(name)

    def _on_param_request_read(self, msg, now: float) -> None:
        if not self._addressed_to_us(msg.target_system, msg.target_component):
            return
        name = _param_id(msg.param_id)
        if msg.param_index >= 0:
            names = self.params.names
            if msg.param_index < len(names):
                self._send_param(names[msg.param_index])
            return
        if name in self.params.names:
            self._send_param(name)
        # PX4 stays silent for an unknown name; MAVSDK then times out (as with a real PX4)

    def _on_param_set(self, msg, now: float) -> None:
        if not self._addressed_to_us(msg.target_system, msg.target_component):
            return
        name = _param_id(msg.param_id)
        if name not in self.params.names:
            self.statustext(M.MAV_SEVERITY_ERROR, f"param {name} unknown to the SITL stub")
            return
        kind = self.params.definition(name).kind
        try:
            self.params.set(name, decode_value(msg.param_value, kind))
        except ValueError as e:
            self.statustext(M.MAV_SEVERITY_ERROR, str(e))
        self._send_param(name)

    def _send_param(self, name: str) -> None:
        d = self.params.definition(name)
        names = self.params.names
        self.out(M.MAVLink_param_value_message(name.encode(), encode_value(self.params[name], d.kind),
                                               d.kind, len(names), names.index(name)))

    def _on_timesync(self, msg, now: float) -> None:
        if msg.tc1 == 0:
            self.out(M.MAVLink_timesync_message(int((now - self.boot_time) * 1e9), msg.ts1,
                                                msg.get_srcSystem(), msg.get_srcComponent()))

    def _on_ping(self, msg, now: float) -> None:
        if msg.target_system == 0 and msg.target_component == 0:
            self.out(M.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()))

    def _on_mission_request_list(self, msg, now: float) -> None:
        if self._addressed_to_us(msg.target_system, msg.target_component):
            self.out(M.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                     msg.mission_type))

    # ------------------------------------------------------------------ physics tick

    def step(self, dt: float, now: float) -> None:
        """Commander + navigator + controller + physics for one fixed step dt [s]."""
        self.estimator.step(dt)
        self._update_nav_state(now)
        v_req = self._velocity_setpoint(now) if self.armed else np.zeros(3)
        v_req = self._px4_offboard_answer(v_req, dt)
        lifting = bool(v_req[2] > LIFTOFF_MIN_UP_MPS) and now >= self._spooled_up_at()
        if self.on_ground and not lifting:
            self.v_cmd = np.zeros(3)          # on the ground and not climbing: pinned to the floor
            v_sp = self.v_cmd.copy()
        else:
            v_sp = self._apply_limits(v_req, dt)
        if not self.on_ground:
            # PX4 flies its velocity estimate: the truth answers the setpoint off by its error
            v_sp = v_sp - self.estimator.velocity_offset
        v_before = self.dyn.velocity.copy()
        self._physics(dt, v_sp, now, lifting)
        self._auto_disarm(now)
        self._track_yaw(dt)
        self._update_tilt((self.dyn.velocity - v_before) / dt, dt)

    def _update_nav_state(self, now: float) -> None:
        """PX4 Failsafe::checkModeFallback: the user's mode unless it cannot run now."""
        nav = self.user_mode
        disarmed_shows_intent = self.profile.px4_timings and not self.armed   # PX4: OFFBOARD, disarmed
        if nav is NavState.OFFBOARD and not self.offboard_signal_ok(now) and not disarmed_shows_intent:
            action = int(self.params["COM_OBL_RC_ACT"])
            if action == 7 or action == 6:        # disarm / terminate
                if self.armed:
                    self._disarm(now, "offboard loss failsafe")
                nav = NavState.LOITER if not self.armed else nav
            else:
                nav = {3: NavState.RTL, 4: NavState.LAND, 5: NavState.LOITER}.get(action, NavState.POSCTL)
        if nav is not NavState.LAND and self.armed and not self.on_ground and not self.position_valid(now):
            nav = NavState.LAND                    # PX4 DESCEND (shown as AUTO LAND)
        if nav is not self.nav and nav is not self.user_mode and self.armed:
            why = "offboard signal lost" if self.user_mode is NavState.OFFBOARD else "no position estimate"
            self.statustext(M.MAV_SEVERITY_WARNING, f"Failsafe: {why}, {nav.name}")
        self._set_nav(nav, now)

    def _velocity_setpoint(self, now: float) -> np.ndarray:
        """World velocity the controller asks for in the current state [m/s]."""
        here = self.estimated_position(now)
        nav = self.nav
        cruise = self.speed_override or float(self.params["MPC_XY_CRUISE"])
        if nav is NavState.TAKEOFF:
            if self.armed and now < self._spooled_up_at():
                return np.zeros(3)
            v = self._towards(here, np.array([self.hold_target[0], self.hold_target[1], self.takeoff_alt_z]), cruise)
            v[2] = min(v[2], float(self.params["MPC_TKO_SPEED"]) * self._takeoff_ramp(now))
            if abs(self.takeoff_alt_z - here[2]) < self._takeoff_done_within_m():
                # navigator: takeoff done -> hold (PX4 switches to AUTO_LOITER)
                self.user_mode = NavState.LOITER
                self._set_nav(NavState.LOITER, now)
                self.hold_target = np.array([self.hold_target[0], self.hold_target[1], self.takeoff_alt_z])
            return v
        if nav is NavState.LAND:
            v = self._towards(here, self.hold_target, cruise)
            v[2] = -self._land_speed()
            return v
        if nav is NavState.RTL:
            target = np.array([self.home[0], self.home[1], here[2]])
            if self.rtl_phase_land or float(np.hypot(*(target - here)[:2])) < 0.3:
                self.rtl_phase_land = True
                v = self._towards(here, target, cruise)
                v[2] = -self._land_speed()
                return v
            return self._towards(here, target, cruise)
        if nav in (NavState.LOITER, NavState.POSCTL, NavState.ALTCTL):
            if self.on_ground:
                return np.zeros(3)
            return self._towards(here, self.hold_target, cruise)
        if nav is NavState.OFFBOARD:
            return self._offboard_velocity(here, now)
        return np.zeros(3)

    def _land_speed(self) -> float:
        """Descent speed: PX4 crawls the last MPC_LAND_ALT3 at MPC_LAND_CRWL when it has a
        distance sensor, as SIH has (timings: px4); the stub lands at MPC_LAND_SPEED."""
        above_ground = float(self.dyn.position[2] - self.ground_z)
        if self.profile.px4_timings and above_ground < float(self.params["MPC_LAND_ALT3"]):
            return float(self.params["MPC_LAND_CRWL"])
        return float(self.params["MPC_LAND_SPEED"])

    def _px4_offboard_answer(self, v_req: np.ndarray, dt: float) -> np.ndarray:
        """SIH answers an offboard velocity setpoint horizontally with a slow first-order lag
        (timings: px4); outside OFFBOARD the lag follows the commanded velocity, so that it
        starts from where the vehicle is."""
        if not self.profile.px4_timings:
            return v_req
        if self.nav is not NavState.OFFBOARD:
            self.offboard_xy = self.v_cmd[:2].copy()
            return v_req
        k = 1.0 - math.exp(-dt / PX4_OFFBOARD_LAG_S)
        self.offboard_xy = self.offboard_xy + k * (np.nan_to_num(v_req[:2]) - self.offboard_xy)
        return np.array([self.offboard_xy[0], self.offboard_xy[1], v_req[2]])

    def _takeoff_done_within_m(self) -> float:
        """PX4's navigator calls a takeoff done within NAV_MC_ALT_RAD of its altitude and the
        hold climbs the rest (timings: px4); the fast stub gets there first."""
        return float(self.params["NAV_MC_ALT_RAD"]) if self.profile.px4_timings else TAKEOFF_DONE_M

    def _spooled_up_at(self) -> float:
        """When the motors can lift the vehicle: spool_up_s after arming; with PX4's timings
        after the takeoff command too (PX4's takeoff spools up and ramps from there)."""
        start = self.armed_at
        if self.profile.px4_timings and self.nav is NavState.TAKEOFF:
            start = max(start, self.takeoff_started_at)
        return start + self.profile.spool_up_s

    def _takeoff_ramp(self, now: float) -> float:
        """Share of the takeoff climb speed allowed now: PX4 ramps it up over MPC_TKO_RAMP_T
        from the moment the motors could lift (timings: px4); the stub climbs at once."""
        if not self.profile.px4_timings:
            return 1.0
        start = self._spooled_up_at()
        return min(1.0, max(0.1, (now - start) / float(self.params["MPC_TKO_RAMP_T"])))

    def _offboard_velocity(self, here: np.ndarray, now: float) -> np.ndarray:
        sp = self.setpoint
        assert sp is not None  # OFFBOARD is only effective with a fresh setpoint
        here_ned = frames.world_to_ned(here)
        v_ned = np.zeros(3)
        vmax = float(self.params["MPC_XY_VEL_MAX"])
        for i in range(3):
            ff = sp.velocity[i] if sp.velocity is not None and math.isfinite(sp.velocity[i]) else 0.0
            if sp.position is not None and math.isfinite(sp.position[i]):
                v_ned[i] = ff + HOLD_GAIN * (sp.position[i] - here_ned[i])
            else:
                v_ned[i] = ff
        if sp.position is not None and sp.velocity is None:
            # pure position setpoints fly at most at cruise speed, as PX4's position controller
            n = float(np.hypot(v_ned[0], v_ned[1]))
            cap = min(vmax, float(self.params["MPC_XY_CRUISE"]))
            if n > cap:
                v_ned[:2] *= cap / n
        if sp.yaw is not None:
            self.yaw_target = sp.yaw
        return frames.ned_velocity_to_world(v_ned)

    def _towards(self, here: np.ndarray, target: np.ndarray, speed: float) -> np.ndarray:
        v = HOLD_GAIN * (target - here)
        n = float(np.hypot(v[0], v[1]))
        if n > speed:
            v[:2] *= speed / n
        return v

    def _apply_limits(self, v_sp: np.ndarray, dt: float) -> np.ndarray:
        """PX4's speed limits, and a slew (acceleration) limit on the velocity setpoint."""
        v = np.nan_to_num(np.asarray(v_sp, dtype=float))
        vmax = float(self.params["MPC_XY_VEL_MAX"])
        n = float(np.hypot(v[0], v[1]))
        if n > vmax:
            v[:2] *= vmax / n
        v[2] = min(max(v[2], -float(self.params["MPC_Z_VEL_MAX_DN"])), float(self.params["MPC_Z_VEL_MAX_UP"]))
        a_h = float(self.params["MPC_ACC_HOR_MAX"] if self.nav is NavState.OFFBOARD else self.params["MPC_ACC_HOR"])
        a_v = float(self.params["MPC_ACC_UP_MAX"])
        dv = v - self.v_cmd
        n = float(np.hypot(dv[0], dv[1]))
        if n > a_h * dt:
            dv[:2] *= a_h * dt / n
        dv[2] = min(max(dv[2], -a_v * dt), a_v * dt)
        self.v_cmd = self.v_cmd + dv
        return self.v_cmd.copy()

    def _physics(self, dt: float, v_cmd: np.ndarray, now: float, lifting: bool) -> None:
        d = self.dyn
        if not self.armed:
            if self.on_ground:
                d.set_state([d.position[0], d.position[1], self.ground_z])
            else:  # disarmed in the air: it falls
                v = d.velocity.copy()
                v[2] -= GRAVITY * dt
                d.set_state(d.position + v * dt, v)
                self._check_touchdown(now)
            return
        if self.on_ground:
            if not lifting:
                d.set_state([d.position[0], d.position[1], self.ground_z])
                return
            self.on_ground = False
            self.touchdown_at = None
        d.step(dt, v_cmd)
        self._check_touchdown(now)

    def _check_touchdown(self, now: float) -> None:
        d = self.dyn
        if d.position[2] <= self.ground_z + TOUCHDOWN_TOL_M and d.velocity[2] <= 0.0 and self.v_cmd[2] <= 0.0:
            d.set_state([d.position[0], d.position[1], self.ground_z])
            self.v_cmd = np.zeros(3)
            if not self.on_ground:
                self.on_ground = True
                self.touchdown_at = now

    def _auto_disarm(self, now: float) -> None:
        """COM_DISARM_LAND after touchdown; COM_DISARM_PRFLT if armed and never took off."""
        if not self.armed or not self.on_ground or self.touchdown_at is None:
            return
        took_off = self.touchdown_at > self.armed_at
        limit = float(self.params["COM_DISARM_LAND"] if took_off else self.params["COM_DISARM_PRFLT"])
        if limit <= 0:
            return                                   # PX4: never
        if took_off:
            limit += self.profile.land_detect_s     # PX4 counts from the land detector's verdict
        if now - self.touchdown_at >= limit:
            self._disarm(now, "auto disarm on land" if took_off else "auto preflight disarming")
            if self.user_mode in (NavState.LAND, NavState.RTL, NavState.TAKEOFF):
                # PX4 v1.16 shows the mode from before the takeoff or landing again (OFFBOARD
                # after an offboard flight); the fast stub resets to hold
                before = self.mode_before_auto if self.profile.px4_timings else None
                self.user_mode = before or NavState.LOITER

    def _update_tilt(self, accel_world: np.ndarray, dt: float) -> None:
        """Roll and pitch a multicopter needs for its horizontal acceleration (reported only)."""
        if self.on_ground:
            self.roll = self.pitch = 0.0
            return
        a_ned = frames.world_velocity_to_ned(accel_world)
        c, s = math.cos(self.yaw_ned), math.sin(self.yaw_ned)
        a_fwd, a_right = c * a_ned[0] + s * a_ned[1], -s * a_ned[0] + c * a_ned[1]
        k = 1.0 - math.exp(-dt / 0.1)   # the attitude loop is not instantaneous either
        self.pitch += k * (-math.atan2(a_fwd, GRAVITY) - self.pitch)
        self.roll += k * (math.atan2(a_right, GRAVITY) - self.roll)

    def _track_yaw(self, dt: float) -> None:
        if self.yaw_target is None or not self.armed or self.on_ground:
            return
        err = math.atan2(math.sin(self.yaw_target - self.yaw_ned), math.cos(self.yaw_target - self.yaw_ned))
        step = max(-YAW_RATE_MAX * dt, min(YAW_RATE_MAX * dt, err))
        self.yaw_ned = math.atan2(math.sin(self.yaw_ned + step), math.cos(self.yaw_ned + step))

    # ------------------------------------------------------------------ telemetry

    def send_due_telemetry(self, now: float) -> None:
        self.telemetry.send_due(self, now)

    def time_boot_ms(self, now: float) -> int:
        return int((now - self.boot_time) * 1000) & 0xFFFFFFFF

    def summary(self, now: float) -> dict:
        """A JSON-able snapshot (for the control port's status query and logs)."""
        p = self.dyn.position
        return {"index": self.config.index, "sysid": self.sysid, "armed": self.armed,
                "mode": self.nav.name, "user_mode": self.user_mode.name,
                "on_ground": self.on_ground, "position": [round(float(v), 4) for v in p],
                "velocity": [round(float(v), 4) for v in self.dyn.velocity],
                "position_valid": self.position_valid(now),
                "vision_accepted": self.vision_accepted, **self.stats}


def _param_id(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0]


_HANDLERS: dict[str, Callable] = {
    "COMMAND_LONG": Vehicle._on_command_long,
    "COMMAND_INT": Vehicle._on_command_int,
    "SET_POSITION_TARGET_LOCAL_NED": Vehicle._on_set_position_target_local_ned,
    "SET_POSITION_TARGET_GLOBAL_INT": Vehicle._on_set_position_target_global_int,
    "VISION_POSITION_ESTIMATE": Vehicle._on_vision_position_estimate,
    "ODOMETRY": Vehicle._on_odometry,
    "ATT_POS_MOCAP": Vehicle._on_att_pos_mocap,
    "PARAM_REQUEST_LIST": Vehicle._on_param_request_list,
    "PARAM_REQUEST_READ": Vehicle._on_param_request_read,
    "PARAM_SET": Vehicle._on_param_set,
    "TIMESYNC": Vehicle._on_timesync,
    "PING": Vehicle._on_ping,
    "MISSION_REQUEST_LIST": Vehicle._on_mission_request_list,
}

_COMMANDS: dict[int, Callable] = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: Vehicle._cmd_arm_disarm,
    M.MAV_CMD_DO_SET_MODE: Vehicle._cmd_do_set_mode,
    M.MAV_CMD_NAV_TAKEOFF: Vehicle._cmd_takeoff,
    M.MAV_CMD_NAV_LAND: Vehicle._cmd_land,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: Vehicle._cmd_rtl,
    M.MAV_CMD_DO_FLIGHTTERMINATION: Vehicle._cmd_flight_termination,
    M.MAV_CMD_DO_CHANGE_SPEED: Vehicle._cmd_change_speed,
    M.MAV_CMD_DO_SET_HOME: Vehicle._cmd_set_home,
    M.MAV_CMD_DO_REPOSITION: Vehicle._cmd_reposition,
    M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: Vehicle._cmd_reboot,
    M.MAV_CMD_SET_MESSAGE_INTERVAL: Vehicle._cmd_set_message_interval,
    M.MAV_CMD_GET_MESSAGE_INTERVAL: Vehicle._cmd_get_message_interval,
    M.MAV_CMD_REQUEST_MESSAGE: Vehicle._cmd_request_message,
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: Vehicle._cmd_request_autopilot_capabilities,
    M.MAV_CMD_REQUEST_PROTOCOL_VERSION: Vehicle._cmd_request_protocol_version,
}
