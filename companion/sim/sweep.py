"""``companion sweep SCENARIO --vary KEY=SPEC ...``: one Monte Carlo run per point of a grid.

    companion sweep configs/scenarios/paper-test1.yaml --vary gains.alpha=0.6:1.8:3 \\
        --vary avoidance.rho=0.3,0.4 --trials 10 --plot out/sweep.png

KEY is any scalar scenario key of the schema (``companion.scenario.SCHEMA``: gains.alpha,
avoidance.rho, dynamics.delay_s, agents.radius, ...); SPEC is a list ``0.5,1.0,1.5`` or a
range ``LO:HI:N`` (N evenly spaced points, both ends included). Several ``--vary`` give the
cartesian product, the first key varying slowest.

Every point is the scenario file with its keys set, validated by the scenario loader as if it
had been written so (a bad key or value exits 2 with ``FILE: KEY: PROBLEM`` before anything
runs), and run exactly as ``companion sim`` runs that file: the same batched engine, the same
``summarize`` numbers. Every point uses the scenario's seed (or ``--seed``), so the points see
the same perturbations (common random numbers: a difference between two points is the
parameter's, not the draw's) and a point's result does not depend on which points run before it.

Exit codes: 0 when the sweep ran; 2 when the scenario, a ``--vary`` or another argument cannot
be used, or the grid's estimated cost is over ``--max-memory`` / ``--max-time``.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import difflib
import itertools
import json
import math
import sys
import time
from typing import Any

from companion.errors import ConfigError, ParamError

EXIT_OK = 0
EXIT_UNUSABLE = 2

#: the most points one sweep may have: every point is validated (a scenario parse) before the
#: first runs, and a grid larger than this is a mistake in a SPEC rather than a plan
MAX_POINTS = 500
#: the most points one range may have
MAX_RANGE_POINTS = 200
#: the flags that set a scenario key, which a --vary of the same key would contradict
_FLAG_KEYS = {"algorithm": "--algorithm", "sim.trials": "--trials", "sim.seed": "--seed",
              "sim.duration": "--duration"}


# ---------------------------------------------------------------------------------------------
# The grid: parsing --vary KEY=SPEC and the cartesian product.


def _declaration(key: str, file: str):
    from companion.scenario import SCHEMA

    p = SCHEMA.get(key)
    if p is None:
        close = difflib.get_close_matches(key, list(SCHEMA), n=1, cutoff=0.6)
        hint = f" (did you mean {close[0]!r}?)" if close else \
            " (python -m companion.scenario --table lists the keys)"
        raise ConfigError(file, key, "not a scalar scenario key" + hint)
    return p


def _checked(p, value: Any, key: str, file: str) -> Any:
    try:
        return p.check(value, key)
    except ParamError as exc:
        raise ConfigError(file, key, exc.problem) from None


def parse_spec(key: str, spec: str, file: str) -> tuple:
    """The values of ``key`` that ``spec`` lists (``a,b,c``) or spans (``LO:HI:N``), each
    checked against the key's declaration; ConfigError(file, key, problem) otherwise."""
    import numpy as np
    import yaml

    from companion.limits import YamlTooBig, load_yaml

    p = _declaration(key, file)
    spec = spec.strip()
    if not spec:
        raise ConfigError(file, key, "empty SPEC (expected a list a,b,c or a range LO:HI:N)")
    if ":" in spec and "," not in spec:
        parts = spec.split(":")
        if len(parts) != 3:
            raise ConfigError(file, key, f"a range is LO:HI:N, got {spec!r}")
        if p.kind not in ("number", "integer"):
            raise ConfigError(file, key, f"a range needs a numeric key, {key} is a {p.kind}")
        try:
            lo, hi = float(parts[0]), float(parts[1])
            n = int(parts[2])
        except ValueError:
            raise ConfigError(file, key, f"a range is LO:HI:N with numbers LO, HI and a whole "
                                         f"number N, got {spec!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ConfigError(file, key, f"range ends must be finite, got {spec!r}")
        if not 2 <= n <= MAX_RANGE_POINTS:
            raise ConfigError(file, key, f"N must be 2 to {MAX_RANGE_POINTS} points, got {n}")
        # 12 significant digits: 0.2:2.0:10 gives 0.4, not linspace's 0.4000000000000001
        raw = [float(f"{x:.12g}") for x in np.linspace(lo, hi, n)]
        if p.kind == "integer":
            if any(x != round(x) for x in raw):
                raise ConfigError(file, key, f"{key} is a whole number; {spec!r} gives "
                                             f"{raw} (choose N so that the steps are whole)")
            raw = [int(round(x)) for x in raw]
    else:
        raw = []
        for item in spec.split(","):
            item = item.strip()
            if not item:
                raise ConfigError(file, key, f"empty value in the list {spec!r}")
            try:
                raw.append(load_yaml(item))  # the bounded loader, as every file's
            except (yaml.YAMLError, YamlTooBig):
                raise ConfigError(file, key, f"cannot read value {item!r}") from None
    values = tuple(_checked(p, v, key, file) for v in raw)
    if len(set(map(repr, values))) != len(values):
        raise ConfigError(file, key, f"the same value twice in {spec!r}")
    return values


def parse_vary(text: str, file: str) -> tuple[str, tuple]:
    """``KEY=SPEC`` -> (key, values)."""
    key, sep, spec = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(file, "--vary", f"expected KEY=SPEC, got {text!r}")
    return key, parse_spec(key, spec, file)


def grid(axes: list[tuple[str, tuple]], file: str) -> list[dict[str, Any]]:
    """Every combination of the axes' values, the first axis varying slowest."""
    keys = [k for k, _ in axes]
    for k in keys:
        if keys.count(k) > 1:
            raise ConfigError(file, k, "given in two --vary")
    size = math.prod(len(v) for _, v in axes)
    if size > MAX_POINTS:
        raise ConfigError(file, "--vary", f"{size} points, more than {MAX_POINTS}")
    return [dict(zip(keys, combo)) for combo in itertools.product(*(v for _, v in axes))]


# ---------------------------------------------------------------------------------------------
# A point: the file with its keys set, through the loader.


def _set(doc: dict, key: str, value: Any, file: str) -> None:
    parts = key.split(".")
    node = doc
    for i, part in enumerate(parts[:-1]):
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        elif isinstance(child, str) and ".".join(parts[:i + 1]) == "normalisation":
            child = node[part] = {"strategy": child}  # the shorthand `normalisation: saturate`
        elif not isinstance(child, dict):
            raise ConfigError(file, ".".join(parts[:i + 1]),
                              f"is not a mapping in the file, cannot set {key}")
        node = child
    node[parts[-1]] = value


def point_scenario(base, values: dict[str, Any]):
    """``base`` (a loaded Scenario) with ``values`` (dotted key -> value) written into its file
    and the whole file validated again: the point is what a file with those values would be."""
    import yaml

    from companion.scenario import parse_scenario

    doc = copy.deepcopy(base.raw)
    for key, value in values.items():
        _set(doc, key, value, base.path)
    return parse_scenario(yaml.safe_dump(doc, sort_keys=False), base.path)


# ---------------------------------------------------------------------------------------------
# The command.


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", metavar="SCENARIO.yaml", help="scenario file (configs/scenarios/)")
    parser.add_argument("--vary", action="append", default=[], metavar="KEY=SPEC", required=True,
                        help="a scenario key and its values: a list a,b,c or a range LO:HI:N; "
                             "several give the grid")
    parser.add_argument("--algorithm", type=int, choices=(1, 2), default=None,
                        help="1 augmented signal (2.3) or 2 local repulsion (2.4); default: the file's")
    parser.add_argument("--trials", type=int, default=None, metavar="N",
                        help="Monte Carlo trials per point (default: sim.trials of the file)")
    parser.add_argument("--seed", type=int, default=None, metavar="S",
                        help="random seed of every point (default: sim.seed)")
    parser.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                        help="simulated time per trial (default: sim.duration)")
    parser.add_argument("--json", action="store_true",
                        help="print exactly one JSON object on stdout (no human text)")
    parser.add_argument("--plot", metavar="FILE.png", default=None,
                        help="located fraction against one key (lines) or two keys (heat map), "
                             "points with a collision marked")
    parser.add_argument("--progress", action="store_true",
                        help="progress bar with ETA on stderr even when it is not a terminal")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--max-memory", default=None, metavar="SIZE",
                        help="refuse a point estimated to need more memory than this (default 4G)")
    parser.add_argument("--max-time", type=float, default=None, metavar="SECONDS",
                        help="refuse a sweep estimated to take longer than this in all "
                             "(default a day)")


