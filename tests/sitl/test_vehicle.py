"""The vehicle's PX4 behaviour, driven message by message without sockets (a fake clock)."""

import math

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from sitl.dynamics import DynamicsSpec
from sitl.params import MAV_PARAM_TYPE_INT32, encode_value
from sitl.vehicle import Vehicle, VehicleConfig

NAN = math.nan
GCS = M.MAVLink(None, srcSystem=245, srcComponent=190)


def wire(msg):
    """Encode and decode, so the vehicle sees a message exactly as from the network."""
    return GCS.parse_buffer(msg.pack(GCS))[0]


class Sim:
    def __init__(self, start=(0.0, 0.0, 0.0), params=None, dynamics=None, index=0):
        self.t = 0.0
        self.out = []
        cfg = VehicleConfig(index=index, start=start, params=params or {},
                            dynamics=dynamics or DynamicsSpec(model="first_order", lag_s=0.1))
        self.v = Vehicle(cfg, self.t, self.out.append)

    def send(self, msg):
        self.v.handle(wire(msg), self.t)

    def cmd(self, command, *params, target=1):
        p = list(params) + [0.0] * (7 - len(params))
        self.send(M.MAVLink_command_long_message(target, 1, command, 0, *p))
        acks = [m for m in self.out if m.get_type() == "COMMAND_ACK" and m.command == command]
        return acks[-1].result if acks else None

    def run(self, seconds, dt=0.01, each=None):
        for _ in range(round(seconds / dt)):
            self.t += dt
            if each:
                each(self)
            self.v.step(dt, self.t)

    def velocity_setpoint(self, vn, ve, vd):
        self.send(M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x9C7, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0))

    def heartbeat_mode(self):
        self.v.send_heartbeat(self.t)
        return mavutil.mode_string_v10(wire(self.out[-1]))

    def take_off(self):
        assert self.cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert self.cmd(M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7) == M.MAV_RESULT_ACCEPTED
        self.run(6.0)


def test_takeoff_with_nan_altitude_climbs_to_mis_takeoff_alt_then_holds():
    s = Sim(params={"MIS_TAKEOFF_ALT": 1.5})
    s.take_off()
    assert s.v.dyn.position[2] == pytest.approx(1.5, abs=0.12)
    assert s.heartbeat_mode() == "LOITER"
    assert s.v.landed_state() == M.MAV_LANDED_STATE_IN_AIR


def test_land_touches_down_then_disarms_after_com_disarm_land():
    s = Sim(params={"MIS_TAKEOFF_ALT": 1.0, "COM_DISARM_LAND": 1.0})
    s.take_off()
    assert s.cmd(M.MAV_CMD_NAV_LAND, *[NAN] * 7) == M.MAV_RESULT_ACCEPTED
    s.run(0.5)
    assert s.v.landed_state() == M.MAV_LANDED_STATE_LANDING
    t_land = s.t
    while not s.v.on_ground:
        s.run(0.01)
    # about 1 m at MPC_LAND_SPEED 0.7 m/s
    assert s.t - t_land == pytest.approx(1.0 / 0.7 - 0.5, abs=0.3)
    s.run(0.9)
    assert s.v.armed                         # touched down, disarm timer running
    s.run(0.2)
    assert not s.v.armed


def test_arm_is_refused_without_a_position_estimate_then_accepted_with_vision():
    s = Sim(params={"EKF2_EV_CTRL": 1, "EKF2_GPS_CTRL": 0})
    assert s.cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert not s.v.armed
    # no position estimate -> no LOCAL_POSITION_NED at all (MAVSDK's only position source)
    s.out.clear()
    s.v.send_due_telemetry(s.t + 1.0)
    assert not [m for m in s.out if m.get_type() == "LOCAL_POSITION_NED"]
    s.send(M.MAVLink_vision_position_estimate_message(0, 0.0, 0.0, 0.0, 0, 0, 0, [NAN] + [0.0] * 20, 0))
    assert s.cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED


