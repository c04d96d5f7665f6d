"""The options that bring a stub vehicle closer to a real PX4 SIH (sitl/profile.py), each on
its own, and that the defaults stay the fast, exact stub."""

import math
import time

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from companion.errors import ConfigError
from sitl.cli import _layout, build_parser
from sitl.dynamics import DynamicsSpec
from sitl.estimator import EstimatorError
from sitl.layout import file_layout
from sitl.profile import PX4_LAND_DETECT_S, PX4_LIKE, PX4_SPOOL_UP_S, AutopilotProfile
from sitl.vehicle import Vehicle, VehicleConfig

NAN = math.nan
GCS = M.MAVLink(None, srcSystem=245, srcComponent=190)


def wire(msg):
    return GCS.parse_buffer(msg.pack(GCS))[0]


class Sim:
    """One vehicle on a fake clock (as tests/sitl/test_vehicle.py), with a profile."""

    def __init__(self, seed=1, params=None, **profile):
        self.t = 0.0
        self.out = []
        cfg = VehicleConfig(index=0, start=(0.0, 0.0, 0.0), params={"MIS_TAKEOFF_ALT": 2.5, **(params or {})},
                            dynamics=DynamicsSpec(model="first_order", lag_s=0.1, seed=seed),
                            autopilot=AutopilotProfile(**profile))
        self.v = Vehicle(cfg, self.t, self.out.append)

    def cmd(self, command, *params):
        p = list(params) + [0.0] * (7 - len(params))
        self.v.handle(wire(M.MAVLink_command_long_message(1, 1, command, 0, *p)), self.t)
        acks = [m for m in self.out if m.get_type() == "COMMAND_ACK" and m.command == command]
        return acks[-1].result if acks else None

    def run_until(self, pred, limit_s, dt=0.01, each=None):
        """Step until pred() holds; the simulated seconds it took (inf: not within limit_s)."""
        t0 = self.t
        while self.t - t0 < limit_s:
            if pred():
                return self.t - t0
            self.t += dt
            if each:
                each(self)
            self.v.step(dt, self.t)
        return math.inf

    def z_estimate(self):
        return float(self.v.estimated_position(self.t)[2])

    def heartbeats(self):
        return [m for m in self.out if m.get_type() == "HEARTBEAT"]

    def take_off(self):
        assert self.cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert self.cmd(M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7) == M.MAV_RESULT_ACCEPTED
        home_z = float(self.v.home[2])
        return self.run_until(lambda: self.z_estimate() - home_z >= 0.9 * 2.5, 30)


def test_the_default_profile_is_the_fast_exact_stub():
    assert AutopilotProfile() == AutopilotProfile(timings="stub", heartbeat_on_change=True, acks_to_sender=False,
                                                  gps_height_noise_m=0.0, ekf_position_noise_m=0.0,
                                                  streams="stub")
    s = Sim()
    assert s.z_estimate() == 0.0 and float(s.v.home[2]) == 0.0
    assert s.take_off() < 3.5


def test_px4_timings_spool_up_and_ramp_the_takeoff_but_stay_within_px4s_range():
    fast, px4 = Sim().take_off(), Sim(timings="px4").take_off()
    # PX4 v1.16 SIH measured 5.4-11 s to 90 % of 2.5 m (sitl/README.md); the stub ~2.7 s
    assert px4 > fast + PX4_SPOOL_UP_S
    assert 4.5 < px4 < 8.0


def land_times(s):
    assert s.cmd(M.MAV_CMD_NAV_LAND, *[NAN] * 7) == M.MAV_RESULT_ACCEPTED
    touch = s.run_until(lambda: s.v.on_ground, 30)
    detected = touch + s.run_until(lambda: s.v.landed_state(s.t) == M.MAV_LANDED_STATE_ON_GROUND, 10)
    disarmed = detected + s.run_until(lambda: not s.v.armed, 10)
    return touch, detected, disarmed


