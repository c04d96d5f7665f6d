"""The real MAVSDK (4.x native binding) flies several stub vehicles at once, as it flies PX4."""

import asyncio
import time

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from companion import frames

pytestmark = pytest.mark.slow

SIDE_M = 1.0
SPEED = 1.0
ALT_M = 1.0


async def first(stream, pred, timeout_s):
    async def scan():
        async for item in stream:
            if pred(item):
                return item
    try:
        return await asyncio.wait_for(scan(), timeout_s)
    finally:
        await stream.aclose()


async def hold(offboard, n, e, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        await offboard.set_velocity_ned(VelocityNedYaw(n, e, 0.0, 0.0))
        await asyncio.sleep(0.05)


async def fly_square(port, start_world):
    cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(cfg) as mav:
        await mav.add_any_connection(f"udpin://127.0.0.1:{port}")
        drone = await mav.first_autopilot(timeout_s=10)
        assert drone is not None, f"no autopilot on {port}"
        act, off, tel, par = ActionAsync(drone), OffboardAsync(drone), TelemetryAsync(drone), ParamAsync(drone)
        await first(tel.subscribe_health(), lambda h: h.is_local_position_ok and h.is_armable, 10)
        # shared world-aligned NED frame: the position is the world start, through companion.frames
        pv = await first(tel.subscribe_position_velocity_ned(), lambda pv: True, 5)
        p = frames.ned_to_world([pv.position.north_m, pv.position.east_m, pv.position.down_m])
        assert p == pytest.approx(start_world, abs=1e-3)
        assert await par.get_param_float("COM_OF_LOSS_T") == pytest.approx(1.0)
        await act.set_takeoff_altitude(ALT_M)                     # PARAM_SET MIS_TAKEOFF_ALT
        assert await par.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(ALT_M)
        await act.arm()
        assert await first(tel.subscribe_armed(), lambda a: a, 5)
        await act.takeoff()
        assert await first(tel.subscribe_in_air(), lambda a: a, 10)
        await first(tel.subscribe_position_velocity_ned(), lambda pv: -pv.position.down_m > ALT_M - 0.15, 15)
        await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await off.start()
        mode = await first(tel.subscribe_flight_mode(), lambda m: m.name == "OFFBOARD", 5)
        assert mode is not None
        corners = []
        for n, e in ((1, 0), (0, 1), (-1, 0), (0, -1)):
            await hold(off, n * SPEED, e * SPEED, SIDE_M / SPEED)
            await hold(off, 0.0, 0.0, 0.6)
            pv = await tel.position_velocity_ned()
            corners.append((pv.position.north_m, pv.position.east_m))
        await off.stop()
        assert await first(tel.subscribe_flight_mode(), lambda m: m.name == "HOLD", 5)
        await act.land()
        assert await first(tel.subscribe_in_air(), lambda a: not a, 20) is False
        assert await first(tel.subscribe_armed(), lambda a: not a, 10) is False   # auto-disarm
        return corners


def test_mavsdk_flies_a_square_on_three_vehicles_at_once(sitl_factory):
    with sitl_factory(3) as s:
        starts = [v["start"] for v in s.ready["vehicles"]]

        async def all_of_them():
            return await asyncio.gather(*(fly_square(s.port(i), starts[i]) for i in range(3)))

        results = asyncio.run(asyncio.wait_for(all_of_them(), 80))
    for start, corners in zip(starts, results):
        n0, e0 = start[0], -start[1]
        want = [(n0 + 1, e0), (n0 + 1, e0 + 1), (n0, e0 + 1), (n0, e0)]
        for (n, e), (wn, we) in zip(corners, want):
            assert (n, e) == pytest.approx((wn, we), abs=0.35)   # slack: a stalled test loop overshoots


async def vision_only_flow(port):
    from mavsdk.asyncio.plugins.action import ActionError
    from mavsdk.asyncio.plugins.mocap import (AngleBody, Covariance, MocapAsync, PositionBody,
                                              VisionPositionEstimate)

    cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(cfg) as mav:
        await mav.add_any_connection(f"udpin://127.0.0.1:{port}")
        drone = await mav.first_autopilot(timeout_s=10)
        act, tel, mocap = ActionAsync(drone), TelemetryAsync(drone), MocapAsync(drone)
        # no vision yet: no local position, and PX4 refuses to arm
        health = await first(tel.subscribe_health(), lambda h: True, 5)
        assert not health.is_local_position_ok
        with pytest.raises(ActionError):
            await act.arm()
        # the mocap says (north 0.4, east -0.2) in the world-aligned FRD frame: the estimate follows it
        async def feed(seconds):
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                await mocap.set_vision_position_estimate(VisionPositionEstimate(
                    0, PositionBody(0.4, -0.2, 0.0), AngleBody(0.0, 0.0, 0.0), Covariance([float("nan")])))
                await asyncio.sleep(0.02)
        feeder = asyncio.create_task(feed(4.0))
        try:
            assert await first(tel.subscribe_health(), lambda h: h.is_local_position_ok, 5)
            pv = await first(tel.subscribe_position_velocity_ned(), lambda pv: True, 5)
            assert (pv.position.north_m, pv.position.east_m) == pytest.approx((0.4, -0.2), abs=1e-3)
            await act.arm()
            assert await first(tel.subscribe_armed(), lambda a: a, 5)
            await act.disarm()
        finally:
            feeder.cancel()


def test_vision_only_vehicle_needs_mocap_from_mavsdk_before_it_arms(sitl_factory):
    with sitl_factory(1, "--position-source", "vision") as s:
        asyncio.run(asyncio.wait_for(vision_only_flow(s.port(0)), 40))
