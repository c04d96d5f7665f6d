"""Benchmark 5b: state message size and mesh traffic (filled in when the mesh lands)."""

from __future__ import annotations

from companion.bench.results import BenchmarkResult, NotReady


def run(ctx) -> BenchmarkResult:
    from companion.mesh import StateMessage  # noqa: F401

    raise NotReady("benchmark not written yet")
