#!/usr/bin/env python3
"""Fly every vehicle a square in offboard with velocity setpoints, then land (MAVSDK 4.x).

Start the stub first (or PX4 SITL: the same ports), then run this:

    sitl --vehicles 4 &
    .venv/bin/python scripts/fly-square.py --vehicles 4

Vehicle i is reached at udpin://127.0.0.1:BASE_PORT+i, as PX4 multi-vehicle SITL lays them out.
All vehicles fly at once. Prints, per vehicle, how long connect, arm and offboard start took.
"""

import argparse
import asyncio
import json
import time

from mavsdk.asyncio import Configuration, ComponentType, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

SIDE_M = 2.0             # square side [m]
SPEED_M_S = 0.5          # along each side [m/s]
TAKEOFF_ALT_M = 1.5      # MIS_TAKEOFF_ALT for this flight [m]
SETPOINT_PERIOD_S = 0.05  # 20 Hz, well inside PX4's COM_OF_LOSS_T (1 s)
SETTLE_S = 1.0           # zero velocity between legs [s]
CONNECT_TIMEOUT_S = 20.0
# (north, east) unit directions of the four legs, in the local NED frame
LEGS = ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))


async def first(stream, predicate, timeout_s):
    """The first item of a telemetry stream that satisfies predicate, or TimeoutError."""
    async def scan():
        async for item in stream:
            if predicate(item):
                return item
    try:
        return await asyncio.wait_for(scan(), timeout_s)
    finally:
        await stream.aclose()


async def hold_velocity(offboard, north, east, seconds):
    """Stream one velocity setpoint for `seconds` (MAVSDK also re-sends, but we own the rate)."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        await offboard.set_velocity_ned(VelocityNedYaw(north, east, 0.0, 0.0))
        await asyncio.sleep(SETPOINT_PERIOD_S)


async def fly_square(port, side_m=SIDE_M, speed_m_s=SPEED_M_S):
    config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    timings = {"port": port}
    async with Mavsdk(config) as mavsdk:
        t0 = time.monotonic()
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        drone = await mavsdk.first_autopilot(timeout_s=CONNECT_TIMEOUT_S)
        if drone is None:
            raise RuntimeError(f"no autopilot on udpin://127.0.0.1:{port} within {CONNECT_TIMEOUT_S} s")
        timings["connect_s"] = time.monotonic() - t0
        action, offboard, telemetry = ActionAsync(drone), OffboardAsync(drone), TelemetryAsync(drone)

        await first(telemetry.subscribe_health(), lambda h: h.is_local_position_ok, 30)
        await action.set_takeoff_altitude(TAKEOFF_ALT_M)
        t0 = time.monotonic()
        await action.arm()
        timings["arm_s"] = time.monotonic() - t0
        await action.takeoff()
        await first(telemetry.subscribe_position_velocity_ned(),
                    lambda pv: -pv.position.down_m > TAKEOFF_ALT_M - 0.15, 30)

        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))   # a setpoint before start
        t0 = time.monotonic()
        await offboard.start()
        timings["offboard_start_s"] = time.monotonic() - t0

        leg_s = side_m / speed_m_s
        for north, east in LEGS:
            await hold_velocity(offboard, north * speed_m_s, east * speed_m_s, leg_s)
            await hold_velocity(offboard, 0.0, 0.0, SETTLE_S)
        end = (await telemetry.position_velocity_ned()).position
        timings["end_ned_m"] = [round(end.north_m, 3), round(end.east_m, 3), round(end.down_m, 3)]

        await offboard.stop()
        await action.land()
        await first(telemetry.subscribe_in_air(), lambda in_air: not in_air, 60)
        await first(telemetry.subscribe_armed(), lambda armed: not armed, 30)
        return timings


async def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, default=1)
    parser.add_argument("--base-port", type=int, default=14540)
    parser.add_argument("--side", type=float, default=SIDE_M, help="square side [m]")
    parser.add_argument("--speed", type=float, default=SPEED_M_S, help="speed along a side [m/s]")
    args = parser.parse_args()
    ports = [args.base_port + i for i in range(args.vehicles)]
    results = await asyncio.gather(*(fly_square(p, args.side, args.speed) for p in ports))
    for r in results:
        print(json.dumps(r))


if __name__ == "__main__":
    asyncio.run(main())
