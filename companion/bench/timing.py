"""Timing and profiling helpers shared by the benchmarks.

Every timing is taken twice: wall time and CPU time. The machines we run on are shared (other
people's test suites run beside the benchmark); CPU time is what the work itself costs, wall
time what a user waits. Targets are judged on CPU time; the table shows both.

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


def time_each(fn: Callable[[], object], repeats: int, warmup: int = 0) -> tuple[list[float], list[float]]:
    """(wall, cpu) time of each of `repeats` calls of fn, in microseconds, after `warmup` calls.

    cpu is this thread's CPU time (CLOCK_THREAD_CPUTIME_ID): on a shared machine it leaves out
    the time the thread waited for a core, which wall time includes."""
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    clock, tclock = time.perf_counter_ns, time.thread_time_ns
    for _ in range(repeats):
        c0 = tclock()
        t0 = clock()
        fn()
        t1 = clock()
        c1 = tclock()
        wall.append((t1 - t0) / 1000.0)
        cpu.append((c1 - c0) / 1000.0)
    return wall, cpu


class Stopwatch:
    """Wall and process CPU seconds of a block: `with Stopwatch() as sw: ...; sw.wall, sw.cpu`."""

    def __enter__(self) -> "Stopwatch":
        self._w, self._c = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc) -> None:
        self.wall = time.perf_counter() - self._w
        self.cpu = time.process_time() - self._c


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