@dataclasses.dataclass(frozen=True)
class _Point:
    values: dict
    scenario: Any
    estimate: Any


def prepare(args: argparse.Namespace) -> tuple[Any, list[_Point]]:
    """The base scenario and every point, validated and costed; ConfigError on anything that
    cannot run (before any point runs)."""
    from companion.sim import cli as sim_cli

    file = args.scenario
    axes = [parse_vary(v, file) for v in args.vary]
    for key, _ in axes:
        flag = _FLAG_KEYS.get(key)
        if flag is not None and getattr(args, flag[2:]) is not None:
            raise ConfigError(file, key, f"varied and set by {flag}: choose one")
    points = grid(axes, file)
    if args.plot and len(axes) > 2:
        raise ConfigError(file, "--plot", f"draws one or two keys, {len(axes)} are varied")
    base = sim_cli._load(args)  # the file and the flags, checked as `companion sim` checks them
    flags = {"algorithm": args.algorithm, "sim.trials": args.trials, "sim.seed": args.seed,
             "sim.duration": args.duration}
    flags = {k: v for k, v in flags.items() if v is not None}
    prepared = []
    for values in points:
        try:
            sc = point_scenario(base, {**flags, **values})
            sc.control_params(sc.algorithm)  # the control core's checks across the point's keys
        except ConfigError as err:  # a check across keys: say which point broke it
            raise ConfigError(err.file, err.key, f"{err.problem} (at {_label(values)})") from None
        prepared.append(_Point(values=values, scenario=sc, estimate=None))
    return base, _costed(args, base, prepared)


