"""Benchmark 2: batched Monte Carlo simulation (filled in when the sim engine lands)."""

from __future__ import annotations

from companion.bench.results import BenchmarkResult, NotReady, Target

TARGETS = [
    Target("batched sim, test 1 (6 agents, 60 s, dt 0.02): trials/s", "batched_sim.trials_per_s",
           "median", ">=", 100.0, "trials/s"),
]


def run(ctx) -> BenchmarkResult:
    from companion.sim.engine import simulate  # noqa: F401

    raise NotReady("benchmark not written yet")
