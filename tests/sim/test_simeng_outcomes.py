"""Outcomes over several seeds, per thesis figure (batched engine; few trials, more than one seed).

Each test names the thesis claim it checks. Where the claim does not reproduce under our
reading, the test checks what does and the numbers are in H1's report."""

import dataclasses

import numpy as np
import pytest

from companion.scenario import load_scenario
from companion.sim.engine import run, setup_from_scenario

SEEDS = (11, 12)


def sc(name):
    return load_scenario(f"configs/scenarios/{name}.yaml")


def summary(name, *, trials, seed, algorithm=None, **params):
    s = sc(name)
    st = setup_from_scenario(s, trials=trials, seed=seed, algorithm=algorithm)
    if params:
        st.params = dataclasses.replace(st.params, **params)
    return run(st, scenario=s).summary


@pytest.mark.slow
@pytest.mark.parametrize("test", [1, 2, 3, 4, 5, 6])
def test_algorithm2_locates_without_collision_in_every_thesis_test(test):
    """Figure 14: algorithm 2 locates the target with no obstacle collision in tests 1-6."""
    for seed in SEEDS:
        s = summary(f"paper-test{test}", trials=6, seed=seed, algorithm=2)
        assert s["located"] == 6, s
        assert s["collisions"] == 0 and s["keepout_entries"] == 0, s


@pytest.mark.slow
@pytest.mark.parametrize("lab", ["lab-0", "lab-1", "lab-2", "lab-3"])
def test_lab_scenarios_with_the_chapter3_safety_suite(lab):
    """3.6: centroid reaches the target in every trial, no obstacle collision, nobody leaves the
    room, no two agents closer than 0.25 m; the residual speed is reported (and is ~0)."""
    for seed in SEEDS:
        s = summary(lab, trials=6, seed=seed)
        assert s["max_final_centroid_error_m"] <= s["tolerance_m"], s
        assert s["collisions"] == 0 and s["left_room"] == 0, s
        assert s["min_agent_separation_m"] >= 0.25, s
        print(lab, seed, "residual speed", s["max_residual_speed_mps"], "located", s["located"])
        assert s["located"] == 6, s  # at rest too (saturate normalisation, tapered v2)


@pytest.mark.slow
def test_algorithm1_limitation_reproduces():
    """2.3.7 / 2.5, Figures 11, 15-16: algorithm 1 collides in some of 20 trials, algorithm 2 in none."""
    a1 = summary("alg1-limitation", trials=20, seed=1, algorithm=1)
    a2 = summary("alg1-limitation", trials=20, seed=1, algorithm=2)
    assert 0 < a1["collisions"] <= 20
    assert a2["collisions"] == 0 and a2["located"] == 20


def three_agents(seed, **params):
    s = sc("three-agents")
    st = setup_from_scenario(s, trials=6, seed=seed)
    st.params = dataclasses.replace(st.params, **params)
    speeds, invalid = [], []

    def obs(k, t, pos, out):
        speeds.append(np.hypot(out.v[0], out.v[1]).max())
        invalid.append((~out.gvalid).sum(axis=0))

    r = run(st, scenario=s, observer=obs)
    return r, np.array(speeds), np.array(invalid)


@pytest.mark.slow
def test_figure3_normalisation_strategies():
    """Figure 3: selective normalisation brings the swarm to rest, always-normalise keeps it
    moving, never-normalise reaches unrealistic speeds (no speed limit, as in the figure)."""
    for seed in SEEDS:
        sel, _, _ = three_agents(seed, normalisation="selective", max_speed=100.0)
        alw, _, _ = three_agents(seed, normalisation="always", max_speed=100.0)
        nev, v_nev, _ = three_agents(seed, normalisation="never", max_speed=100.0)
        assert sel.summary["located"] == 6 and sel.summary["max_residual_speed_mps"] <= 0.05
        assert alw.summary["located"] == 0 and min(m.residual_speed_mps for m in alw.metrics) > 1.0
        assert v_nev.max() > 15.0  # "upwards of 15 m/s"


@pytest.mark.slow
def test_figure2_memory_removes_gradient_dropouts():
    """Figure 2: the formation transient makes the three agents collinear; with memory 0 the
    estimate drops out, with memory 5 it does not once the agent has its first samples."""
    for seed in SEEDS:
        _, _, inv0 = three_agents(seed, memory=0)
        _, _, inv5 = three_agents(seed, memory=5)
        assert inv0.sum() > 0
        assert np.all(inv0.sum(axis=0) > inv5.sum(axis=0))
        assert inv5[25:].sum() == 0  # after 0.5 s: none with memory 5
        assert inv0.sum(axis=0).min() >= 5


def overshoot(name, version, taper, lag):
    s = sc(name)
    st = setup_from_scenario(s, trials=1)
    st.params = dataclasses.replace(
        st.params, safety=dataclasses.replace(st.params.safety, version=version, taper=taper))
    st.lag_s = lag
    r = run(st, scenario=s)
    return r.metrics[0].max_boundary_overshoot_m  # judged on the agent that applies it


@pytest.mark.slow
def test_boundary_overshoot_table():
    """Figures 20-23: boundary overshoot of version 1 and 2 under 0 and 700 ms delay, with and
    without a velocity lag. Reproduced: no overshoot without delay, overshoot with 700 ms.
    (The thesis found version 2 better on real airframes; under our single-integrator reading
    it is worse with the delay: see the report.)"""
    table = {}
    for name, delay in (("boundary-ellipse", 0), ("boundary-ellipse-delay700", 700)):
        for lag in (0.0, 0.3):
            for version, taper in ((1, False), (2, False), (2, True)):
                table[(delay, lag, version, taper)] = overshoot(name, version, taper, lag)
    for k, v in sorted(table.items()):
        print("delay %4d ms  lag %.1f s  v%d%s  overshoot %.3f m" % (k[0], k[1], k[2], " taper" if k[3] else "", v))
    for lag in (0.0, 0.3):
        for vt in ((1, False), (2, False), (2, True)):
            assert table[(0, lag) + vt] <= 0.01
            assert table[(700, lag) + vt] > 0.1
