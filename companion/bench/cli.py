"""`companion bench`: run the benchmark suite and write one JSON file of results.

    companion bench [--quick] [--only NAME ...] [--output bench/results.json] [--readme README.md]

`--quick` is a smoke run (seconds; the numbers are not representative). `--readme` rewrites
the block between `<!-- bench:start -->` and `<!-- bench:end -->` with the results table;
`scripts/bench` passes it. A benchmark whose piece cannot run yet is reported as skipped with
the reason, never with an invented number. Exit code: 0 when the suite ran (targets met or
not: these are benchmarks, not tests), 1 when a benchmark raised an error, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import importlib
import json
import shlex
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from companion.bench.machine import load_average, machine_facts
from companion.bench.readme import render_table, rewrite_readme
from companion.bench.results import BenchmarkResult, NotReady

REPO = Path(__file__).resolve().parents[2]

# name -> module with run(ctx: BenchContext) -> BenchmarkResult, in the order they run
BENCHMARKS: dict[str, str] = {
    "control_tick": "companion.bench.control_tick",
    "batched_sim": "companion.bench.batched_sim",
    "mesh_traffic": "companion.bench.mesh_traffic",
    "flight": "companion.bench.flight",
}


@dataclass(frozen=True)
class BenchContext:
    quick: bool
    repo: Path
    profile: bool  # take cProfile / py-spy profiles where a target is missed
    log: "callable"
    scale: bool = True  # flight: also fly the larger swarms of the scale sweep

    def say(self, text: str) -> None:
        self.log(text)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true",
                        help="smoke run in seconds (for CI); numbers not representative")
    parser.add_argument("--only", nargs="+", choices=sorted(BENCHMARKS), metavar="NAME",
                        help=f"run only these benchmarks ({', '.join(BENCHMARKS)})")
    parser.add_argument("--output", type=Path, default=REPO / "bench" / "results.json",
                        help="results JSON to write (default: bench/results.json)")
    parser.add_argument("--readme", type=Path, default=None,
                        help="README whose bench block to rewrite with the table (scripts/bench)")
    parser.add_argument("--no-profile", action="store_true",
                        help="skip the profiles taken where a target is missed")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    parser.add_argument("--no-scale", action="store_true",
                        help="flight: only the main six-agent flights, not the larger swarms of the scale sweep")


def run_benchmark(name: str, ctx: BenchContext) -> BenchmarkResult:
    t0 = time.perf_counter()
    load_before = load_average()
    module = importlib.import_module(BENCHMARKS[name])  # our own module: failing here is a bug
    targets = list(getattr(module, "TARGETS", []))
    try:
        result = module.run(ctx)
    except ImportError as exc:  # the piece it measures has not landed (or lacks a name)
        result = BenchmarkResult(name, "skipped", f"cannot import what it measures: {exc}",
                                 targets=targets)
    except NotReady as exc:  # the piece is there but cannot be measured yet
        result = BenchmarkResult(name, "skipped", str(exc), targets=targets)
    except Exception as exc:  # noqa: BLE001 - a broken benchmark must not hide the others
        tb = traceback.format_exc().strip().splitlines()
        result = BenchmarkResult(name, "error", f"{type(exc).__name__}: {exc}", notes=tb[-8:],
                                 targets=targets)
    result.duration_s = time.perf_counter() - t0
    # the machine is shared: say how busy it was, so a reader can judge the numbers
    result.facts["load_average_before"] = load_before
    result.facts["load_average_after"] = load_average()
    return result


def run(args: argparse.Namespace) -> int:
    log = (lambda text: None) if args.quiet else (lambda text: print(text, file=sys.stderr, flush=True))
    ctx = BenchContext(quick=args.quick, repo=REPO, profile=not args.no_profile, log=log,
                       scale=not args.no_scale)
    names = args.only or list(BENCHMARKS)
    command = "companion bench " + " ".join(shlex.quote(a) for a in sys.argv[2:]) if sys.argv[1:2] == ["bench"] \
        else "companion bench" + (" --quick" if args.quick else "")
    started = time.perf_counter()
    results: dict = {
        "schema": 1,
        "command": command.strip(),
        "quick": bool(args.quick),
        "machine": machine_facts(REPO),
        "benchmarks": {},
    }
    status = 0
    for name in names:
        log(f"[bench] {name} ...")
        result = run_benchmark(name, ctx)
        results["benchmarks"][name] = result.to_json()
        log(f"[bench] {name}: {result.status} in {result.duration_s:.1f} s"
            + (f" ({result.reason})" if result.reason else ""))
        for outcome in result.outcomes():
            log(f"    {outcome.label}: {outcome.verdict}")
        if result.status == "error":
            status = 1
    results["duration_s"] = round(time.perf_counter() - started, 2)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(results, indent=2, allow_nan=False) + "\n")
    log(f"[bench] wrote {args.output}")
    table = render_table(results)
    if args.readme is not None:
        if rewrite_readme(args.readme, table):
            log(f"[bench] rewrote the benchmark table in {args.readme}")
        else:
            print(f"{args.readme}: no <!-- bench:start --> / <!-- bench:end --> block; left untouched",
                  file=sys.stderr)
    if not args.quiet:
        print(table)
    return status
