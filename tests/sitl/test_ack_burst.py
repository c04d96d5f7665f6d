"""Every command is acknowledged at scale: a burst to 32 vehicles of one stub, beside a CPU hog,
gets all its COMMAND_ACKs back in time; and the pieces that keep it so (commands read before
telemetry, vehicles' streams spread over the tick) do what they say."""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager

import pytest
from pymavlink.dialects.v20 import common as M

from sitl.ackburst import _ack_of, command_burst
from sitl.layout import row_layout
from sitl.telemetry import PHASE_SPREAD_S, TelemetryScheduler, vehicle_phase
from sitl.world import World, WorldOptions

ACK_DEADLINE_S = 3.0   # generous: holds at load average 8 on two cores


@contextmanager
def cpu_hog(seconds: int = 30):
    """One bounded busy loop in its own process group, ended by its group id."""
    proc = subprocess.Popen(["timeout", str(seconds), sys.executable, "-c", "while True: pass"],
                            start_new_session=True)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(5)


@pytest.mark.slow
def test_command_burst_to_32_vehicles_beside_a_hog_is_fully_acknowledged(sitl_factory):
    with sitl_factory(32, "--gcs-port", "0") as s, cpu_hog():
        t0 = time.monotonic()
        r = command_burst(s.port(0), 32, rounds=2, per_round=2, gap_s=0.3, deadline_s=ACK_DEADLINE_S)
        took = time.monotonic() - t0
    assert r.sent == 128
    assert r.client_socket_drops == 0, "the measuring side lost datagrams: the count says nothing"
    assert r.missing == [], f"unacknowledged (vehicle, n): {r.missing[:10]}"
    assert r.acked == r.sent
    assert max(r.latencies_s) < ACK_DEADLINE_S
    assert took < 15.0


def test_ack_header_decoding_matches_pymavlink():
    mav = M.MAVLink(None, srcSystem=7, srcComponent=1)
    buf = M.MAVLink_command_ack_message(M.MAV_CMD_REQUEST_MESSAGE, M.MAV_RESULT_DENIED, 0, 0, 245, 190).pack(mav)
    assert _ack_of(bytes(buf)) == (7, M.MAV_CMD_REQUEST_MESSAGE, M.MAV_RESULT_DENIED)
    hb = M.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3).pack(mav)
    assert _ack_of(bytes(hb)) is None


def test_vehicle_phases_are_spread_and_the_first_vehicle_unshifted():
    phases = [vehicle_phase(i) for i in range(32)]
    assert phases[0] == 0.0
    assert all(0.0 <= p < 1.0 for p in phases)
    gaps = sorted(phases)
    widest = max(b - a for a, b in zip(gaps, gaps[1:] + [gaps[0] + 1.0]))
    assert widest < 3.0 / 32    # no cluster: consecutive indices fill [0, 1) nearly evenly


def test_a_phase_shifts_first_samples_by_at_most_the_spread():
    now = 100.0
    late = TelemetryScheduler(now, phase=0.5)
    on_time = TelemetryScheduler(now)
    hb, gpi = M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    assert on_time._due[hb] == now and on_time._due[gpi] == now
    assert late._due[hb] == pytest.approx(now + 0.5 * PHASE_SPREAD_S)       # 1 Hz: capped
    assert late._due[gpi] == pytest.approx(now + 0.5 * 0.02)                # 50 Hz: half its interval
    with pytest.raises(ValueError, match="phase"):
        TelemetryScheduler(now, phase=1.0)


def test_drain_handles_every_waiting_command_before_the_wake_up():
    async def scenario():
        layout = row_layout(1)
        world = World(layout, WorldOptions(base_port=9, gcs_port=None))
        await world.start()
        try:
            ep = world.endpoints[0]
            port = ep.sock.getsockname()[1]
            client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            mav = M.MAVLink(None, srcSystem=245, srcComponent=190)
            for k in range(5):
                msg = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, k,
                                                     M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
                client.sendto(msg.pack(mav), ("127.0.0.1", port))
            time.sleep(0.05)          # the loop does not run: only drain() can read them
            handled = ep.drain()
            client.close()
            return handled, world.vehicles[0].stats["commands"], world.vehicles[0].stats["acks"]
        finally:
            await world.stop()
    handled, commands, acks = asyncio.run(scenario())
    assert (handled, commands, acks) == (5, 5, 5)
