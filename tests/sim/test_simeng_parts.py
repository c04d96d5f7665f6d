"""Simulator parts: signal, dynamics (delay ring buffer, lag), comms graphs, metrics."""

import math

import numpy as np
import pytest

from companion.sim.comms import Comms
from companion.sim.dynamics import Dynamics
from companion.sim.metrics import evaluate_trajectory, summarize
from companion.sim.world import Signal


def test_quadratic_signal_eq4_with_P():
    s = Signal(target=(1.0, 2.0), P=((2.0, 0.5), (0.5, 1.0)))
    d = np.array([0.5, -1.0])
    assert s.value(np.array([1.5, 1.0])) == pytest.approx(-(d @ np.array([[2, 0.5], [0.5, 1]]) @ d))
    assert s.value(np.array([[1.0, 2.0]]))[0] == 0.0


def test_other_unimodal_fields_and_spec():
    g = Signal.from_spec({"kind": "gaussian", "target": [0, 0], "amplitude": 2.0, "width_m": 0.5})
    assert g.value(np.array([0.5, 0.0])) == pytest.approx(2.0 * math.exp(-0.25 / 0.5))
    i = Signal(kind="inverse_square", target=(0.0, 0.0), amplitude=1.0, width_m=1.0)
    assert i.value(np.array([1.0, 1.0])) == pytest.approx(1 / 3)
    with pytest.raises(ValueError):
        Signal(P=((1.0, 0.0), (0.0, -1.0)))
    with pytest.raises(ValueError):
        Signal(kind="plume")


def test_transport_delay_is_a_ring_buffer_of_whole_steps():
    dyn = Dynamics(0.1, (2, 1, 1), delay_s=0.3)
    pos = np.zeros((2, 1, 1))
    xs = []
    for k in range(6):
        pos = dyn.step(pos, np.full((2, 1, 1), 1.0))
        xs.append(pos[0, 0, 0])
    # nothing moves for 3 steps, then 0.1 m per step
    np.testing.assert_allclose(xs, [0, 0, 0, 0.1, 0.2, 0.3], atol=1e-12)


def test_first_order_lag():
    dyn = Dynamics(0.01, (2, 1, 1), lag_s=0.5)
    pos = np.zeros((2, 1, 1))
    for _ in range(50):  # 0.5 s = one time constant
        pos = dyn.step(pos, np.full((2, 1, 1), 1.0))
    assert dyn.velocity[0, 0, 0] == pytest.approx(1 - math.exp(-1.0), rel=1e-9)


def test_comms_all_to_all_range_and_drop():
    msgs = np.zeros((3, 3, 1))
    msgs[0] = [[0.0], [1.0], [5.0]]
    c = Comms(3, 1)
    views, mask = c.deliver(0.0, msgs)
    assert np.broadcast_to(mask, (3, 3, 1))[:, :, 0].tolist() == [[0, 1, 1], [1, 0, 1], [1, 1, 0]]
    r = Comms(3, 1, graph="range", range_m=2.0)
    views, mask = r.deliver(0.0, msgs)
    assert mask[:, :, 0].tolist() == [[0, 1, 0], [1, 0, 0], [0, 0, 0]]
    # after the TTL a neighbour out of range is forgotten; within it, the last message is kept
    msgs2 = msgs.copy(); msgs2[0, 1] = 4.0
    views, mask = r.deliver(0.2, msgs2)
    assert mask[0, 1, 0] == 1 and views[0, 0, 1, 0] == 0.0  # stale message from agent 0
    views, mask = r.deliver(1.0, msgs2)
    assert mask[0, 1, 0] == 0
    d = Comms(4, 200, drop_rate=0.3, rng=np.random.default_rng(1))
    _, mask = d.deliver(0.0, np.zeros((3, 4, 200)))
    heard = mask[~np.eye(4, dtype=bool)].mean()
    assert 0.6 < heard < 0.8


class _Sc:
    name = "synthetic"
    class signal:
        target = (5.0, 0.0)
    class obstacle:
        at, radius = (2.0, 0.0), 0.1
    obstacles = (obstacle,)
    class agents:
        agent_radius = 0.1
    class avoidance:
        h = 0.4
    class success:
        tolerance_m = 0.3
        rest_speed = 0.05
    boundary = None


def test_evaluate_trajectory_on_a_made_up_track():
    t = np.arange(0, 10.01, 0.5)
    x = np.minimum(t, 5.0)  # reaches 5 at t = 5 and stops
    p = np.stack([np.stack([x, np.full_like(x, 0.5)], -1), np.stack([x, np.full_like(x, -0.5)], -1)], 1)
    m = evaluate_trajectory(_Sc, t, p)
    assert m.located and m.time_to_locate_s == pytest.approx(5.0)  # first within 0.3: x = 4.75 -> t=5
    assert m.min_obstacle_distance_m == pytest.approx(0.5)
    assert not m.collision and not m.keepout_entry and m.min_agent_separation_m == pytest.approx(1.0)
    assert m.residual_speed_mps == 0.0 and m.final_centroid_error_m == pytest.approx(0.0)
    p2 = p.copy(); p2[:, 0, 1] = 0.15  # agent 0 passes 0.15 m from the obstacle point
    m2 = evaluate_trajectory(_Sc, t, p2)
    assert m2.collision and m2.keepout_entry
    s = summarize(_Sc, 2, [m, m2], 0.29)
    for key in ("scenario", "algorithm", "trials", "located", "collisions", "keepout_entries",
                "agent_collisions", "median_time_to_locate_s", "max_final_centroid_error_m",
                "min_obstacle_distance_m", "min_agent_separation_m", "eps_m"):
        assert key in s
    assert s["trials"] == 2 and s["collisions"] == 1 and s["located"] == 2