def _costed(args, base, points: list[_Point]) -> list[_Point]:
    """The points with their estimates; ConfigError when one point needs more memory than
    --max-memory, or all of them more time than --max-time (the simulator's own estimate)."""
    from companion.sim.budget import (DEFAULT_MAX_MEMORY, DEFAULT_MAX_TIME_S, estimate,
                                      fmt_bytes, fmt_seconds, parse_bytes)

    file = args.scenario
    try:
        max_memory = DEFAULT_MAX_MEMORY if args.max_memory is None else parse_bytes(args.max_memory)
    except ValueError as exc:
        raise ConfigError(file, "--max-memory", str(exc)) from None
    max_time = DEFAULT_MAX_TIME_S if args.max_time is None else args.max_time
    if not (math.isfinite(max_time) and max_time > 0):
        raise ConfigError(file, "--max-time", f"must be a positive number of seconds, "
                                              f"got {args.max_time}")
    out = []
    for p in points:
        sc = p.scenario
        steps = int(round(sc.sim.duration / sc.sim.dt))
        est = estimate(sc, trials=sc.sim.trials, steps=steps, engine="batched")
        if est.bytes > max_memory:
            raise ConfigError(file, "<root>", f"point {_label(p.values)}: {est.text()}; over "
                                              f"--max-memory {fmt_bytes(max_memory)}")
        out.append(dataclasses.replace(p, estimate=est))
    total = sum(p.estimate.seconds for p in out)
    if total > max_time:
        raise ConfigError(file, "<root>", f"{len(out)} points, about {fmt_seconds(total)} in all; "
                                          f"over --max-time {fmt_seconds(max_time)} (fewer points "
                                          f"or trials, or raise it)")
    return out


