"""Outcomes the shipped scenarios promise (issue 2, item 6), on a seed other than the files'.

- algorithm 2 locates the target with no obstacle collision in all six thesis tests (test 6:
  nobody inside the target's box either);
- the lab scenarios (safety suite v2, as flight runs): the centroid reaches the target and the
  swarm rests in every trial, no obstacle collision, nobody leaves the room, no two agents
  closer than 0.25 m; the rotating formation flight stays in the room, agents apart;
- the algorithm-1 limitation reproduces: algorithm 1 collides in some of 20 trials, algorithm
  2 in none (Figures 15-16).
"""

from __future__ import annotations

import pytest

from companion.scenario import load_scenario
from companion.sim.engine import simulate
from companion.sim.metrics import summarize

pytestmark = pytest.mark.slow

SEED = 2  # the files use seed 1
TRIALS = 8
MIN_SEPARATION_M = 0.25  # two small drones and a margin


def _run(name: str, algorithm: int, trials: int = TRIALS) -> dict:
    sc = load_scenario(f"configs/scenarios/{name}.yaml")
    r = simulate(sc, trials=trials, seed=SEED, algorithm=algorithm)
    return summarize(sc, algorithm, r.metrics, r.eps_m)


@pytest.mark.parametrize("k", range(1, 7))
def test_algorithm2_locates_every_thesis_test_without_collision(k):
    s = _run(f"paper-test{k}", 2)
    assert s["located"] == TRIALS, s
    assert s["collisions"] == 0, s
    if k == 6:  # the target is the obstacle: centred on it, nobody in its box
        assert s["keepout_entries"] == 0, s


@pytest.mark.parametrize("name", ["lab-0", "lab-1", "lab-2", "lab-3"])
def test_lab_centroid_reaches_target_safely_and_rests(name):
    s = _run(name, 2)
    assert s["located"] == TRIALS, s  # located includes "at rest" (residual speed below 0.05)
    assert s["collisions"] == 0 and s["left_room"] == 0, s
    assert s["min_agent_separation_m"] >= MIN_SEPARATION_M, s
    assert s["max_residual_speed_mps"] < 0.05, s


def test_thesis_test1_as_flown_locates_with_agents_apart_and_at_rest():
    """What `companion swarm` flies: test 1 plus version-2 non-collision keeps agents apart."""
    s = _run("paper-test1-flight", 2)
    assert s["located"] == TRIALS and s["collisions"] == 0, s
    assert s["agent_collisions"] == 0 and s["min_agent_separation_m"] >= MIN_SEPARATION_M, s
    assert s["max_residual_speed_mps"] < 0.05, s


def test_lab_formation_flight_stays_in_the_room_with_agents_apart():
    s = _run("lab-formation-flight", 2, trials=4)
    assert s["left_room"] == 0 and s["agent_collisions"] == 0, s
    assert s["min_agent_separation_m"] >= MIN_SEPARATION_M, s
    assert s["located"] == 4, s  # centroid held within 0.5 m of the room centre


def test_algorithm1_limitation_reproduces():
    a1 = _run("alg1-limitation", 1, trials=20)
    a2 = _run("alg1-limitation", 2, trials=20)
    assert 0 < a1["collisions"], a1
    assert a2["collisions"] == 0 and a2["located"] == 20, a2
