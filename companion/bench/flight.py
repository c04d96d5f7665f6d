"""Benchmarks 3-5: a virtual swarm in SITL (filled in when the agent and launcher land)."""

from __future__ import annotations

from companion.bench.results import BenchmarkResult, NotReady


def run(ctx) -> BenchmarkResult:
    import companion.app  # noqa: F401

    raise NotReady("benchmark not written yet")