def test_px4_timings_crawl_the_last_metre_and_wait_for_the_land_detector():
    fast, px4 = Sim(), Sim(timings="px4")
    fast.take_off(), px4.take_off()
    fast.run_until(lambda: False, 3), px4.run_until(lambda: False, 3)
    f_touch, f_detected, f_disarmed = land_times(fast)
    p_touch, p_detected, p_disarmed = land_times(px4)
    assert f_detected == pytest.approx(f_touch, abs=0.02)          # the stub: landed at touchdown
    assert p_touch > f_touch + 1.5                                   # 1 m at 0.3 m/s instead of 0.7 m/s
    assert p_detected - p_touch == pytest.approx(PX4_LAND_DETECT_S, abs=0.05)
    assert p_disarmed - p_detected == pytest.approx(2.0, abs=0.05)   # COM_DISARM_LAND from the verdict
    assert 8.0 < p_disarmed < 12.0                                   # PX4 measured 9-13 s


def stream_zero(s):
    if round(s.t * 100) % 5 == 0:
        s.v.handle(wire(M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x9C7, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)), s.t)


def mode_after_an_offboard_flight(**profile):
    s = Sim(**profile)
    s.take_off()
    s.run_until(lambda: False, 0.5, each=stream_zero)
    assert s.cmd(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_ACCEPTED
    s.run_until(lambda: False, 0.5, each=stream_zero)
    assert s.cmd(M.MAV_CMD_NAV_LAND, *[NAN] * 7) == M.MAV_RESULT_ACCEPTED
    assert s.run_until(lambda: not s.v.armed, 30) < 30
    s.run_until(lambda: False, 2.0)          # no setpoints any more
    s.v.send_heartbeat(s.t)
    return mavutil.mode_string_v10(wire(s.out[-1]))


def test_px4_timings_show_offboard_again_after_the_auto_disarm():
    assert mode_after_an_offboard_flight() == "LOITER"
    assert mode_after_an_offboard_flight(timings="px4") == "OFFBOARD"   # as PX4 v1.16 SIH


def test_no_heartbeat_on_change_leaves_a_change_to_the_next_regular_heartbeat():
    for on_change, extra in ((True, 1), (False, 0)):
        s = Sim(heartbeat_on_change=on_change)
        before = len(s.heartbeats())
        assert s.cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert s.cmd(M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7) == M.MAV_RESULT_ACCEPTED
        s.run_until(lambda: False, 0.05)
        assert len(s.heartbeats()) - before == extra * 2     # arming, and AUTO TAKEOFF
        s.v.send_due_telemetry(s.t)                          # the regular one still says it all
        hb = wire(s.heartbeats()[-1])
        assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and mavutil.mode_string_v10(hb) == "TAKEOFF"


def test_gps_height_noise_puts_ground_and_home_off_zero_and_wanders_slowly():
    offsets, homes = [], []
    for seed in range(12):
        s = Sim(seed=seed, gps_height_noise_m=0.3)
        offsets.append(s.z_estimate())
        assert s.cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        homes.append(float(s.v.home[2]))
        assert s.v.dyn.position[2] == 0.0                    # the truth sits on the floor
    assert max(map(abs, offsets)) > 0.15                      # the ground is not at z = 0
    assert homes == pytest.approx(offsets, abs=0.02)          # home is where the estimate said
    # slow: between two 30 Hz samples it moves by millimetres, over 20 s by decimetres
    e = EstimatorError(0.0, 0.3, seed=3)
    zs = []
    for _ in range(2000):
        e.step(0.01)
        zs.append(e.offset[2])
    steps = np.abs(np.diff(zs[::3]))
    assert steps.max() < 0.02
    assert 0.1 < max(zs) - min(zs) < 2.0
    assert e.offset[0] == 0.0 and e.offset[1] == 0.0          # height only


def test_takeoff_climbs_relative_to_a_noisy_home_and_the_truth_follows_the_estimate():
    s = Sim(seed=5, gps_height_noise_m=0.3)
    assert s.take_off() < 5.0
    s.run_until(lambda: False, 2.0)
    est, truth = s.z_estimate(), float(s.v.dyn.position[2])
    assert est - float(s.v.home[2]) == pytest.approx(2.5, abs=0.15)   # the estimate holds home + 2.5
    assert truth == pytest.approx(est - float(s.v.estimator.offset[2]), abs=1e-9)


def test_ekf_position_noise_moves_the_horizontal_estimate_not_its_velocity():
    s = Sim(seed=2, ekf_position_noise_m=0.2)
    s.take_off()
    s.run_until(lambda: False, 5.0)
    p, v = s.v.local_ned(s.t)
    off = s.v.estimator.offset
    assert abs(off[0]) + abs(off[1]) > 0.01 and off[2] == 0.0
    truth = s.v.dyn.measured_position()
    assert np.allclose(p[:2], [truth[0] + off[0], -(truth[1] + off[1])])
    truth_v = s.v.dyn.measured_velocity()
    assert np.allclose(v[:2], [truth_v[0], -truth_v[1]])


def test_px4_streams_add_px4s_messages():
    def sent(**profile):
        s = Sim(**profile)
        for k in range(100):       # one second of telemetry at 100 Hz
            s.t += 0.01
            s.v.send_due_telemetry(s.t)
        return {m.get_type() for m in s.out}, len(s.out), sum(len(wire(m).get_msgbuf()) for m in s.out)
    kinds, n, size = sent()
    kinds_px4, n_px4, size_px4 = sent(streams="px4")
    assert {"HIGHRES_IMU", "ODOMETRY", "ATTITUDE_QUATERNION", "ALTITUDE", "SERVO_OUTPUT_RAW"} <= kinds_px4 - kinds
    assert n_px4 > 1.7 * n and size_px4 > 3 * size


def test_command_line_and_vehicles_file_choose_the_profile(tmp_path):
    layout = _layout(build_parser().parse_args(["--vehicles", "2", "--px4-like"]))
    assert all(v.autopilot == PX4_LIKE for v in layout.vehicles)
    layout = _layout(build_parser().parse_args(["--vehicles", "1", "--px4-timings", "--gps-height-noise", "0.4",
                                                "--no-heartbeat-on-change", "--acks-to-sender"]))
    ap = layout.vehicles[0].autopilot
    assert (ap.timings, ap.gps_height_noise_m, ap.heartbeat_on_change, ap.acks_to_sender, ap.streams) == \
        ("px4", 0.4, False, True, "stub")
    f = tmp_path / "swarm.yaml"
    f.write_text("vehicles:\n  - {start: [0, 0], autopilot: {timings: px4}}\n  - {start: [1, 0]}\n")
    vs = file_layout(str(f)).vehicles
    assert vs[0].autopilot.timings == "px4" and vs[1].autopilot == AutopilotProfile()
    f.write_text("vehicles:\n  - {start: [0, 0], autopilot: {timing: px4}}\n")
    with pytest.raises(ConfigError, match=r"vehicles\[0\]\.autopilot.*timing"):
        file_layout(str(f))
    f.write_text("vehicles:\n  - {start: [0, 0], autopilot: {gps_height_noise_m: -1}}\n")
    with pytest.raises(ConfigError, match="gps_height_noise_m"):
        file_layout(str(f))
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--gps-height-noise", "nan"])


@pytest.mark.slow
def test_acks_to_sender_keeps_acknowledgements_off_the_gcs_link():
    from sitl_procs import free_udp_block, run_sitl

    for extra, acks_on_gcs in (((), True), (("--acks-to-sender",), False)):
        base = free_udp_block(2)
        with run_sitl("--vehicles", "1", "--base-port", str(base), "--gcs-port", str(base + 1), *extra):
            api = mavutil.mavlink_connection(f"udpin:127.0.0.1:{base}", source_system=250, source_component=190)
            gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{base + 1}", source_system=255, source_component=190)
            try:
                assert api.wait_heartbeat(timeout=10) and gcs.wait_heartbeat(timeout=10)
                api.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_HOME_POSITION,
                                          0, 0, 0, 0, 0, 0)
                got_api = got_gcs = False
                end = time.monotonic() + 3.0
                while time.monotonic() < end and not (got_api and (got_gcs or not acks_on_gcs)):
                    got_api |= api.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.05) is not None
                    got_gcs |= gcs.recv_match(type="COMMAND_ACK", blocking=False) is not None
                if not acks_on_gcs:      # give a copy time to arrive if one were sent
                    end = time.monotonic() + 0.5
                    while time.monotonic() < end:
                        got_gcs |= gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.05) is not None
                assert got_api
                assert got_gcs == acks_on_gcs
            finally:
                api.close()
                gcs.close()