def test_vision_is_the_reported_position_when_configured():
    s = Sim(start=(1.0, 2.0, 0.0), params={"EKF2_EV_CTRL": 1, "EKF2_GPS_CTRL": 0})
    # the mocap says the vehicle is 0.3 m further north than the truth: the estimate follows it
    s.send(M.MAVLink_odometry_message(0, M.MAV_FRAME_LOCAL_FRD, M.MAV_FRAME_BODY_FRD, 1.3, -2.0, 0.0,
                                      [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [NAN] + [0.0] * 20, [NAN] + [0.0] * 20))
    p, _ = s.v.local_ned(s.t)
    np.testing.assert_allclose(p, [1.3, -2.0, 0.0], atol=1e-9)
    s.t += 6.0   # EKF2_NOAID_TOUT 5 s without vision: no position any more
    assert not s.v.position_valid(s.t)


def test_local_position_ned_is_world_aligned_with_world_origin():
    s = Sim(start=(1.0, 2.0, 0.5))
    s.v.send_due_telemetry(s.t)
    lp = [m for m in s.out if m.get_type() == "LOCAL_POSITION_NED"][-1]
    assert (lp.x, lp.y, lp.z) == pytest.approx((1.0, -2.0, -0.5))


def test_offboard_refused_when_armed_without_setpoints_accepted_with_them():
    s = Sim(params={"MIS_TAKEOFF_ALT": 1.0})
    s.take_off()
    assert s.cmd(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert s.heartbeat_mode() == "LOITER"
    s.velocity_setpoint(0, 0, 0)
    assert s.cmd(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_ACCEPTED
    s.run(0.1)
    assert s.heartbeat_mode() == "OFFBOARD"


def stream(vn, ve, vd):
    def each(s):
        if round(s.t * 100) % 5 == 0:   # 20 Hz, as MAVSDK
            s.velocity_setpoint(vn, ve, vd)
    return each


def test_velocity_setpoints_fly_and_speed_is_limited_by_mpc_xy_vel_max():
    s = Sim(params={"MIS_TAKEOFF_ALT": 1.0, "MPC_XY_VEL_MAX": 2.0})
    s.take_off()
    s.velocity_setpoint(0, 0, 0)
    s.cmd(M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
    s.run(2.0, each=stream(1.0, 0.0, 0.0))
    _, v = s.v.local_ned(s.t)
    assert v == pytest.approx([1.0, 0.0, 0.0], abs=0.05)
    s.run(3.0, each=stream(5.0, 0.0, 0.0))
    _, v = s.v.local_ned(s.t)
    assert v[0] == pytest.approx(2.0, abs=0.05)


def test_setpoint_loss_falls_back_after_com_of_loss_t_and_returns_when_they_resume():
    s = Sim(params={"MIS_TAKEOFF_ALT": 1.0, "COM_OF_LOSS_T": 0.5})
    s.take_off()
    s.velocity_setpoint(0, 0, 0)
    s.cmd(M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
    s.run(1.0, each=stream(0.5, 0, 0))
    assert s.heartbeat_mode() == "OFFBOARD"
    s.run(0.45)
    assert s.heartbeat_mode() == "OFFBOARD"
    s.run(0.1)
    assert s.heartbeat_mode() == "POSCTL"          # COM_OBL_RC_ACT 0: position mode
    s.run(2.0)
    _, v = s.v.local_ned(s.t)
    assert abs(v[0]) < 0.05                          # holds, does not keep the last velocity
    # PX4's fallback is not latched: the user's intention is still OFFBOARD
    s.run(0.2, each=stream(0.5, 0, 0))
    assert s.heartbeat_mode() == "OFFBOARD"


def test_offboard_loss_action_land():
    s = Sim(params={"MIS_TAKEOFF_ALT": 1.0, "COM_OBL_RC_ACT": 4})
    s.take_off()
    s.velocity_setpoint(0, 0, 0)
    s.cmd(M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
    s.run(1.5)
    assert s.heartbeat_mode() == "LAND"


def test_position_setpoint_is_reached():
    s = Sim(params={"MIS_TAKEOFF_ALT": 1.0})
    s.take_off()

    def each(sim):
        if round(sim.t * 100) % 5 == 0:
            sim.send(M.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x9F8, 2.0, -1.0, -1.5, 0, 0, 0, 0, 0, 0, 0, 0))
    each(s)
    assert s.cmd(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_ACCEPTED
    s.run(8.0, each=each)
    p, _ = s.v.local_ned(s.t)
    assert p == pytest.approx([2.0, -1.0, -1.5], abs=0.05)


def test_every_command_is_acknowledged_unknown_ones_unsupported_and_other_systems_ignored():
    s = Sim()
    assert s.cmd(31999) == M.MAV_RESULT_UNSUPPORTED
    assert s.cmd(M.MAV_CMD_NAV_LOITER_UNLIM) == M.MAV_RESULT_UNSUPPORTED
    assert s.cmd(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
    assert [m for m in s.out if m.get_type() == "AUTOPILOT_VERSION"]
    assert s.cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1) == M.MAV_RESULT_ACCEPTED
    assert s.v.telemetry.interval_us(M.MAVLINK_MSG_ID_ATTITUDE) == -1
    n = len(s.out)
    s.send(M.MAVLink_command_long_message(7, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0))   # sysid 7: not us
    assert len(s.out) == n
    ack = [m for m in s.out if m.get_type() == "COMMAND_ACK"][-1]
    assert (ack.target_system, ack.target_component) == (245, 190)   # MAVSDK matches acks on these


def test_set_message_interval_changes_the_rate():
    s = Sim()
    s.cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100_000)   # 10 Hz
    s.out.clear()
    for k in range(200):
        s.v.send_due_telemetry(s.t + k * 0.005)
    n = len([m for m in s.out if m.get_type() == "LOCAL_POSITION_NED"])
    assert 9 <= n <= 11


def test_params_use_px4_names_defaults_and_bytewise_int32():
    s = Sim()
    s.send(M.MAVLink_param_request_read_message(1, 1, b"COM_OF_LOSS_T", -1))
    pv = [m for m in s.out if m.get_type() == "PARAM_VALUE"][-1]
    assert pv.param_id == "COM_OF_LOSS_T" and pv.param_value == pytest.approx(1.0)
    s.send(M.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", encode_value(5, MAV_PARAM_TYPE_INT32),
                                       MAV_PARAM_TYPE_INT32))
    assert s.v.params["COM_OBL_RC_ACT"] == 5
    s.send(M.MAVLink_param_request_read_message(1, 1, b"MIS_TAKEOFF_ALT", -1))
    assert [m for m in s.out if m.get_type() == "PARAM_VALUE"][-1].param_value == pytest.approx(2.5)


def test_disarm_in_air_is_refused_unless_forced():
    s = Sim(params={"MIS_TAKEOFF_ALT": 1.0})
    s.take_off()
    assert s.cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert s.cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == M.MAV_RESULT_ACCEPTED
    s.run(1.0)
    assert s.v.on_ground   # a disarmed multicopter falls


def test_attitude_tilts_nose_down_when_accelerating_north():
    s = Sim(params={"MIS_TAKEOFF_ALT": 1.0})
    s.take_off()
    s.velocity_setpoint(0, 0, 0)
    s.cmd(M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
    s.run(0.3, each=stream(2.0, 0, 0))
    assert s.v.pitch < math.radians(-10) and abs(s.v.roll) < 1e-6
    s.run(3.0, each=stream(2.0, 0, 0))
    assert abs(s.v.pitch) < math.radians(1)   # steady speed: level again


def test_body_frame_velocity_is_rotated_by_the_yaw():
    s = Sim(params={"MIS_TAKEOFF_ALT": 1.0})
    s.take_off()
    s.v.yaw_ned = math.pi / 2      # facing east

    def each(sim):
        if round(sim.t * 100) % 5 == 0:   # forward 1 m/s, as MAVSDK set_velocity_body
            sim.send(M.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, M.MAV_FRAME_BODY_NED, 0x9C7 | 1024, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0))
    each(s)
    s.cmd(M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
    s.run(2.0, each=each)
    _, v = s.v.local_ned(s.t)
    assert v == pytest.approx([0.0, 1.0, 0.0], abs=0.05)


def test_losing_the_vision_position_in_the_air_descends():
    s = Sim(params={"EKF2_EV_CTRL": 1, "EKF2_GPS_CTRL": 0, "MIS_TAKEOFF_ALT": 1.0, "EKF2_NOAID_TOUT": 1_000_000})

    def vision(sim):
        if sim.t < 7.0 and round(sim.t * 100) % 5 == 0:
            p = -sim.v.dyn.position   # world -> NED: (x, -y, -z); here x = y = 0
            sim.send(M.MAVLink_vision_position_estimate_message(0, 0.0, 0.0, float(p[2]), 0, 0, 0,
                                                                [NAN] + [0.0] * 20, 0))
    vision(s)
    assert s.heartbeat_mode() == "LOITER"          # on the ground: no failsafe mode shown
    assert s.cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert s.cmd(M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7) == M.MAV_RESULT_ACCEPTED
    s.run(6.9, each=vision)
    assert s.heartbeat_mode() == "LOITER" and not s.v.on_ground
    s.run(1.2, each=vision)                          # vision stopped at 7 s, EKF2_NOAID_TOUT 1 s
    assert s.heartbeat_mode() == "LAND"


def test_land_descends_where_it_is_not_where_it_last_held():
    """PX4's AUTO_LAND lands at the current position; flying offboard away from the takeoff hold
    point and then landing must not drift back to that point."""
    s = Sim(params={"MIS_TAKEOFF_ALT": 1.0})
    s.take_off()
    s.run(0.3, each=lambda sim: sim.velocity_setpoint(1.0, 0.0, 0.0))
    assert s.cmd(M.MAV_CMD_DO_SET_MODE, 1 | 128, 6) == M.MAV_RESULT_ACCEPTED  # OFFBOARD
    s.run(3.0, each=lambda sim: sim.velocity_setpoint(1.0, 0.0, 0.0))
    s.run(1.0, each=lambda sim: sim.velocity_setpoint(0.0, 0.0, 0.0))
    here = s.v.dyn.position.copy()
    assert here[0] > 2.0  # flew north (world +x) well away from the hold point at x = 0
    assert s.cmd(M.MAV_CMD_NAV_LAND, *[NAN] * 7) == M.MAV_RESULT_ACCEPTED
    while not s.v.on_ground:
        s.run(0.05)
    assert np.hypot(*(s.v.dyn.position[:2] - here[:2])) < 0.2


def test_a_command_whose_handler_fails_is_still_acknowledged(monkeypatch):
    import sitl.vehicle as vehicle

    def broken(self, p, msg, now, is_int):
        raise RuntimeError("handler bug")

    monkeypatch.setitem(vehicle._COMMANDS, M.MAV_CMD_NAV_LAND, broken)
    s = Sim()
    with pytest.raises(RuntimeError):
        s.cmd(M.MAV_CMD_NAV_LAND)
    acks = [m for m in s.out if m.get_type() == "COMMAND_ACK" and m.command == M.MAV_CMD_NAV_LAND]
    assert [a.result for a in acks] == [M.MAV_RESULT_FAILED]


def test_a_busy_world_thins_only_the_fast_streams_nobody_asked_for():
    from sitl.telemetry import TelemetryScheduler

    s = Sim()
    tel = TelemetryScheduler(0.0)
    tel.set_interval(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20_000, 0.0)   # a client asked for 50 Hz
    tel.rate_scale = 4.0
    s.out.clear()
    for k in range(1, 201):                                               # 2 s at 100 Hz
        tel.send_due(s.v, k * 0.01)
    count = lambda name: sum(1 for m in s.out if m.get_type() == name)
    assert count("LOCAL_POSITION_NED") >= 95                              # requested: full rate
    assert count("ATTITUDE") <= 55                                        # default 100 Hz: thinned
    assert count("HEARTBEAT") >= 2                                        # slow streams: untouched
