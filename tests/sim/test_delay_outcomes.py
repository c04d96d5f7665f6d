"""The flown scenarios through the thesis' latency (3.2.1 measured about 0.7 s): the same file
at 0, 0.2 and 0.7 s of command delay behind a 0.3 s velocity lag locates with every agent at
rest, with no obstacle or agent collision, over several seeds; so do scenarios nobody tuned
(other swarm sizes, a target behind the start) and a world with sensing delay and jitter. The
law as printed does not: the last test shows what compensation is for."""

from __future__ import annotations

import dataclasses

import pytest

from companion.scenario import load_scenario, parse_scenario
from companion.sim.engine import simulate
from companion.sim.metrics import summarize

pytestmark = pytest.mark.slow

LAG_S = 0.3
TRIALS = 3
SEEDS = (2, 9)
FLOWN = ("paper-test1-flight", "lab-0", "lab-1", "lab-2", "lab-3")


def _fly(sc, delay_s, seed, *, lag_s=LAG_S, trials=TRIALS, compensated=None, **dynamics):
    sc = dataclasses.replace(sc, dynamics=dataclasses.replace(
        sc.dynamics, delay_s=delay_s, lag_s=lag_s, **dynamics))
    if compensated is not None:
        sc = dataclasses.replace(sc, compensation=dataclasses.replace(sc.compensation,
                                                                      enabled=compensated))
    r = simulate(sc, trials=trials, seed=seed)
    return summarize(sc, sc.algorithm, list(r.metrics), r.eps_m)


def _assert_clean(s):
    assert s["located"] == s["trials"], s  # located includes every agent at rest at the end
    assert s["collisions"] == 0, s
    assert s["agent_collisions"] == 0, s


DELAYS_S = (0.0, 0.2, 0.7)


@pytest.mark.parametrize("delay_s", DELAYS_S)
@pytest.mark.parametrize("name", FLOWN)
def test_flown_file_locates_cleanly_through_the_delay(name, delay_s):
    # the seeds alternate across the matrix: every file and every delay meets both
    seed = SEEDS[(FLOWN.index(name) + DELAYS_S.index(delay_s)) % len(SEEDS)]
    _assert_clean(_fly(load_scenario(f"configs/scenarios/{name}.yaml"), delay_s, seed))


UNTUNED = {
    "twelve agents": """
        name: twelve
        signal: {target: [6.0, 0.0]}
        obstacles: [[3.0, 0.2]]
        agents: {count: 12, formation: circle, radius: 1.0, start: [0.0, 0.0]}
        safety: {version: 2, noncollision: {danger_zone: 0.45, gain: 1.5}}
    """,
    "three agents": """
        name: three
        signal: {target: [5.0, 1.0]}
        obstacles: [[2.5, 0.5]]
        agents: {count: 3, formation: circle, radius: 0.4, start: [0.0, 0.0]}
        safety: {version: 2, noncollision: {danger_zone: 0.45, gain: 1.5}}
    """,
    "target behind the start": """
        name: behind
        signal: {target: [-5.0, 1.5]}
        obstacles: [[-2.5, 0.5]]
        agents: {count: 6, formation: circle, radius: 0.5, start: [0.0, 0.0]}
        safety: {version: 2, noncollision: {danger_zone: 0.45, gain: 1.5}}
    """,
}


@pytest.mark.parametrize("delay_s", (0.2, 0.7))
@pytest.mark.parametrize("what", sorted(UNTUNED))
def test_scenarios_nobody_tuned_locate_cleanly_through_the_delay(what, delay_s):
    _assert_clean(_fly(parse_scenario(UNTUNED[what], what), delay_s, seed=4))


def test_sensing_delay_and_jitter_on_top_of_the_command_delay():
    sc = load_scenario("configs/scenarios/paper-test1-flight.yaml")
    _assert_clean(_fly(sc, 0.5, seed=3, sensing_delay_s=0.1, jitter_s=0.06))


def test_the_law_as_printed_does_not_survive_the_thesis_latency():
    """Compensation off, the same file at 0.7 s: the swarm collides or never rests."""
    s = _fly(load_scenario("configs/scenarios/lab-2.yaml"), 0.7, seed=2, compensated=False)
    assert s["located"] < s["trials"] or s["collisions"] or s["agent_collisions"], s
