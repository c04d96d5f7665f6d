"""The launcher's landing of a dead agent's vehicle (companion.swarm.orphan), off the flight:
its reading of the agent's link and of PX4's modes, and its bounded failures. The landing of
a real stub vehicle is flown in test_swarm_cli.py (an agent SIGKILLed in flight)."""

from __future__ import annotations

import socket
import time

import pytest

from companion.swarm.orphan import NOT_LANDED, is_px4_land, land_vehicle, link_address


def test_the_agents_own_autopilot_urls_are_understood():
    assert link_address("udpin://127.0.0.1:24540") == ("udpin", "127.0.0.1", 24540)
    assert link_address("udpout://127.0.0.1:14590") == ("udpout", "127.0.0.1", 14590)
    for bad in ("serial:///dev/ttyAMA0:921600", "udpin://127.0.0.1", "tcp://1.2.3.4:5760"):
        with pytest.raises(ValueError, match="udpin://HOST:PORT"):
            link_address(bad)


def test_px4_auto_land_is_told_from_the_custom_mode():
    # px4_custom_mode.h: main mode in bits 16-23, sub mode in bits 24-31; AUTO = 4, LAND = 6
    assert is_px4_land((4 << 16) | (6 << 24))
    assert not is_px4_land((4 << 16) | (3 << 24))   # AUTO.LOITER
    assert not is_px4_land(6 << 16)                  # OFFBOARD
    assert not is_px4_land((3 << 16) | (6 << 24))    # POSCTL with a stray sub mode


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_link_nobody_talks_on_ends_in_a_bounded_time_and_says_why():
    port = _free_udp_port()
    t0 = time.monotonic()
    out = land_vehicle(f"udpin://127.0.0.1:{port}", 7, heartbeat_wait_s=0.3)
    assert time.monotonic() - t0 < 1.5
    assert out.outcome == NOT_LANDED and not out.down
    assert "no heartbeat from system 7" in out.detail


def test_a_link_still_held_by_a_live_process_is_not_taken():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
        held.bind(("127.0.0.1", 0))
        port = held.getsockname()[1]
        out = land_vehicle(f"udpin://127.0.0.1:{port}", 1, heartbeat_wait_s=0.3)
    assert out.outcome == NOT_LANDED and "cannot open" in out.detail
