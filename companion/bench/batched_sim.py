"""Benchmark 2: batched Monte Carlo simulation of thesis test 1, two ways side by side.

1. the simulator (`companion.sim.engine.simulate`): all trials and agents in one batch;
2. one trial at a time through the per-agent path flight uses (`AgentController.step` per agent
   per tick), on a sample of the same trials, which also gives the largest position difference
   between the batched and the per-agent trajectories.

Speed comes from batching over trials and agents, so the batched run is measured against the
same law stepped one agent at a time. The two run interleaved, repeat after repeat, in one
process, so that their ratio is taken between runs that saw the same machine load.
Test 1: 6 agents, 60 s at dt 0.02 (3000 steps), configs/scenarios/paper-test1.yaml. Quick mode
shortens the flight to 2 s and the trial counts.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from companion.bench.results import BenchmarkResult, NotReady, Target
from companion.bench.timing import Stopwatch, profile_top

SCENARIO = "configs/scenarios/paper-test1.yaml"
TARGETS = [
    Target("batched sim: 1000 trials of test 1 (6 agents, 60 s, dt 0.02), CPU time",
           "batched_sim.engine.cpu_seconds_per_1000_trials", "median", "<=", 10.0, "s"),
    Target("batched sim vs one trial at a time, per-agent path (side by side, CPU time)",
           "batched_sim.ratio_vs_one_at_a_time", "median", ">=", 20.0, "x"),
    Target("batched vs per-agent trajectories: largest position difference",
           "batched_sim.max_trajectory_difference", "max", "<=", 1e-9, "m"),
]


@dataclasses.dataclass(frozen=True)
class Plan:
    trials: int  # batched trials per repeat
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


RECORD_EVERY = 5  # record every 5th step (0.1 s) in both, so trajectories compare sample by sample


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


def run(ctx) -> BenchmarkResult:
    from companion.sim.engine import simulate  # noqa: F401 - ImportError: engine not landed

    p = plan(ctx.quick)
    sc = load(ctx.repo, p.duration_s)
    result = BenchmarkResult("batched_sim", targets=list(TARGETS))
    wall = {"engine": [], "single": []}  # trials per wall second
    cpu = {"engine": [], "single": []}  # trials per CPU second
    diffs, located = [], []
    steps = 0
    for rep in range(p.repeats):
        seed = int(sc.sim.seed) + rep
        setup = make_setup(sc, p.trials, seed)
        steps = setup.steps
        ctx.say(f"  repeat {rep + 1}/{p.repeats}: engine, {p.trials} trials x {setup.steps} steps")
        sw_e, res = run_engine(sc, setup)
        ctx.say(f"    engine {sw_e.wall:.2f} s wall, {sw_e.cpu:.2f} s CPU; one at a time, "
                f"{p.sample_trials} trials ...")
        idx = list(range(min(p.sample_trials, p.trials)))
        w1, c1, diff = run_one_at_a_time(sc, setup, res, idx)
        ctx.say(f"    one at a time {w1:.2f} s wall, {c1:.2f} s CPU, max difference {diff:.3g} m")
        for name, (w, c, n) in {"engine": (sw_e.wall, sw_e.cpu, p.trials),
                                "single": (w1, c1, len(idx))}.items():
            wall[name].append(n / w)
            cpu[name].append(n / c)
        diffs.append(diff)
        located.append(sum(1 for m in res.metrics if m.located) / p.trials)
    result.facts = {"scenario": SCENARIO, "agents": sc.agents.count, "duration_s": sc.sim.duration,
                    "dt_s": sc.sim.dt, "steps": steps, "trials_per_repeat": p.trials,
                    "repeats": p.repeats, "one_at_a_time_trials_per_repeat": p.sample_trials,
                    "record_every_steps": RECORD_EVERY,
                    "order": "engine, one-at-a-time, interleaved per repeat"}
    for name, label in (("engine", "simulator, batched"),
                        ("single", "one trial at a time through AgentController.step")):
        key = "one_at_a_time" if name == "single" else name
        result.add(f"batched_sim.{key}.trials_per_s", "trials/s", cpu[name],
                   f"{label}, per CPU second")
        result.add(f"batched_sim.{key}.wall_trials_per_s", "trials/s", wall[name],
                   f"{label}, per wall second")
        result.add(f"batched_sim.{key}.cpu_seconds_per_1000_trials", "s",
                   [1000.0 / x for x in cpu[name]],
                   f"{label}: CPU time for 1000 trials (scaled linearly when fewer ran)")
        result.add(f"batched_sim.{key}.wall_seconds_per_1000_trials", "s",
                   [1000.0 / x for x in wall[name]],
                   f"{label}: wall time for 1000 trials (scaled linearly when fewer ran)")
    result.add("batched_sim.ratio_vs_one_at_a_time", "x",
               [a / b for a, b in zip(cpu["engine"], cpu["single"])],
               "CPU-time ratio, same trials, same repeat")
    result.add("batched_sim.wall_ratio_vs_one_at_a_time", "x",
               [a / b for a, b in zip(wall["engine"], wall["single"])])
    result.add("batched_sim.max_trajectory_difference", "m", diffs,
               "largest |r_batched - r_per_agent| over the sampled trials, agents and recorded steps")
    result.add("batched_sim.engine.located_fraction", "%", [100.0 * x for x in located])
    result.info += [
        ("batched sim: 1000 trials, CPU / wall", ["batched_sim.engine.cpu_seconds_per_1000_trials",
                                                  "batched_sim.engine.wall_seconds_per_1000_trials"],
         "median"),
        ("one trial at a time (per-agent path), CPU / wall",
         ["batched_sim.one_at_a_time.trials_per_s", "batched_sim.one_at_a_time.wall_trials_per_s"],
         "median"),
        ("wall-time ratio vs one at a time", "batched_sim.wall_ratio_vs_one_at_a_time", "median"),
        ("located fraction (engine)", "batched_sim.engine.located_fraction", "median"),
    ]
    if ctx.profile and not ctx.quick:
        missed = [o for o in result.outcomes() if o.met is False and "ratio" not in o.measurement
                  and "difference" not in o.measurement]
        if missed:
            small = make_setup(sc, p.trials, 99)
            result.profile.append(f"== cProfile of the batched engine, {p.trials} trials of test 1 ==")
            result.profile.extend(profile_top(lambda: run_engine(sc, small), top=15))
    return result