def run_point(point: _Point, progress=None) -> dict:
    """One point's batched Monte Carlo run: the numbers ``companion sim --json`` prints."""
    from companion.sim.engine import simulate
    from companion.sim.metrics import summarize

    sc = point.scenario
    result = simulate(sc, trials=sc.sim.trials, seed=sc.sim.seed, algorithm=sc.algorithm,
                      progress=progress, engine="batched")
    summary = dict(summarize(sc, sc.algorithm, list(result.metrics), result.eps_m))
    problems = getattr(sc.control_params(sc.algorithm), "problems", lambda: [])()
    summary["warnings"] = [f"{sc.path}: avoidance: {w}" for w in problems] + list(sc.warnings)
    return summary


def run(args: argparse.Namespace) -> int:
    from companion.sim import cli as sim_cli

    started = time.monotonic()
    try:
        if args.plot:
            import matplotlib  # noqa: F401  (refuse now, not after the sweep)
        base, points = prepare(args)
    except ConfigError as err:
        print(err, file=sys.stderr)
        return EXIT_UNUSABLE
    except ImportError as exc:
        print(f"{args.plot}: cannot plot: {exc} (pip install 'swarm-companion[plot]')",
              file=sys.stderr)
        return EXIT_UNUSABLE

    show = not args.no_progress and (args.progress or sys.stderr.isatty())
    bar = sim_cli._ProgressBar(f"sweep {base.name}: {len(points)} points") if show else None
    total_s = sum(p.estimate.seconds for p in points) or 1.0
    done_s = 0.0
    summaries = []
    try:
        for p in points:
            def step(done: int, total: int, before=done_s, share=p.estimate.seconds) -> None:
                frac = (before + share * (done / total if total else 1.0)) / total_s
                bar(int(frac * 1_000_000), 1_000_000)

            try:
                summaries.append(run_point(p, step if bar is not None else None))
            except ConfigError as err:
                print(err, file=sys.stderr)
                return EXIT_UNUSABLE
            except MemoryError:
                print(f"{base.path}: <root>: out of memory at point {_label(p.values)} (lower "
                      f"agents.count, sim.trials or --max-memory)", file=sys.stderr)
                return EXIT_UNUSABLE
            done_s += p.estimate.seconds
    finally:
        if bar is not None:
            bar.close()

    keys = list(points[0].values)
    report = {
        "scenario": base.name,
        "file": base.path,
        "keys": keys,
        "points": [{"values": p.values, "summary": s} for p, s in zip(points, summaries)],
        "wall_time_s": round(time.monotonic() - started, 3),
        "estimate": {"wall_time_s": round(sum(p.estimate.seconds for p in points), 3),
                     "memory_bytes": max(p.estimate.bytes for p in points)},
    }
    if args.plot:
        report["plot"] = write_plot(report, args.plot)
    if args.json:
        print(json.dumps(sim_cli._jsonable(report)))
    else:
        print(format_table(report))
        if args.plot:
            print(f"  plot: {report['plot']}")
    return EXIT_OK


# ---------------------------------------------------------------------------------------------
# Output.


def _label(values: dict) -> str:
    return ", ".join(f"{k}={_value_text(v)}" for k, v in values.items())


def _value_text(v: Any) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


