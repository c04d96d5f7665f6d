"""Timing and profiling helpers shared by the benchmarks.

`perf_counter_ns` around each call; garbage collection is left on (flight runs with it on).
Profiles are cProfile's top entries by cumulative and by own time, as plain text lines that go
into the JSON and the report, so that whoever owns the slow piece sees where the time goes.
"""

from __future__ import annotations

import cProfile
import io
import pstats
import time
from typing import Callable


def time_each(fn: Callable[[], object], repeats: int, warmup: int = 0) -> list[float]:
    """Wall time of each of `repeats` calls of fn, in microseconds (after `warmup` calls)."""
    for _ in range(warmup):
        fn()
    out = []
    clock = time.perf_counter_ns
    for _ in range(repeats):
        t0 = clock()
        fn()
        out.append((clock() - t0) / 1000.0)
    return out


def time_once(fn: Callable[[], object]) -> tuple[float, object]:
    """(seconds, result) of one call."""
    t0 = time.perf_counter()
    result = fn()
    return time.perf_counter() - t0, result


def profile_top(fn: Callable[[], object], top: int = 12) -> list[str]:
    """Run fn under cProfile; return the top entries by own time and by cumulative time."""
    prof = cProfile.Profile()
    prof.enable()
    try:
        fn()
    finally:
        prof.disable()
    lines: list[str] = []
    for order, title in (("tottime", "by own time"), ("cumulative", "by cumulative time")):
        buf = io.StringIO()
        stats = pstats.Stats(prof, stream=buf).strip_dirs().sort_stats(order)
        stats.print_stats(top)
        body = [ln.rstrip() for ln in buf.getvalue().splitlines()]
        # keep the header line of the table and its rows, drop pstats' preamble
        start = next((i for i, ln in enumerate(body) if ln.lstrip().startswith("ncalls")), 0)
        total = next((ln.strip() for ln in body if "function calls" in ln), "")
        lines.append(f"-- cProfile {title}: {total}")
        lines.extend(ln for ln in body[start:] if ln.strip())
    return lines
