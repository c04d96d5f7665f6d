"""Fixtures for the SITL stub tests (helpers in sitl_procs.py)."""

import pytest

from sitl_procs import free_udp_block, run_sitl


@pytest.fixture
def sitl_factory():
    """``with sitl_factory(n, *extra_args) as s:`` -> SitlProcess on a free block of ports."""
    def make(n: int, *extra: str):
        base = free_udp_block(n)
        return run_sitl("--vehicles", str(n), "--base-port", str(base), *extra)
    return make
