"""``companion sim SCENARIO.yaml``: run a scenario offline, print what happened, draw it.

    companion sim configs/scenarios/paper-test1.yaml
    companion sim configs/scenarios/alg1-limitation.yaml --algorithm 1 --trials 20 --plot out/a1.png
    companion sim configs/scenarios/lab-2.yaml --json

Exit codes: 0 when the simulation ran (whatever its outcome: read ``located`` / ``collisions``);
2 when the scenario cannot be used (one line ``FILE: KEY: PROBLEM`` on stderr) or an argument
is out of range.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from companion.errors import ConfigError

EXIT_OK = 0
EXIT_UNUSABLE = 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", metavar="SCENARIO.yaml", help="scenario file (configs/scenarios/)")
    parser.add_argument("--algorithm", type=int, choices=(1, 2), default=None,
                        help="1 augmented signal (2.3) or 2 local repulsion (2.4); default: the file's")
    parser.add_argument("--trials", type=int, default=None, metavar="N",
                        help="Monte Carlo trials (default: sim.trials of the file)")
    parser.add_argument("--seed", type=int, default=None, metavar="S",
                        help="random seed of the perturbations (default: sim.seed)")
    parser.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                        help="simulated time per trial (default: sim.duration)")
    parser.add_argument("--json", action="store_true",
                        help="print exactly one JSON object on stdout (no human text)")
    parser.add_argument("--plot", metavar="FILE.png", default=None,
                        help="draw trajectories to FILE.png, and FILE-centroid.png, "
                             "FILE-gradient.png beside it")
    parser.add_argument("--engine", choices=("batched", "per_agent"), default="batched",
                        help="batched: all trials at once (fast); per_agent: every agent through "
                             "its own AgentController, as flight runs it (slow, a cross-check)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    parser.add_argument("--max-memory", default=None, metavar="SIZE",
                        help="refuse a run estimated to need more memory than this, e.g. 4G or "
                             "512M (default 4G)")
    parser.add_argument("--max-time", type=float, default=None, metavar="SECONDS",
                        help="refuse a run estimated to take longer than this (default a day)")


def run(args: argparse.Namespace) -> int:
    try:
        scenario = _load(args)
    except ConfigError as err:
        print(err, file=sys.stderr)
        return EXIT_UNUSABLE

    from companion.sim.engine import simulate
    from companion.sim.metrics import summarize

    algorithm = args.algorithm or scenario.algorithm
    # soft problems the control core sees in the combination (not errors: the run goes on)
    problems = getattr(scenario.control_params(algorithm), "problems", lambda: [])()
    warnings = [f"{scenario.path}: avoidance: {w}" for w in problems]
    if not args.json:
        for w in warnings:
            print(f"warning: {w}", file=sys.stderr)
    for w in scenario.warnings:
        warnings.append(w)
        if not args.json:
            print(f"warning: {w}", file=sys.stderr)
    trials = scenario.sim.trials
    try:
        est = _check_budget(args, scenario)
    except ConfigError as err:
        print(err, file=sys.stderr)
        return EXIT_UNUSABLE
    progress = None
    if not args.no_progress and sys.stderr.isatty():
        progress = _ProgressBar(f"{scenario.name} (algorithm {algorithm})")
    started = time.monotonic()
    try:
        result = simulate(scenario, trials=trials, seed=scenario.sim.seed, algorithm=algorithm,
                          progress=progress, engine=args.engine)
    except ConfigError as err:  # the control core refused a combination of the file's keys
        print(err, file=sys.stderr)
        return EXIT_UNUSABLE
    except MemoryError:  # the estimate was short of what this machine can give
        print(f"{scenario.path}: <root>: out of memory during the run (lower agents.count, "
              f"sim.trials or --max-memory)", file=sys.stderr)
        return EXIT_UNUSABLE
    finally:
        if progress is not None:
            progress.close()
    wall_s = time.monotonic() - started
    summary = dict(summarize(scenario, algorithm, list(result.metrics), result.eps_m))
    summary.setdefault("scenario", scenario.name)
    summary.setdefault("algorithm", algorithm)
    summary.setdefault("trials", len(result.metrics))
    summary["file"] = scenario.path
    summary["wall_time_s"] = round(wall_s, 3)
    summary["engine"] = args.engine
    summary["warnings"] = warnings
    # what the run was expected to cost, beside what it took (to keep the estimate honest)
    summary["estimate"] = {"memory_bytes": est.bytes, "wall_time_s": round(est.seconds, 3)}

    plots: list[str] = []
    if args.plot:
        try:
            plots = write_plots(scenario, result, args.plot, algorithm)
        except ImportError as exc:
            print(f"{args.plot}: cannot plot: {exc} (pip install 'swarm-companion[plot]')",
                  file=sys.stderr)
            return EXIT_UNUSABLE
        summary["plots"] = plots

    if args.json:
        print(json.dumps(_jsonable(summary), sort_keys=False))
    else:
        print(format_summary(scenario, summary))
        for p in plots:
            print(f"  plot: {p}")
    return EXIT_OK


def _load(args: argparse.Namespace):
    import dataclasses

    from companion.errors import ParamError
    from companion.scenario import SCHEMA, load_scenario, steps_problem

    sc = load_scenario(args.scenario)
    if args.algorithm is not None:
        sc = sc.with_algorithm(args.algorithm)

    def checked(flag: str, key: str, value):
        """A command-line override, checked against the declaration of the key it replaces."""
        try:
            return SCHEMA[key].check(value, flag)
        except ParamError as exc:
            raise ConfigError(args.scenario, flag, exc.problem) from None

    sim = sc.sim
    if args.trials is not None:
        sim = dataclasses.replace(sim, trials=checked("--trials", "sim.trials", args.trials))
    if args.seed is not None:
        sim = dataclasses.replace(sim, seed=checked("--seed", "sim.seed", args.seed))
    if args.duration is not None:
        duration = checked("--duration", "sim.duration", args.duration)
        if duration < 2 * sim.dt:
            raise ConfigError(args.scenario, "--duration",
                              f"must be >= 2 dt ({2 * sim.dt:g} s), got {args.duration}")
        problem = steps_problem(duration, sim.dt)
        if problem:
            raise ConfigError(args.scenario, "--duration", problem)
        sim = dataclasses.replace(sim, duration=duration)
    # the control core validates its own combinations: surface them as scenario errors now
    sc.control_params(sc.algorithm)
    return dataclasses.replace(sc, sim=sim)


def _check_budget(args: argparse.Namespace, scenario):
    """Refuse (ConfigError) a run whose estimated memory or time is over the limits, before
    the engine allocates anything."""
    from companion.sim.budget import (DEFAULT_MAX_MEMORY, DEFAULT_MAX_TIME_S, estimate,
                                      fmt_bytes, fmt_seconds, parse_bytes)

    try:
        max_memory = DEFAULT_MAX_MEMORY if args.max_memory is None else parse_bytes(args.max_memory)
    except ValueError as exc:
        raise ConfigError(args.scenario, "--max-memory", str(exc)) from None
    max_time = DEFAULT_MAX_TIME_S if args.max_time is None else args.max_time
    if not (math.isfinite(max_time) and max_time > 0):
        raise ConfigError(args.scenario, "--max-time", f"must be a positive number of seconds, "
                                                      f"got {args.max_time}")
    steps = int(round(scenario.sim.duration / scenario.sim.dt))
    est = estimate(scenario, trials=scenario.sim.trials, steps=steps, engine=args.engine)
    what = (f"{scenario.agents.count} agents x {scenario.sim.trials} trials x {steps} steps, "
            f"{len(scenario.obstacles)} obstacles: {est.text()}")
    if est.bytes > max_memory:
        raise ConfigError(scenario.path, "<root>", f"{what}; over --max-memory {fmt_bytes(max_memory)} "
                                                   "(lower agents.count or sim.trials, or raise it)")
    if est.seconds > max_time:
        raise ConfigError(scenario.path, "<root>", f"{what}; over --max-time {fmt_seconds(max_time)} "
                                                   "(shorten sim.duration, or raise it)")
    return est


def _jsonable(v):
    """NaN / inf become null (JSON has neither); numpy scalars become Python numbers."""
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if hasattr(v, "item") and not isinstance(v, (str, bytes)):
        try:
            v = v.item()
        except (TypeError, ValueError):
            pass
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _fmt(v, unit: str = "", digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    if isinstance(v, float):
        return f"{v:.{digits}f}{(' ' + unit) if unit else ''}"
    return f"{v}{(' ' + unit) if unit else ''}"


def format_summary(scenario, s: dict) -> str:
    """A short human summary of a summarize() dict."""
    n = s.get("trials")
    fig = f" [{scenario.figure}]" if scenario.figure else ""
    lines = [
        f"{s.get('scenario')}{fig}: algorithm {s.get('algorithm')}, {n} trial(s) of "
        f"{scenario.sim.duration:g} s, {scenario.agents.count} agents, "
        f"{len(scenario.obstacles)} obstacle(s)",
        f"  located               {s.get('located')}/{n}   (centroid within "
        f"{_fmt(s.get('tolerance_m', s.get('eps_m')), 'm')} of the target and at rest)",
        f"  obstacle collisions   {s.get('collisions')}/{n}",
        f"  keep-out entries      {s.get('keepout_entries')}/{n}",
        f"  agent collisions      {s.get('agent_collisions')}/{n}",
        f"  median time to locate {_fmt(s.get('median_time_to_locate_s'), 's', 1)}",
        f"  max final centroid error {_fmt(s.get('max_final_centroid_error_m'), 'm')}",
        f"  min obstacle distance {_fmt(s.get('min_obstacle_distance_m'), 'm')}   "
        f"min agent separation {_fmt(s.get('min_agent_separation_m'), 'm')}",
        f"  eps [14]              {_fmt(s.get('eps_m'), 'm')}",
    ]
    if "max_residual_speed_mps" in s or "residual_speed_mps" in s:
        v = s.get("max_residual_speed_mps", s.get("residual_speed_mps"))
        lines.append(f"  residual speed (max)  {_fmt(v, 'm/s', 3)}")
    if scenario.boundary is not None and s.get("left_room") is not None:
        lines.append(f"  left the room         {s.get('left_room')}/{n}")
    lines.append(f"  ({s.get('wall_time_s', 0):.1f} s wall time)")
    return "\n".join(lines)


def plot_paths(base: str) -> tuple[str, str, str]:
    """FILE.png -> (FILE.png, FILE-centroid.png, FILE-gradient.png)."""
    p = Path(base)
    stem = p.with_suffix("") if p.suffix.lower() == ".png" else p
    return (str(stem) + ".png", str(stem) + "-centroid.png", str(stem) + "-gradient.png")


def write_plots(scenario, result, base: str, algorithm: int) -> list[str]:
    """Trajectories (all trials overlaid), centroid against time, and (with obstacles) the
    gradient field of the agent that came closest to an obstacle. Returns the files written."""
    from companion.sim import plots

    traj_path, cen_path, grad_path = plot_paths(base)
    times, positions, targets, obstacles = plots.tracks_of(result)
    out = []
    many = f", {len(positions)} trials overlaid" if len(positions) > 1 else ""
    fig = plots.plot_trajectories(scenario, positions, boxes=plots.boxes_of(result, scenario),
                                  targets=targets[0], obstacles=obstacles[0],
                                  title=f"{scenario.name}: algorithm {algorithm}{many}")
    out.append(plots.save(fig, traj_path))
    tol = scenario.success.tolerance_m or getattr(result, "eps_m", None)
    fig = plots.plot_centroid(scenario, times, positions, tolerance_m=tol,
                              title=f"{scenario.name}: formation centroid, algorithm {algorithm}")
    out.append(plots.save(fig, cen_path))
    if scenario.obstacles and scenario.reference is None:
        agent = plots.closest_agent_to_obstacles(scenario, positions[0])
        X, Y = _field_grid(scenario, positions[0][:, agent])
        GX, GY, ghosts = plots.gradient_field(scenario, algorithm, agent, X, Y)
        fig = plots.plot_gradient_field(scenario, X, Y, GX, GY, agent=agent, ghosts=ghosts,
                                        title=f"{scenario.name}: gradient estimated by agent "
                                              f"{agent + 1}, algorithm {algorithm} "
                                              f"(rigid formation)")
        out.append(plots.save(fig, grad_path))
    return out


def _field_grid(scenario, path, cells: int = 24):
    """A grid over the agent's path, the obstacles and the target (about ``cells`` across)."""
    import numpy as np

    pts = np.concatenate([np.asarray(path).reshape(-1, 2), scenario.obstacle_positions(),
                          np.asarray([scenario.signal.target])])
    lo, hi = pts.min(axis=0) - 0.5, pts.max(axis=0) + 0.5
    step = float(max(hi - lo)) / cells
    xs = np.arange(lo[0], hi[0] + step / 2, step)
    ys = np.arange(lo[1], hi[1] + step / 2, step)
    return np.meshgrid(xs, ys)


class _ProgressBar:
    """A one-line progress bar on stderr, redrawn at most ten times a second."""

    def __init__(self, label: str, width: int = 30) -> None:
        self.label = label
        self.width = width
        self.last = 0.0
        self.started = time.monotonic()
        self.drawn = False

    def __call__(self, done: int, total: int) -> None:
        now = time.monotonic()
        if done < total and now - self.last < 0.1:
            return
        self.last = now
        frac = 0.0 if total <= 0 else min(1.0, done / total)
        filled = int(round(frac * self.width))
        eta = (now - self.started) * (1 - frac) / frac if frac > 0 else float("nan")
        eta_s = f"{eta:4.0f} s left" if math.isfinite(eta) else "        "
        sys.stderr.write(f"\r{self.label} [{'#' * filled}{'.' * (self.width - filled)}] "
                         f"{100 * frac:5.1f}% {eta_s}")
        sys.stderr.flush()
        self.drawn = True

    def close(self) -> None:
        if self.drawn:
            sys.stderr.write("\n")
            sys.stderr.flush()
