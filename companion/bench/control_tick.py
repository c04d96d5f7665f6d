"""Benchmark 1: one tick of the control core, `AgentController.step`, for one agent.

What flight calls every control period. Inputs are precomputed (so only the step is timed)
and realistic: the agent's formation centre circles 0.3 m around (2, 0) at 3 cm per tick, so
its own sample memory keeps refilling (min sample spacing), its neighbours sit at their
formation slots with the signal they would share, and with "3 obstacles" three fixed point
obstacles stay inside kappa the whole time, so the mode table holds three entries and the
barrier terms are live. Gains are thesis test 1's (configs/scenarios/paper-test1.yaml, Table
2), memory 5, with the normalisation that flies (the scenario default, "selective", passed here
explicitly so that the bench never times another one). Two laws are timed: the law as printed
(test 1's file: no delay compensation) and the law that flies (configs/scenarios/
paper-test1-flight.yaml: the 3.2.2 safety suite and the delay compensation of
companion/control/delay.py, fed a measured velocity every tick so that the dead-time estimator
runs as in flight). Timed per call with perf_counter_ns; quoted as median and p99 over the calls.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from companion.bench.results import BenchmarkResult, Target
from companion.bench.timing import profile_top, time_each

SCENARIO = "configs/scenarios/paper-test1.yaml"
FLIGHT_SCENARIO = "configs/scenarios/paper-test1-flight.yaml"  # what flies: compensated
NORMALISATION = "selective"  # the scenario default, what flies (2.2.2)
TARGET_POSITION = np.array([6.0, 0.0])
CENTRE = np.array([2.0, 0.0])
# fixed obstacles within kappa (1.5 m) of slot 0 along its whole circling path
OBSTACLES_3 = np.array([[3.3, 0.0], [2.9, 1.0], [2.8, -1.1]])
SWARM_SIZES = (3, 6, 12, 24, 48)
TARGET_MEDIAN_US = 50.0
# the law that flies must leave most of the pose -> setpoint budget (bench/flight.py: 2 ms) to
# the pose's receipt and the send: a quarter of it
TARGET_COMPENSATED_MEDIAN_US = 500.0

TARGETS = [
    Target("control tick, 6 agents, 3 obstacles, algorithm 1 (CPU time per call)",
           "control_tick.alg1.obstacles3.agents6.cpu", "median", "<=", TARGET_MEDIAN_US, "us"),
    Target("control tick, 6 agents, 3 obstacles, algorithm 2 (CPU time per call)",
           "control_tick.alg2.obstacles3.agents6.cpu", "median", "<=", TARGET_MEDIAN_US, "us"),
    Target("control tick as flown (delay compensation), 6 agents, 3 obstacles, algorithm 2 "
           "(CPU time per call)",
           "control_tick.compensated.alg2.obstacles3.agents6.cpu", "median", "<=",
           TARGET_COMPENSATED_MEDIAN_US, "us"),
]


def control_params(repo, algorithm: int, compensated: bool = False):
    """Test 1's gains (Table 2) with memory 5 and the normalisation that flies, from the
    scenario file (compensated: the flight file, with its delay compensation)."""
    from companion.scenario import load_scenario

    path = repo / (FLIGHT_SCENARIO if compensated else SCENARIO)
    params = load_scenario(str(path)).control_params(algorithm=algorithm)
    if params.compensation.enabled != compensated:
        raise RuntimeError(f"{path.name}: delay compensation is "
                           f"{'on' if params.compensation.enabled else 'off'}, the bench expects "
                           f"it {'on' if compensated else 'off'}")
    return dataclasses.replace(params, memory=5, normalisation=NORMALISATION)


def signal_value(positions: np.ndarray) -> np.ndarray:
    """J = -(r - r*)^T (r - r*), eq [4] with P = I (test 1)."""
    d = positions - TARGET_POSITION
    return -np.einsum("...i,...i->...", d, d)


@dataclasses.dataclass(frozen=True)
class TickInputs:
    t: float
    position: np.ndarray
    signal: float
    neighbours: object  # NeighbourObs
    obstacle_positions: np.ndarray
    obstacle_ids: np.ndarray
    velocity: np.ndarray  # (2,) measured with the pose [m/s] (what the delay compensation learns from)


def make_inputs(n_agents: int, n_obstacles: int, ticks: int, dt: float = 0.05) -> tuple[np.ndarray, list[TickInputs]]:
    """Formation offsets and `ticks` precomputed step inputs for the agent in slot 0."""
    from companion.control import NeighbourObs, formation_offsets

    radius = max(0.5, 0.5 * n_agents / 6.0)  # keep neighbours about as far apart as in test 1
    offsets = np.asarray(formation_offsets("circle", n_agents, radius), dtype=float)
    obstacles = OBSTACLES_3[:n_obstacles] if n_obstacles else np.zeros((0, 2))
    obstacle_ids = np.arange(len(obstacles), dtype=int)
    slots = np.arange(1, n_agents, dtype=int)
    out = []
    step_angle = 0.03 / 0.3  # 3 cm of arc per tick on a 0.3 m circle
    speed = 0.03 / dt  # along the circle [m/s]
    for k in range(ticks):
        a = k * step_angle
        centre = CENTRE + 0.3 * np.array([math.cos(a), math.sin(a)])
        velocity = speed * np.array([-math.sin(a), math.cos(a)])
        positions = centre + offsets - offsets[0] + np.array([0.5, 0.0])  # slot 0 near (2.5, 0)
        signals = signal_value(positions)
        out.append(TickInputs(
            t=k * dt,
            position=positions[0].copy(),
            signal=float(signals[0]),
            neighbours=NeighbourObs(positions=positions[1:].copy(), signal=signals[1:].copy(), slots=slots),
            obstacle_positions=obstacles.copy(),
            obstacle_ids=obstacle_ids,
            velocity=velocity,
        ))
    return offsets, out


def _step(ctrl, x: TickInputs, compensated: bool, t: float | None = None):
    return ctrl.step(x.t if t is None else t, x.position, x.signal, x.neighbours,
                     x.obstacle_positions, x.obstacle_ids,
                     measured_velocity=x.velocity if compensated else None)


def time_ticks(repo, algorithm: int, n_agents: int, n_obstacles: int, calls: int,
               warmup: int, compensated: bool = False) -> tuple[list[float], list[float]]:
    """(wall, cpu) microseconds of each call."""
    from companion.control import AgentController

    params = control_params(repo, algorithm, compensated)
    offsets, inputs = make_inputs(n_agents, n_obstacles, calls + warmup)
    ctrl = AgentController(params, offsets, 0)
    it = iter(inputs)

    def one():
        return _step(ctrl, next(it), compensated)

    wall, cpu = time_each(one, calls, warmup)
    # guard: the command must be what flight would send (finite); a benchmark of a broken step is void
    x = inputs[-1]
    v = np.asarray(_step(ctrl, x, compensated, x.t + 0.05).velocity, dtype=float)
    if not np.all(np.isfinite(v)):
        raise RuntimeError(f"AgentController.step returned a non-finite velocity {v}")
    return wall, cpu


def profile_ticks(repo, algorithm: int, n_agents: int, n_obstacles: int, calls: int,
                  compensated: bool = False) -> list[str]:
    from companion.control import AgentController

    params = control_params(repo, algorithm, compensated)
    offsets, inputs = make_inputs(n_agents, n_obstacles, calls)
    ctrl = AgentController(params, offsets, 0)

    def loop():
        for x in inputs:
            _step(ctrl, x, compensated)

    return profile_top(loop, top=15)


def run(ctx) -> BenchmarkResult:
    import companion.control  # noqa: F401 - ImportError here means "not landed": skipped

    calls, warmup = (60, 10) if ctx.quick else (3000, 200)
    growth_calls = 40 if ctx.quick else 1500
    result = BenchmarkResult("control_tick", targets=list(TARGETS))
    result.facts = {"scenario": SCENARIO, "compensated_scenario": FLIGHT_SCENARIO,
                    "normalisation": NORMALISATION, "memory": 5, "calls": calls, "warmup": warmup,
                    "growth_calls": growth_calls, "growth_obstacles": 3, "agent_slot": 0,
                    "unit_note": "wall time of one AgentController.step call"}
    for algorithm in (1, 2):
        for n_obstacles in (0, 3):
            key = f"control_tick.alg{algorithm}.obstacles{n_obstacles}.agents6"
            ctx.say(f"  {key}")
            wall, cpu = time_ticks(ctx.repo, algorithm, 6, n_obstacles, calls, warmup)
            what = f"one step, 6 agents (5 neighbours), memory 5, {n_obstacles} obstacles in view, algorithm {algorithm}"
            result.add(key, "us", wall, what + ", wall time")
            result.add(key + ".cpu", "us", cpu, what + ", thread CPU time")
            result.info.append((f"control tick, 6 agents, {n_obstacles} obstacles, algorithm {algorithm}: "
                                "CPU / wall", [key + ".cpu", key], "median,p99"))
    for algorithm in (1, 2):
        for n_obstacles in (0, 3):
            key = f"control_tick.compensated.alg{algorithm}.obstacles{n_obstacles}.agents6"
            ctx.say(f"  {key}")
            wall, cpu = time_ticks(ctx.repo, algorithm, 6, n_obstacles, calls, warmup, compensated=True)
            what = (f"one step as flown (delay compensation, safety 3.2.2), 6 agents, memory 5, "
                    f"{n_obstacles} obstacles in view, algorithm {algorithm}")
            result.add(key, "us", wall, what + ", wall time")
            result.add(key + ".cpu", "us", cpu, what + ", thread CPU time")
            result.info.append((f"control tick as flown (compensated), 6 agents, {n_obstacles} obstacles, "
                                f"algorithm {algorithm}: CPU / wall", [key + ".cpu", key], "median,p99"))
    for algorithm in (1, 2):
        keys = []
        for n in SWARM_SIZES:
            key = f"control_tick.growth.alg{algorithm}.agents{n}"
            wall, cpu = time_ticks(ctx.repo, algorithm, n, 3, growth_calls, warmup)
            what = f"one step, {n} agents ({n - 1} neighbours), 3 obstacles, algorithm {algorithm}"
            result.add(key, "us", wall, what + ", wall time")
            result.add(key + ".cpu", "us", cpu, what + ", thread CPU time")
            keys.append(key + ".cpu")
        result.info.append((f"control tick CPU vs swarm size {'/'.join(map(str, SWARM_SIZES))} agents, "
                            f"3 obstacles, algorithm {algorithm}", keys, "median"))
    if ctx.profile and not ctx.quick:
        worst = [o for o in result.outcomes() if o.met is False]
        for o in worst:
            algorithm = 1 if ".alg1." in o.measurement else 2
            compensated = ".compensated." in o.measurement
            result.profile.append(f"== profile of {o.measurement} (1000 calls) ==")
            result.profile.extend(profile_ticks(ctx.repo, algorithm, 6, 3, 1000, compensated))
    return result
