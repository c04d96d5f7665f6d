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
from companion.bench.timing import Stopwatch, profile_top

SCENARIO = "configs/scenarios/paper-test1.yaml"
TARGETS = [
    Target("batched sim: 1000 trials of test 1 (6 agents, 60 s, dt 0.02), CPU time",
           "batched_sim.engine.cpu_seconds_per_1000_trials", "median", "<=", 10.0, "s"),
    Target("batched sim vs plain batched numpy reference (side by side, CPU time)",
           "batched_sim.ratio_vs_reference", "median", ">=", 3.0, "x"),
    Target("batched sim vs one trial at a time, per-agent path (side by side, CPU time)",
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


RECORD_EVERY = 5  # record every 5th step (0.1 s) in all three, so trajectories compare sample by sample


def make_setup(sc, trials: int, seed: int):
    """The engine's own Monte Carlo draw of `trials` trials (perturbed starts, target, obstacles)."""
    from companion.sim.engine import setup_from_scenario

    setup = setup_from_scenario(sc, trials=trials, seed=seed)
    return dataclasses.replace(setup, record_every=RECORD_EVERY)


def subset(setup, indices):
    """The same trials, on their own (for stepping them one at a time)."""
    idx = list(indices)
    return dataclasses.replace(setup, starts=setup.starts[idx], targets=setup.targets[idx],
                               obstacles=setup.obstacles[idx])


def run_engine(sc, setup):
    from companion.sim.engine import simulate

    with Stopwatch() as sw:
        res = simulate(sc, setup=setup, engine="batched")
    return sw, res


def run_reference(sc, setup):
    """The plain implementation on the engine's own initial conditions (same trials)."""
    from companion.bench.reference_law import PlainParams, simulate_plain

    cp = setup.params
    params = PlainParams(alpha=cp.alpha, beta=cp.beta, memory=cp.memory,
                         min_sample_spacing=cp.min_sample_spacing, normalisation=cp.normalisation,
                         norm_threshold=cp.norm_threshold, kappa=cp.kappa, h=cp.h, rho=cp.rho,
                         mu=cp.mu, max_speed=cp.max_speed,
                         formation_switching=cp.formation_switching != "off",
                         degenerate_eig=cp.degeneracy_tol)
    with Stopwatch() as sw:
        traj = simulate_plain(setup.starts, setup.offsets, setup.targets, setup.obstacles, params,
                              setup.dt, setup.steps, record_every=RECORD_EVERY)
    return sw, traj


def run_one_at_a_time(sc, setup, batched, indices) -> tuple[float, float, float]:
    """Step each trial alone through AgentController (engine "per_agent"); (wall s, cpu s,
    max |dr| [m] against the batched run's trajectory of the same trial, sample by sample)."""
    from companion.sim.engine import simulate

    wall = cpu = 0.0
    worst = 0.0
    for k in indices:
        one = subset(setup, [k])
        with Stopwatch() as sw:
            res = simulate(sc, setup=one, engine="per_agent")
        wall += sw.wall
        cpu += sw.cpu
        a, b = res.positions[0], batched.positions[k]
        if a.shape != b.shape or not np.array_equal(res.times, batched.times):
            raise RuntimeError(f"per-agent and batched recordings differ in shape: {a.shape} vs {b.shape}")
        worst = max(worst, float(np.max(np.abs(a - b))))
    return wall, cpu, worst


def reference_agreement(batched, reference_traj) -> float:
    """Largest |r_engine - r_reference| [m] at the end of the flight, over trials and agents."""
    ref_final = reference_traj[-1]  # (B, N, 2)
    eng_final = batched.positions[:, -1]  # (B, N, 2)
    return float(np.max(np.linalg.norm(ref_final - eng_final, axis=-1)))


def run(ctx) -> BenchmarkResult:
    from companion.sim.engine import simulate  # noqa: F401 - ImportError: engine not landed

    p = plan(ctx.quick)
    sc = load(ctx.repo, p.duration_s)
    result = BenchmarkResult("batched_sim", targets=list(TARGETS))
    wall = {"engine": [], "reference": [], "single": []}  # trials per wall second
    cpu = {"engine": [], "reference": [], "single": []}  # trials per CPU second
    diffs, agree, located_engine, located_ref = [], [], [], []
    steps = 0
    for rep in range(p.repeats):
        seed = int(sc.sim.seed) + rep
        setup = make_setup(sc, p.trials, seed)
        steps = setup.steps
        ctx.say(f"  repeat {rep + 1}/{p.repeats}: engine, {p.trials} trials x {setup.steps} steps")
        sw_e, res = run_engine(sc, setup)
        ctx.say(f"    engine {sw_e.wall:.2f} s wall, {sw_e.cpu:.2f} s CPU; plain reference ...")
        sw_r, ref_traj = run_reference(sc, setup)
        ctx.say(f"    reference {sw_r.wall:.2f} s wall, {sw_r.cpu:.2f} s CPU; one at a time, "
                f"{p.sample_trials} trials ...")
        idx = list(range(min(p.sample_trials, p.trials)))
        w1, c1, diff = run_one_at_a_time(sc, setup, res, idx)
        ctx.say(f"    one at a time {w1:.2f} s wall, {c1:.2f} s CPU, max difference {diff:.3g} m")
        for name, (w, c, n) in {"engine": (sw_e.wall, sw_e.cpu, p.trials),
                                "reference": (sw_r.wall, sw_r.cpu, p.trials),
                                "single": (w1, c1, len(idx))}.items():
            wall[name].append(n / w)
            cpu[name].append(n / c)
        diffs.append(diff)
        agree.append(reference_agreement(res, ref_traj))
        located_engine.append(sum(1 for m in res.metrics if m.located) / p.trials)
        located_ref.append(float(np.mean(np.linalg.norm(ref_traj[-1].mean(axis=1) - setup.targets, axis=-1)
                                         <= res.eps_m)))
    result.facts = {"scenario": SCENARIO, "agents": sc.agents.count, "duration_s": sc.sim.duration,
                    "dt_s": sc.sim.dt, "steps": steps, "trials_per_repeat": p.trials,
                    "repeats": p.repeats, "one_at_a_time_trials_per_repeat": p.sample_trials,
                    "record_every_steps": RECORD_EVERY,
                    "order": "engine, reference, one-at-a-time, interleaved per repeat"}
    for name, label in (("engine", "simulator, batched"), ("reference", "plain batched numpy reference"),
                        ("single", "one trial at a time through AgentController.step")):
        key = "one_at_a_time" if name == "single" else name
        result.add(f"batched_sim.{key}.trials_per_s", "trials/s", cpu[name], f"{label}, per CPU second")
        result.add(f"batched_sim.{key}.wall_trials_per_s", "trials/s", wall[name], f"{label}, per wall second")
        result.add(f"batched_sim.{key}.cpu_seconds_per_1000_trials", "s", [1000.0 / x for x in cpu[name]],
                   f"{label}: CPU time for 1000 trials (scaled linearly when fewer ran)")
        result.add(f"batched_sim.{key}.wall_seconds_per_1000_trials", "s", [1000.0 / x for x in wall[name]],
                   f"{label}: wall time for 1000 trials (scaled linearly when fewer ran)")
    result.add("batched_sim.ratio_vs_reference", "x", [a / b for a, b in zip(cpu["engine"], cpu["reference"])],
               "CPU-time ratio, same trials, same repeat")
    result.add("batched_sim.ratio_vs_one_at_a_time", "x", [a / b for a, b in zip(cpu["engine"], cpu["single"])],
               "CPU-time ratio, same trials, same repeat")
    result.add("batched_sim.wall_ratio_vs_reference", "x", [a / b for a, b in zip(wall["engine"], wall["reference"])])
    result.add("batched_sim.wall_ratio_vs_one_at_a_time", "x", [a / b for a, b in zip(wall["engine"], wall["single"])])
    result.add("batched_sim.max_trajectory_difference", "m", diffs,
               "largest |r_batched - r_per_agent| over the sampled trials, agents and recorded steps")
    result.add("batched_sim.reference_final_position_difference", "m", agree,
               "largest final-position distance engine vs plain reference (different details of "
               "the reading; a sanity check that both fly the same law)")
    result.add("batched_sim.engine.located_fraction", "%", [100.0 * x for x in located_engine])
    result.add("batched_sim.reference.located_fraction", "%", [100.0 * x for x in located_ref],
               "final centroid within eps of [14] (no rest criterion)")
    result.info += [
        ("batched sim: 1000 trials, CPU / wall", ["batched_sim.engine.cpu_seconds_per_1000_trials",
                                                  "batched_sim.engine.wall_seconds_per_1000_trials"], "median"),
        ("plain reference: 1000 trials, CPU / wall", ["batched_sim.reference.cpu_seconds_per_1000_trials",
                                                      "batched_sim.reference.wall_seconds_per_1000_trials"], "median"),
        ("one trial at a time (per-agent path), CPU / wall", ["batched_sim.one_at_a_time.trials_per_s",
                                                              "batched_sim.one_at_a_time.wall_trials_per_s"], "median"),
        ("wall-time ratios: vs reference / vs one at a time", ["batched_sim.wall_ratio_vs_reference",
                                                               "batched_sim.wall_ratio_vs_one_at_a_time"], "median"),
        ("located fraction: engine / reference",
         ["batched_sim.engine.located_fraction", "batched_sim.reference.located_fraction"], "median"),
        ("engine vs reference: largest final-position difference", "batched_sim.reference_final_position_difference", "max"),
    ]
    if ctx.profile and not ctx.quick:
        missed = [o for o in result.outcomes() if o.met is False and "ratio" not in o.measurement
                  and "difference" not in o.measurement]
        if missed:
            small = make_setup(sc, p.trials, 99)
            result.profile.append(f"== cProfile of the batched engine, {p.trials} trials of test 1 ==")
            result.profile.extend(profile_top(lambda: run_engine(sc, small), top=15))
    return result
