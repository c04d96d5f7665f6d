"""The flight edge (MavsdkFlight) against the SITL stub: the world offset from the EKF origin,
the takeoff judged above home, and the mixed setpoint (xy velocity, z target) flown as PX4
flies it: horizontally at the velocity, vertically to the target."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from companion.flight.mavsdk_link import MavsdkFlight
from companion.geo import LatLon, reproject
from tests.sitl.sitl_procs import free_udp_block, run_sitl

pytestmark = pytest.mark.slow

STUB_ORIGIN = LatLon(47.397742, 8.545594)   # sitl.telemetry.GeoRef


async def _fly(port: int, world_origin: LatLon) -> dict:
    f = MavsdkFlight(f"udpin://127.0.0.1:{port}", 1, world_origin=world_origin)
    got: dict = {}
    try:
        await f.connect(20)
        got["start"] = (await f.wait_for_position(10)).copy()
        got["offset"] = f.world_offset.copy()
        await f.arm()
        await f.takeoff(1.0, 20)
        got["takeoff_rel"] = f.telemetry.relative_alt_m
        await f.start_offboard()
        got["target"] = f.down_target_m
        got["home_down"] = f.telemetry.home_down_m
        # fly north at 0.5 m/s; after 1 s, fly 0.5 m higher: xy must keep its velocity
        t0 = time.monotonic()
        p0 = f.telemetry.position.copy()
        while time.monotonic() - t0 < 4.0:
            if time.monotonic() - t0 > 1.0:
                f.altitude_m = 1.5
            f.set_velocity_world([0.5, 0.0])
            await asyncio.sleep(0.05)
        got["moved"] = f.telemetry.position - p0
        got["rel_end"] = f.telemetry.relative_alt_m
        await f.land(20)
    finally:
        await f.close()
    return got


def test_mixed_setpoint_flies_xy_velocity_and_holds_the_z_target():
    base = free_udp_block(1)
    with run_sitl("--vehicles", "1", "--base-port", str(base), "--param", "MPC_TKO_SPEED=3",
                  "--param", "MPC_LAND_SPEED=2"):
        got = asyncio.run(_fly(base, STUB_ORIGIN))
    # the stub's EKF origin is its georeference: with that world origin the offset is zero
    assert got["offset"] == pytest.approx([0.0, 0.0, 0.0], abs=1e-3)
    assert got["takeoff_rel"] >= 0.9
    # home is on the floor under the vehicle (local down 0 in the stub)
    assert got["home_down"] == pytest.approx(0.0, abs=0.05)
    assert got["target"] == pytest.approx(-1.0, abs=0.05)
    assert got["moved"][0] == pytest.approx(2.0, abs=0.35)      # 0.5 m/s for 4 s, less the lag
    assert abs(got["moved"][1]) < 0.1
    assert got["rel_end"] == pytest.approx(1.5, abs=0.1)         # the raised target, reached


async def _locate(port: int, world_origin: LatLon) -> np.ndarray:
    f = MavsdkFlight(f"udpin://127.0.0.1:{port}", 1, world_origin=world_origin)
    try:
        await f.connect(20)
        return (await f.wait_for_position(10)).copy()
    finally:
        await f.close()


def test_a_world_origin_elsewhere_shifts_every_position():
    """The world origin 10 m south and 4 m east of the vehicle's EKF origin: the vehicle's
    local (0, 0) is at world x = +10 (north), y = +4 (west)."""
    base = free_udp_block(1)
    with run_sitl("--vehicles", "1", "--base-port", str(base)):
        here = asyncio.run(_locate(base, STUB_ORIGIN))
        shifted = asyncio.run(_locate(base, reproject(STUB_ORIGIN, -10.0, 4.0)))
    assert shifted[:2] - here[:2] == pytest.approx([10.0, 4.0], abs=0.01)
