"""The batched engine against the per-agent path flight runs; comms variants; progress."""

import dataclasses

import numpy as np
import pytest

from companion.scenario import load_scenario
from companion.sim.engine import run, setup_from_scenario, simulate

SC = "configs/scenarios/{}.yaml"


@pytest.mark.slow
@pytest.mark.parametrize("name, seconds", [("paper-test1", 5.0), ("lab-3", 10.0), ("alg1-limitation", 4.0)])
def test_batched_and_per_agent_give_the_same_trajectories(name, seconds):
    sc = load_scenario(SC.format(name))
    for alg in (1, 2):
        st = setup_from_scenario(sc, trials=3, seed=5, algorithm=alg)
        st.steps = int(seconds / st.dt)
        a = run(st, scenario=sc, engine="batched")
        b = run(st, scenario=sc, engine="per_agent")
        assert np.max(np.abs(a.positions - b.positions)) <= 1e-9
        assert a.summary == b.summary


def test_range_graph_and_drops_change_who_hears_whom_and_stay_finite():
    sc = load_scenario(SC.format("paper-test1"))
    base = setup_from_scenario(sc, trials=4, seed=2)
    base.steps = 300
    full = run(base, scenario=sc)
    # 0.6 m: circle neighbours (0.5 m apart) hear each other, opposite agents (1.0 m) do not
    ranged = run(dataclasses.replace(base, graph="range", range_m=0.6), scenario=sc)
    lossy = run(dataclasses.replace(base, drop_rate=0.3), scenario=sc)
    for r in (full, ranged, lossy):
        assert np.all(np.isfinite(r.positions))
    assert np.max(np.abs(ranged.positions - full.positions)) > 1e-3
    assert np.max(np.abs(lossy.positions - full.positions)) > 1e-3
    # a range wider than the whole swarm is all-to-all
    wide = run(dataclasses.replace(base, graph="range", range_m=100.0), scenario=sc)
    assert np.max(np.abs(wide.positions - full.positions)) <= 1e-9


def test_simulate_reports_progress_and_eps():
    sc = load_scenario(SC.format("paper-test1"))
    seen = []
    r = simulate(sc, trials=2, seed=3, progress=lambda d, t: seen.append((d, t)))
    assert seen[-1][0] == seen[-1][1] and len(r.metrics) == 2
    assert r.eps_m == pytest.approx(2 * 1.8 * 6 ** 0.5 / 30)
    assert r.positions.shape[0] == 2 and r.positions.shape[2:] == (6, 2)
    assert r.box_seen.shape == (2, 6, 1) and r.box_seen.any()


def test_perturbations_stay_within_the_half_width_and_differ_per_trial():
    sc = load_scenario(SC.format("paper-test3"))
    st = setup_from_scenario(sc, trials=50, seed=9)
    p = sc.sim.perturbation
    assert np.all(np.abs(st.starts - sc.start_positions()[None]) <= p)
    assert np.all(np.abs(st.targets - np.asarray(sc.signal.target)[None]) <= p)
    assert np.all(np.abs(st.obstacles - sc.obstacle_positions()[None]) <= p)
    assert len({tuple(np.round(t, 9)) for t in st.targets}) == 50
    again = setup_from_scenario(sc, trials=50, seed=9)
    assert np.array_equal(again.starts, st.starts)  # the seed reproduces the draw


def test_measurement_noise_is_applied_and_stays_finite():
    sc = load_scenario(SC.format("paper-test1"))
    st = setup_from_scenario(sc, trials=3, seed=4)
    st.steps = 200
    clean = run(st, scenario=sc)
    noisy_signal = dataclasses.replace(st.signal, noise_std=0.5)
    noisy = run(dataclasses.replace(st, signal=noisy_signal), scenario=sc)
    assert np.all(np.isfinite(noisy.positions))
    assert np.max(np.abs(noisy.positions - clean.positions)) > 1e-3


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-test1-flight", "lab-2"])
def test_compensated_law_is_the_same_batched_and_per_agent(name):
    """Delay compensation (predictor, dead-time estimator, braking) through the batch and
    through one AgentController per agent, under command and sensing delay with jitter."""
    sc = load_scenario(SC.format(name))
    assert sc.compensation.enabled
    st = setup_from_scenario(sc, trials=2, seed=5)
    st = dataclasses.replace(st, steps=250, lag_s=0.3, delay_s=0.2, sensing_delay_s=0.04,
                             jitter_s=0.04)
    a = run(st, scenario=sc, engine="batched")
    b = run(st, scenario=sc, engine="per_agent")
    assert np.max(np.abs(a.positions - b.positions)) == 0.0
