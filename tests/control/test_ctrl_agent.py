"""AgentController: the flight façade. Invariants (finite, speed cap), input checks, mode
table, and that it is the batched law with one row."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.control import (AgentController, ControlParams, Law, LawState, NeighbourObs,
                               SafetyParams, formation_offsets)
from companion.control.obstacles import sensed

OFF = formation_offsets("circle", 6, 0.5)
OBS = np.array([[3.0, 0.0], [2.5, 1.0], [3.2, -0.8]])


def signal(p):
    return -np.sum((np.asarray(p) - np.array([6.0, 0.0])) ** 2, axis=-1)


def obs_for(pos, slot):
    others = [j for j in range(len(pos)) if j != slot]
    return NeighbourObs(pos[others], signal(pos[others]), np.array(others))


coord = st.floats(-10, 10, allow_nan=False)


@pytest.mark.slow
@settings(max_examples=150, deadline=None)
@given(pts=st.lists(st.tuples(coord, coord), min_size=6, max_size=6),
       obs=st.lists(st.tuples(coord, coord), min_size=0, max_size=3),
       alg=st.sampled_from([1, 2]), version=st.sampled_from([0, 1, 2]),
       norm=st.sampled_from(["selective", "always", "never", "saturate"]))
def test_command_is_finite_and_capped_for_any_finite_input(pts, obs, alg, version, norm):
    safety = SafetyParams(version=version, boundary=((0.0, 7.0), (-3.0, 3.0)))
    p = ControlParams(algorithm=alg, normalisation=norm, safety=safety)
    pos = np.array(pts)
    ctrl = AgentController(p, OFF, 0)
    o = np.array(obs).reshape(-1, 2)
    for k in range(3):
        cmd = ctrl.step(0.02 * k, pos[0], float(signal(pos[0])), obs_for(pos, 0), o, np.arange(len(o)))
        assert np.all(np.isfinite(cmd.velocity))
        assert np.hypot(*cmd.velocity) <= p.max_speed * (1 + 1e-12)
        assert math.isfinite(cmd.shared_signal) and math.isfinite(cmd.J_q)


def test_agents_on_top_of_each_other_and_of_an_obstacle():
    pos = np.full((6, 2), 3.0)
    pos[:, 1] = 0.0
    for alg in (1, 2):
        for version in (0, 1, 2):
            p = ControlParams(algorithm=alg, safety=SafetyParams(version=version))
            ctrl = AgentController(p, OFF, 0)
            cmd = ctrl.step(0.0, pos[0], float(signal(pos[0])), obs_for(pos, 0), OBS[:1], [7])
            assert np.all(np.isfinite(cmd.velocity)) and cmd.in_keepout
            assert not cmd.gradient_valid  # all rows identical: degenerate


def test_bad_input_is_refused_with_a_message():
    ctrl = AgentController(ControlParams(), OFF, 0)
    pos = OFF + 1.0
    with pytest.raises(ValueError, match="position"):
        ctrl.step(0.0, [np.nan, 0.0], -1.0, obs_for(pos, 0))
    with pytest.raises(ValueError, match="signal"):
        ctrl.step(0.0, [0.0, 0.0], math.inf, obs_for(pos, 0))
    with pytest.raises(ValueError, match="slots"):
        ctrl.step(0.0, [0.0, 0.0], -1.0, NeighbourObs(pos[:2], signal(pos[:2]), np.array([0, 1])))
    with pytest.raises(ValueError, match="slot"):
        AgentController(ControlParams(), OFF, 6)


def test_mode_table_grows_and_shrinks_with_what_is_sensed():
    ctrl = AgentController(ControlParams(), OFF, 0)
    pos = OFF + np.array([2.0, 0.0])
    pos[0] = [2.6, 0.0]  # within kappa of all three
    ctrl.step(0.0, pos[0], float(signal(pos[0])), obs_for(pos, 0), OBS, [10, 11, 12])
    assert set(ctrl.mode_table) == {10, 11, 12}
    ctrl.step(0.02, pos[0], float(signal(pos[0])), obs_for(pos, 0), OBS[:1], [10])
    assert set(ctrl.mode_table) == {10}
    far = OBS[:1] + 10.0  # passed in but beyond kappa: [12] deletes it
    ctrl.step(0.04, pos[0], float(signal(pos[0])), obs_for(pos, 0), far, [10])
    assert ctrl.mode_table == {}


def test_agent_step_is_the_batched_law_with_one_row():
    """Six agents stepped one at a time through AgentController give bit-identical commands to
    one Law.step over the batch (agents, 1)."""
    for alg in (1, 2):
        p = ControlParams(algorithm=alg, safety=SafetyParams(version=2, boundary=((0, 7), (-3, 3))))
        rng = np.random.default_rng(alg)
        pos = OFF + np.array([2.2, 0.1]) + rng.normal(0, 0.05, (6, 2))
        ctrls = [AgentController(p, OFF, i) for i in range(6)]
        law, state = Law(p), LawState.initial(p, (6, 1))
        M = len(OBS)
        mode = np.zeros((M, 6, 1), np.int8)
        frame = np.zeros((2, M, 6, 1)); frame[0] = 1.0
        shared = signal(pos)
        for k in range(40):
            J = signal(pos)
            single = [c.step(0.02 * k, pos[i], float(J[i]), NeighbourObs(
                pos[[j for j in range(6) if j != i]], shared[[j for j in range(6) if j != i]],
                np.array([j for j in range(6) if j != i])),
                OBS, np.arange(M)) for i, c in enumerate(ctrls)]
            nb = np.concatenate([pos.T, shared[None]])[:, :, None, None]  # (3, K, 1, 1)
            mask = (1 - np.eye(6))[:, :, None]
            rel = pos.T[:, None, :, None] - OBS.T[:, :, None, None]
            out = law.step(state, pos.T[:, :, None], J[:, None], OFF.T[:, :, None], nb, mask,
                           OFF.T[:, :, None, None], rel, mode, frame)
            mode, frame = out.mode, out.frame
            v_single = np.array([c.velocity for c in single])
            assert np.array_equal(v_single, out.v[:, :, 0].T), k
            shared = out.shared[:, 0]
            pos = pos + 0.02 * v_single


big = st.floats(-1e150, 1e150, allow_nan=False, allow_infinity=False)


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # overflow inside, guarded to a finite result
@settings(max_examples=100, deadline=None)
@given(pts=st.lists(st.tuples(big, big), min_size=6, max_size=6),
       sig=st.lists(st.floats(-1e300, 1e300, allow_nan=False), min_size=6, max_size=6),
       obs=st.lists(st.tuples(big, big), min_size=0, max_size=2), alg=st.sampled_from([1, 2]),
       version=st.sampled_from([0, 1, 2]))
def test_absurd_but_finite_input_still_gives_a_finite_capped_command(pts, sig, obs, alg, version):
    p = ControlParams(algorithm=alg, safety=SafetyParams(version=version, boundary=((0.0, 7.0), (-3.0, 3.0))))
    pos = np.array(pts)
    J = np.array(sig)
    ctrl = AgentController(p, OFF, 0)
    o = np.array(obs).reshape(-1, 2)
    for k in range(2):
        cmd = ctrl.step(0.02 * k, pos[0], float(J[0]), NeighbourObs(pos[1:], J[1:], np.arange(1, 6)), o)
        assert np.all(np.isfinite(cmd.velocity)) and np.hypot(*cmd.velocity) <= p.max_speed * (1 + 1e-12)


def test_agent_step_matches_the_batched_law_when_neighbours_and_obstacles_come_and_go():
    """The per-agent wrapper keeps buffers between ticks (neighbour rows, last tick's obstacle
    entries): with the set of neighbours heard changing every tick (contiguous, gapped, none)
    and the obstacles passed changing (extra ones beyond kappa too), it still gives
    bit-identical commands and mode tables to one Law.step over the batch."""
    for alg in (1, 2):
        p = ControlParams(algorithm=alg, safety=SafetyParams(version=2, boundary=((0, 7), (-3, 3))))
        rng = np.random.default_rng(10 + alg)
        pos = OFF + np.array([1.2, 0.1]) + rng.normal(0, 0.05, (6, 2))
        obs = np.array([[3.0, 0.0], [2.5, 1.0], [3.2, -0.8], [9.0, 9.0]])  # the last never in view
        ids = np.array([40, 41, 42, 43])
        M = len(obs)
        ctrls = [AgentController(p, OFF, i) for i in range(6)]
        law, state = Law(p), LawState.initial(p, (6, 1))
        mode = np.zeros((M, 6, 1), np.int8)
        frame = np.zeros((2, M, 6, 1)); frame[0] = 1.0
        shared = signal(pos)
        for k in range(60):
            J = signal(pos)
            heard = (rng.random((6, 6)) < 0.7) & ~np.eye(6, dtype=bool)  # heard[j, i]: i hears j
            if k % 10 == 3:
                heard[:, 0] = False  # agent 0 hears no one
            if k % 10 == 5:
                heard[:, 1] = False
                heard[2:6, 1] = True  # a contiguous run
            rel = pos.T[:, None, :, None] - obs.T[:, :, None, None]
            in_view = sensed(rel, p.kappa)[:, :, 0]  # (M, 6), the world's sensing
            single = []
            for i, c in enumerate(ctrls):
                slots = np.flatnonzero(heard[:, i])
                pick = in_view[:, i] | (rng.random(M) < 0.5)  # extra entries beyond kappa too
                order = np.flatnonzero(pick)  # index order, as the simulator passes them (eta sums in it)
                single.append(c.step(0.02 * k, pos[i], float(J[i]),
                                     NeighbourObs(pos[slots], shared[slots], slots),
                                     obs[order], ids[order]))
            nb = np.concatenate([pos.T, shared[None]])[:, :, None, None]
            mask = heard.astype(float)[:, :, None]
            out = law.step(state, pos.T[:, :, None], J[:, None], OFF.T[:, :, None], nb, mask,
                           OFF.T[:, :, None, None], rel, mode, frame)
            mode, frame = out.mode, out.frame
            v_single = np.array([c.velocity for c in single])
            assert np.array_equal(v_single, out.v[:, :, 0].T), k
            assert np.array_equal([c.shared_signal for c in single], out.shared[:, 0]), k
            for i, c in enumerate(ctrls):
                expect = {int(ids[m]): (int(mode[m, i, 0]), frame[0, m, i, 0], frame[1, m, i, 0])
                          for m in range(M) if mode[m, i, 0]}
                assert c.mode_table == expect, (k, i)
            shared = out.shared[:, 0]
            pos = pos + 0.02 * v_single
        assert any(c.mode_table for c in ctrls)  # obstacles were in play


def test_a_non_finite_term_is_an_error_naming_it_not_a_silent_hover(monkeypatch):
    """The final clamp zeroes a non-finite command (nothing may command a NaN), so a broken law
    would otherwise fly as a silent hover: AgentController must say which term broke."""
    import companion.control.law as law

    monkeypatch.setattr(law, "normalise_gradient", lambda g, *a: np.full_like(g, np.nan))
    pos = OFF + np.array([1.0, 0.0])
    ctrl = AgentController(ControlParams(), OFF, 0)
    with pytest.raises(ValueError, match="non-finite gradient"):
        ctrl.step(0.0, pos[0], float(signal(pos[0])), obs_for(pos, 0))


def test_bad_goal_extra_velocity_and_duplicate_obstacle_ids_are_refused():
    with pytest.raises(ValueError, match="goal"):
        ControlParams(goal=(math.nan, 0.0))
    pos = OFF + np.array([2.0, 0.0])
    ctrl = AgentController(ControlParams(), OFF, 0)
    with pytest.raises(ValueError, match="u_extra"):
        ctrl.step(0.0, pos[0], float(signal(pos[0])), obs_for(pos, 0), u_extra=[math.nan, 0.0])
    with pytest.raises(ValueError, match="distinct"):
        ctrl.step(0.0, pos[0], float(signal(pos[0])), obs_for(pos, 0), OBS[:2], [5, 5])


def test_command_then_finish_after_the_send_is_step_then_the_sent_command():
    """Flight sends the law's velocity between ``command`` and ``finish`` and tells ``finish``
    when a zero went out instead (a hold, a refused setpoint). That must fly the same numbers
    as ``step`` followed by ``record_command`` of what was sent: the delay compensation
    predicts from the same command history either way, bit for bit."""
    from companion.control.delay import CompensationParams

    p = ControlParams(algorithm=2, compensation=CompensationParams(enabled=True),
                      safety=SafetyParams(version=2))
    rng = np.random.default_rng(4)
    split, joined = AgentController(p, OFF, 0), AgentController(p, OFF, 0)
    pos = OFF + np.array([1.5, 0.0])
    v_meas = np.zeros(2)
    for k in range(80):
        t = 0.05 * k
        args = (t, pos[0], float(signal(pos[0])), obs_for(pos, 0), OBS, np.arange(3))
        held = k % 7 == 3  # this tick's command did not go out: a zero did
        v = split.command(*args, measured_velocity=v_meas)
        a = split.finish(np.zeros(2) if held else None)
        b = joined.step(*args, measured_velocity=v_meas)
        if held:
            joined.record_command(t, np.zeros(2))
        assert np.array_equal(v, b.velocity) and np.array_equal(a.velocity, b.velocity), k
        assert a.predicted is not None and np.array_equal(a.predicted, b.predicted), k
        assert a.modes == b.modes and a.delay_s == b.delay_s, k
        sent = np.zeros(2) if held else a.velocity
        v_meas = 0.8 * v_meas + 0.2 * sent + rng.normal(0.0, 0.01, 2)
        pos = pos + 0.05 * sent
    with pytest.raises(RuntimeError, match="without command"):
        split.finish()
