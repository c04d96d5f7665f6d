"""Real PX4 SITL for tests: the folder from COMPANION_PX4_DIR.

Unset: every PX4 test skips with one line. In CI (env CI set) a missing folder fails them:
CI is where the real autopilot must be flown. Instance numbers come from a range (the
COMPANION_PX4_INSTANCES env var, "FIRST-LAST", default 10-19), each probed by PX4's own lock.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.px4.px4_sitl import Px4Sitl, free_instance

DEFAULT_INSTANCES = "10-19"


def px4_dir() -> Path:
    value = os.environ.get("COMPANION_PX4_DIR")
    if not value:
        if os.environ.get("CI"):
            pytest.fail("COMPANION_PX4_DIR is not set: CI must fly the real PX4 SITL")
        pytest.skip("COMPANION_PX4_DIR not set: no PX4 SITL to fly")
    d = Path(value)
    if not (d / "bin" / "px4").is_file() or not (d / "etc").is_dir():
        pytest.fail(f"COMPANION_PX4_DIR={value}: no PX4 SITL build there (needs bin/px4 and etc/)")
    return d


def instance_range() -> range:
    text = os.environ.get("COMPANION_PX4_INSTANCES", DEFAULT_INSTANCES)
    try:
        first, last = (int(x) for x in text.split("-"))
    except ValueError:
        pytest.fail(f"COMPANION_PX4_INSTANCES={text!r}: give FIRST-LAST, e.g. 10-19")
    return range(first, last + 1)


@pytest.fixture
def px4(tmp_path):
    """One started PX4 SIH instance, ready for takeoff; ended by its process group after the test."""
    sitl = Px4Sitl(px4_dir(), free_instance(instance_range()), tmp_path / "px4")
    sitl.start()
    try:
        sitl.wait_ready(90)
        yield sitl
    finally:
        sitl.stop()