_COLUMNS = (  # header, how to show a summary
    ("located", lambda s: f"{s['located']}/{s['trials']}"),
    ("obstacle coll.", lambda s: f"{s['collisions']}"),
    ("agent coll.", lambda s: f"{s['agent_collisions']}"),
    ("median t locate [s]", lambda s: _num(s.get("median_time_to_locate_s"), 1)),
    ("max residual [m/s]", lambda s: _num(s.get("max_residual_speed_mps"), 3)),
    ("min agent sep [m]", lambda s: _num(s.get("min_agent_separation_m"), 3)),
)


def _num(v, digits: int) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:.{digits}f}"


def format_table(report: dict) -> str:
    """One row per point: its values, then located / collisions / time / speed / separation."""
    pts = report["points"]
    first = pts[0]["summary"]
    head = list(report["keys"]) + [h for h, _ in _COLUMNS]
    rows = [[_value_text(p["values"][k]) for k in report["keys"]] +
            [f(p["summary"]) for _, f in _COLUMNS] for p in pts]
    widths = [max(len(r[i]) for r in [head] + rows) for i in range(len(head))]
    lines = [f"{report['scenario']}: algorithm {first['algorithm']}, {len(pts)} point(s) of "
             f"{first['trials']} trial(s)",
             "  ".join(h.rjust(w) for h, w in zip(head, widths))]
    lines += ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in rows]
    lines.append(f"({report['wall_time_s']:.1f} s wall time)")
    return "\n".join(lines)


def write_plot(report: dict, path: str) -> str:
    """Located fraction against the one varied key (a line), or over the two (a heat map);
    points where any trial collided (obstacle or agent) are marked with a red cross."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from companion.sim import plots

    keys = report["keys"]
    pts = report["points"]

    def frac(s):
        return s["located"] / s["trials"]

    def collided(s):
        return s["collisions"] > 0 or s["agent_collisions"] > 0

    def axis(key):  # the key's values in grid order, and where they sit on the axis
        vals = list(dict.fromkeys(p["values"][key] for p in pts))
        numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals)
        return vals, (vals if numeric else list(range(len(vals)))), numeric

    fig = Figure(figsize=(7.5, 5.5), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    title = f"{report['scenario']}: located fraction, {pts[0]['summary']['trials']} trials a point"
    if len(keys) == 1:
        vals, xs, numeric = axis(keys[0])
        ys = [frac(p["summary"]) for p in pts]
        ax.plot(xs, ys, "o-", color="#1f77b4", label="located / trials")
        bad = [(x, y) for x, y, p in zip(xs, ys, pts) if collided(p["summary"])]
        if bad:
            ax.plot(*zip(*bad), "x", color="#d62728", markersize=12, mew=2.5,
                    label="a collision (obstacle or agent)")
        ax.set_xlabel(keys[0])
        ax.set_ylabel("located fraction")
        ax.set_ylim(-0.05, 1.05)
        if not numeric:
            ax.set_xticks(xs, [_value_text(v) for v in vals])
        ax.legend(loc="best")
    else:
        (vx, _, _), (vy, _, _) = axis(keys[0]), axis(keys[1])
        z = np.full((len(vy), len(vx)), np.nan)
        for p in pts:
            i, j = vy.index(p["values"][keys[1]]), vx.index(p["values"][keys[0]])
            z[i, j] = frac(p["summary"])
        im = ax.imshow(z, origin="lower", vmin=0.0, vmax=1.0, cmap="viridis", aspect="auto")
        fig.colorbar(im, ax=ax, label="located fraction")
        for p in pts:
            if collided(p["summary"]):
                ax.plot(vx.index(p["values"][keys[0]]), vy.index(p["values"][keys[1]]), "x",
                        color="#d62728", markersize=12, mew=2.5)
        ax.set_xticks(range(len(vx)), [_value_text(v) for v in vx])
        ax.set_yticks(range(len(vy)), [_value_text(v) for v in vy])
        ax.set_xlabel(keys[0])
        ax.set_ylabel(keys[1])
        title += " (red x: a collision)"
    ax.set_title(title)
    return plots.save(fig, path)
