"""Time on the own pose: capture time from Motive's latency, autopilot samples read as one tuple,
and the pose source's wake-up wired to the flight edge."""

from types import SimpleNamespace

import numpy as np
import pytest

from companion.app.pose import MAX_MOTIVE_LATENCY_S, AutopilotPose, mocap_capture_time
from companion.app.ports import PoseSample


def test_mocap_capture_time_subtracts_motives_latency_and_ignores_nonsense():
    assert mocap_capture_time(100.0, 0.012) == pytest.approx(99.988)
    assert mocap_capture_time(100.0, None) == 100.0
    assert mocap_capture_time(100.0, -0.5) == 100.0                       # clock glitch
    assert mocap_capture_time(100.0, MAX_MOTIVE_LATENCY_S + 1.0) == 100.0


def test_pose_age_is_from_capture_not_receipt():
    s = PoseSample(np.zeros(3), t_rx=10.0, t_capture=9.99)
    assert s.age_s(10.05) == pytest.approx(0.06)
    assert PoseSample(np.zeros(3), t_rx=10.0).age_s(10.05) == pytest.approx(0.05)


def test_autopilot_pose_reads_position_velocity_and_time_as_one_sample_and_listens():
    tel = SimpleNamespace(position_sample=(np.array([1.0, 2.0, 3.0]), np.array([0.1, 0.0, 0.0]), 42.0),
                          position=np.array([9.0, 9.0, 9.0]), position_t=1.0)   # the pair may lag
    flight = SimpleNamespace(telemetry=tel, on_position=None)
    src = AutopilotPose(flight)
    s = src.latest()
    assert s.position.tolist() == [1.0, 2.0, 3.0] and s.t_rx == 42.0 and s.captured_at == 42.0
    assert s.velocity.tolist() == [0.1, 0.0, 0.0]
    called = []
    src.listen(lambda: called.append(1))
    flight.on_position()
    assert called == [1]
