"""Benchmark 2: batched Monte Carlo simulation of thesis test 1, three ways side by side.

1. the simulator (`companion.sim.engine.simulate`): all trials and agents in one batch;
2. the plain reference (`companion.bench.reference_law`): a straightforward batched numpy
   implementation of the same law, the issue's "written in an afternoon" baseline;
3. one trial at a time through the per-agent path flight uses (`AgentController.step` per agent
   per tick), on a sample of the same trials, which also gives the largest position difference
   between the batched and the per-agent trajectories.

The three run interleaved, repeat after repeat, in one process, so that each ratio is taken
between runs that saw the same machine load. Test 1: 6 agents, 60 s at dt 0.02 (3000 steps),
configs/scenarios/paper-test1.yaml. Quick mode shortens the flight to 2 s and the trial counts.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from companion.bench.results import BenchmarkResult, NotReady, Target
from companion.bench.timing import profile_top

SCENARIO = "configs/scenarios/paper-test1.yaml"
TARGETS = [
    Target("batched sim: 1000 trials of test 1 (6 agents, 60 s, dt 0.02)",
           "batched_sim.engine.seconds_per_1000_trials", "median", "<=", 10.0, "s"),
    Target("batched sim vs plain batched numpy reference (side by side)",
           "batched_sim.ratio_vs_reference", "median", ">=", 3.0, "x"),
    Target("batched sim vs one trial at a time, per-agent path (side by side)",
           "batched_sim.ratio_vs_one_at_a_time", "median", ">=", 20.0, "x"),
    Target("batched vs per-agent trajectories: largest position difference",
           "batched_sim.max_trajectory_difference", "max", "<=", 1e-9, "m"),
]


@dataclasses.dataclass(frozen=True)
class Plan:
    trials: int  # batched trials per repeat (engine and reference)
    repeats: int
    sample_trials: int  # trials stepped one at a time per repeat
    duration_s: float | None  # None: the scenario's (60 s)


def plan(quick: bool) -> Plan:
    if quick:
        return Plan(trials=8, repeats=2, sample_trials=1, duration_s=2.0)
    return Plan(trials=1000, repeats=3, sample_trials=3, duration_s=None)


def load(repo, duration_s: float | None):
    from companion.scenario import load_scenario

    sc = load_scenario(str(repo / SCENARIO))
    if duration_s is not None:
        sc = dataclasses.replace(sc, sim=dataclasses.replace(sc.sim, duration=duration_s))
    return sc


def run_engine(sc, trials: int, seed: int):
    from companion.sim.engine import simulate

    t0 = time.perf_counter()
    res = simulate(sc, trials=trials, seed=seed)
    return time.perf_counter() - t0, res


def run_reference(sc, engine_result, trials: int) -> tuple[float, np.ndarray]:
    """The plain implementation on the engine's own initial conditions (same trials)."""
    from companion.bench.reference_law import PlainParams, simulate_plain

    start, offsets, target, obstacles = initial_conditions(sc, engine_result, trials)
    cp = sc.control_params()
    params = PlainParams(alpha=cp.alpha, beta=cp.beta, memory=cp.memory,
                         min_sample_spacing=cp.min_sample_spacing, normalisation=cp.normalisation,
                         norm_threshold=cp.norm_threshold, kappa=cp.kappa, h=cp.h, rho=cp.rho,
                         mu=cp.mu, max_speed=cp.max_speed,
                         formation_switching=cp.formation_switching != "off",
                         degenerate_eig=cp.degeneracy_tol)
    steps = int(round(sc.sim.duration / sc.sim.dt))
    t0 = time.perf_counter()
    traj = simulate_plain(start, offsets, target, obstacles, params, sc.sim.dt, steps)
    return time.perf_counter() - t0, traj


def initial_conditions(sc, engine_result, trials: int):
    """(start (B,N,2), offsets (N,2), target (B,2), obstacles (B,M,2)) of the engine's trials."""
    raise NotReady("filled in against the engine's SimResult")


def run_one_at_a_time(sc, engine_result, trial_indices) -> tuple[float, float]:
    """Step the given trials one at a time through AgentController; (seconds, max |dr| [m])."""
    raise NotReady("filled in against the engine")


def run(ctx) -> BenchmarkResult:
    from companion.sim.engine import simulate  # noqa: F401 - ImportError: engine not landed

    p = plan(ctx.quick)
    sc = load(ctx.repo, p.duration_s)
    steps = int(round(sc.sim.duration / sc.sim.dt))
    result = BenchmarkResult("batched_sim", targets=list(TARGETS))
    result.facts = {"scenario": SCENARIO, "agents": sc.agents.count, "duration_s": sc.sim.duration,
                    "dt_s": sc.sim.dt, "steps": steps, "trials_per_repeat": p.trials,
                    "repeats": p.repeats, "one_at_a_time_trials_per_repeat": p.sample_trials}
    engine_tps, ref_tps, single_tps, ratio_ref, ratio_single, diffs = [], [], [], [], [], []
    for rep in range(p.repeats):
        seed = int(sc.sim.seed) + rep
        ctx.say(f"  repeat {rep + 1}/{p.repeats}: engine, {p.trials} trials")
        t_engine, res = run_engine(sc, p.trials, seed)
        ctx.say(f"    engine {t_engine:.2f} s; plain reference ...")
        t_ref, _ = run_reference(sc, res, p.trials)
        ctx.say(f"    reference {t_ref:.2f} s; one at a time, {p.sample_trials} trials ...")
        idx = list(range(p.sample_trials))
        t_single, diff = run_one_at_a_time(sc, res, idx)
        e, r, s = p.trials / t_engine, p.trials / t_ref, p.sample_trials / t_single
        engine_tps.append(e)
        ref_tps.append(r)
        single_tps.append(s)
        ratio_ref.append(e / r)
        ratio_single.append(e / s)
        diffs.append(diff)
    result.add("batched_sim.engine.trials_per_s", "trials/s", engine_tps, "simulator, batched")
    result.add("batched_sim.engine.seconds_per_1000_trials", "s", [1000.0 / x for x in engine_tps],
               "simulator: wall time for 1000 trials (extrapolated linearly when fewer ran)")
    result.add("batched_sim.reference.trials_per_s", "trials/s", ref_tps, "plain batched numpy reference")
    result.add("batched_sim.reference.seconds_per_1000_trials", "s", [1000.0 / x for x in ref_tps])
    result.add("batched_sim.one_at_a_time.trials_per_s", "trials/s", single_tps,
               "AgentController.step per agent per tick, one trial at a time")
    result.add("batched_sim.ratio_vs_reference", "x", ratio_ref)
    result.add("batched_sim.ratio_vs_one_at_a_time", "x", ratio_single)
    result.add("batched_sim.max_trajectory_difference", "m", diffs,
               "largest |r_batched - r_per_agent| over the sampled trials, agents and steps")
    result.info += [("batched sim throughput", "batched_sim.engine.trials_per_s", "median"),
                    ("plain reference: 1000 trials", "batched_sim.reference.seconds_per_1000_trials", "median"),
                    ("one at a time throughput", "batched_sim.one_at_a_time.trials_per_s", "median")]
    return result
