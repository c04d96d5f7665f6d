"""scripts/px4-vs-stub's pieces that need no PX4: judging, printing, the UDP tap."""

import math
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from sitl.compare import METRICS, Tap, describe, format_lines, format_table, judge, px4_api_port


def metric(key):
    return next(m for m in METRICS if m.key == key)


def test_judge_by_kind():
    assert judge(metric("extra_heartbeat_on_mode"), [False, False], [False])
    assert not judge(metric("extra_heartbeat_on_mode"), [True], [False])
    t = metric("takeoff_to_alt_s")
    assert judge(t, [6.0, 7.0], [6.5, 8.0])
    assert not judge(t, [2.6, 2.7], [7.0, 2.65])           # one lucky PX4 run is not enough
    assert not judge(t, [1.0], [math.inf]) and judge(t, [math.inf], [math.inf])
    noisy = metric("ground_z_m")
    assert not judge(noisy, [0.0, 0.0, 0.0], [-0.4, 0.1, 0.3])   # exact where PX4 is noisy
    assert judge(noisy, [0.2, -0.3], [-0.4, 0.1])
    assert not judge(metric("leg_speed_mps"), [1.0, 1.0], [0.75, 0.7])
    assert not judge(metric("api_bytes_per_s"), [5000.0], [22000.0])
    assert not judge(t, [], [1.0])


def test_describe_and_print():
    assert describe([1.234, 2.0], "s") == "1.23..2.00 s"
    assert describe([math.inf], "s") == "never s"
    assert describe(["a", "b", "c"], "") == "a (and 2 other answers)"
    runs = [{"takeoff_to_alt_s": 2.6, "api_by_message": {"HEARTBEAT": [1.0, 21]}}]
    px4 = [{"takeoff_to_alt_s": 7.0, "api_by_message": {"HEARTBEAT": [0.9, 19]}}, {"error": "timed out"}]
    lines = format_lines([("stub", runs), ("PX4", px4)])
    assert any(l.startswith("DIFF takeoff: to 90 %") and "stub: 2.60 s; PX4: 7.00 s" in l for l in lines)
    assert "FAIL PX4: timed out" in lines
    table = format_table([("stub", runs), ("PX4", px4)])
    assert table[0].startswith("| fact | stub (1 of 1 runs flown through) | PX4 (1 of 2 runs flown through)")
    assert "| HEARTBEAT | 1.0 / 21 | 0.9 / 19 |" in table


def test_px4_instances_above_nine_share_one_api_port():
    assert [px4_api_port(n) for n in (0, 9, 10, 40)] == [14540, 14549, 14549, 14549]


@pytest.mark.slow
def test_tap_relays_times_and_drops_setpoints():
    from sitl.faults import query_status
    from sitl_procs import free_udp_block, run_sitl

    base = free_udp_block(2)
    with run_sitl("--vehicles", "1", "--base-port", str(base), "--gcs-port", str(base + 1)) as stub:
        tap = Tap(base, base + 1)

        def setpoints_flown():
            return query_status(stub.control_port)["vehicles"][0]["setpoints"]

        client = mavutil.mavlink_connection(f"udpin:127.0.0.1:{tap.client_port}", source_system=250,
                                            source_component=190)
        try:
            assert client.wait_heartbeat(timeout=10) is not None       # relayed to the client
            # and recorded, both links: the GCS link's first message may come a beat later
            deadline = time.monotonic() + 10.0
            while not tap.gcs_heard and time.monotonic() < deadline:
                time.sleep(0.05)
            assert tap.since(0, "HEARTBEAT") and tap.gcs_heard
            def setpoint():
                client.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x9C7,
                                                              0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
            setpoint()
            end = time.monotonic() + 5
            while setpoints_flown() < 1 and time.monotonic() < end:
                time.sleep(0.05)
            assert setpoints_flown() == 1
            tap.drop_setpoints = True
            for _ in range(5):
                setpoint()
                time.sleep(0.05)
            end = time.monotonic() + 5
            while tap.dropped < 5 and time.monotonic() < end:
                time.sleep(0.05)
            assert tap.dropped == 5 and setpoints_flown() == 1
        finally:
            client.close()
            tap.close()