def test_px4_timings_finish_the_takeoff_within_nav_mc_alt_rad_and_answer_offboard_slowly():
    def fly(**profile):
        s = Sim(**profile)
        assert s.cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert s.cmd(M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7) == M.MAV_RESULT_ACCEPTED
        s.run_until(lambda: s.v.nav.name == "TAKEOFF", 1)        # it boots in AUTO LOITER
        s.run_until(lambda: s.v.nav.name == "LOITER", 20)
        height_at_hold = s.z_estimate() - float(s.v.home[2])
        s.run_until(lambda: False, 4.0)
        s.run_until(lambda: False, 0.5, each=stream_zero)
        assert s.cmd(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_ACCEPTED
        speeds = []

        def north(sim):
            if round(sim.t * 100) % 5 == 0:
                sim.v.handle(wire(M.MAVLink_set_position_target_local_ned_message(
                    0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x9C7, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0)), sim.t)
            speeds.append(sim.v.local_ned(sim.t)[1][0])
        s.run_until(lambda: False, 3.0, each=north)
        return height_at_hold, float(np.mean(speeds[len(speeds) // 2:]))

    fast_height, fast_speed = fly()
    px4_height, px4_speed = fly(timings="px4")
    assert fast_height == pytest.approx(2.5, abs=0.1) and fast_speed > 0.95
    assert px4_height == pytest.approx(2.5 - 0.8, abs=0.1)        # NAV_MC_ALT_RAD
    assert 0.6 < px4_speed < 0.85                                   # PX4 SIH measured 0.6-0.8 m/s


def test_ekf_velocity_noise_drifts_a_velocity_only_vehicle_and_a_held_track_stops_it():
    def hover(hold: bool):
        s = Sim(seed=4, ekf_velocity_noise_mps=0.3)
        s.take_off()
        s.run_until(lambda: False, 0.5, each=stream_zero)
        assert s.cmd(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_ACCEPTED
        here, _ = s.v.local_ned(s.t)

        def zero(sim):
            if round(sim.t * 100) % 5 == 0:
                # type mask: velocity only (x, y ignored) or position + velocity, z held
                mask = 0x9C0 if hold else 0x9C3
                sim.v.handle(wire(M.MAVLink_set_position_target_local_ned_message(
                    0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, here[0], here[1], here[2], 0, 0, 0, 0, 0, 0, 0, 0)),
                    sim.t)
        start = s.v.dyn.measured_position()[:2].copy()
        reported = []
        s.run_until(lambda: False, 10.0, each=lambda sim: (zero(sim), reported.append(sim.v.local_ned(sim.t)[1][:2])))
        drift = float(np.hypot(*(s.v.dyn.measured_position()[:2] - start)))
        return drift, float(np.abs(np.array(reported[len(reported) // 2:])).max())

    drift_velocity_only, reported_speed = hover(hold=False)
    drift_held, _ = hover(hold=True)
    # the estimate says it stands still while the truth drifts by the estimate's velocity error
    assert reported_speed < 0.1
    assert drift_velocity_only > 0.5
    # the position in the setpoint holds the estimate, which stays with the truth
    assert drift_held < 0.3 * drift_velocity_only
    assert Sim(ekf_velocity_noise_mps=0.0).v.estimator.velocity_offset.tolist() == [0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="ekf_velocity_noise_mps"):
        AutopilotProfile(ekf_velocity_noise_mps=-0.1)
