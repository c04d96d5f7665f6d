"""One real agent (``companion run``) flies one real PX4 v1.16 SITL vehicle (SIH quadrotor):
connect, locate the EKF origin, arm, take off, fly offboard, land on SIGTERM.

What PX4 does is read on its GCS link by an independent MAVLink client (the probe), not taken
from the agent's word: the horizontal velocity the law commands is flown, the altitude above
home is held while it is, no failsafe misfires, and SIGTERM ends in a landing and disarm.
"""

from __future__ import annotations

import os
import signal
import statistics
import subprocess
import sys
import threading
import time

import pytest

from tests.px4.px4_sitl import GcsProbe, start_agent

pytestmark = [pytest.mark.px4, pytest.mark.slow]

ALTITUDE_M = 1.5
OFFBOARD_S = 12.0        # of the law's flight: from (0, 0) towards (3, 0) at 0.5 m/s


def test_one_agent_flies_px4_through_offboard_and_lands_on_sigterm(px4, tmp_path):
    probe = GcsProbe(px4.gcs_port)
    agent, out = start_agent(px4, tmp_path, ALTITUDE_M)
    try:
        out.wait_for("autopilot connected", 90)
        out.wait_for("armed", 30)
        line = out.wait_for("at altitude", 60)
        assert "above home" in line
        out.wait_for("offboard: flying the control law", 20)
        t_offboard = time.monotonic()
        time.sleep(OFFBOARD_S)
        t_end = time.monotonic()

        flown = probe.between(t_offboard + 2.0, t_end)     # 2 s: PX4 settles onto the mixed setpoint
        assert len(flown) > 50, f"the probe saw {len(flown)} positions in offboard"
        whole = probe.between(t_offboard, t_end)
        moved_north = whole[-1][1] - whole[0][1]
        # PX4's own silences as the probe saw them (a starved PX4 is silent to the agent too)
        px4_gap = max(b[0] - a[0] for a, b in zip(flown, flown[1:]))
        # the law flies world +x (north) from about (0, 0) towards (3, 0), at most 0.5 m/s and
        # slowing on the way in (the formation centre term); PX4 flies ~0.8 of a setpoint
        assert moved_north > 2.0, f"PX4 moved {moved_north:.2f} m north in offboard:\n{out.text()}"
        rel = [s[3] for s in flown]
        # PX4's height estimate (GPS height) wanders by a few decimetres; vz = 0 alone lost ~0.9 m in 12 s
        assert abs(statistics.median(rel) - ALTITUDE_M) < 0.4, f"median height above home {statistics.median(rel):.2f} m"
        assert min(rel) > ALTITUDE_M - 0.6 and max(rel) < ALTITUDE_M + 0.6, \
            f"height above home in offboard {min(rel):.2f}..{max(rel):.2f} m"

        os.killpg(agent.pid, signal.SIGTERM)
        out.wait_for("landed and disarmed", 60)
        assert agent.wait(30) == 0
        deadline = time.monotonic() + 10
        while probe.armed and time.monotonic() < deadline:
            time.sleep(0.2)
        assert probe.armed is False, "PX4 still armed after the agent landed"
        text = out.text()
        # (a short stall that the watchdog bridges with a zero and the loop resumes from is the
        # watchdog at work on a loaded machine, not a misfire)
        for misfire in ("autopilot link lost", "pose stale", "failsafe: STOP", "failsafe: LAND"):
            assert misfire not in text, f"false failsafe ({misfire}):\n{text}"
        print("\n" + "\n".join(l for l in text.splitlines() if "companion." in l))
        print(f"\nPX4 instance {px4.instance}: moved {moved_north:.2f} m north in {t_end - t_offboard:.1f} s; "
              f"height above home {min(rel):.2f}..{max(rel):.2f} m (median {statistics.median(rel):.2f}); "
              f"longest PX4 silence on the GCS link {px4_gap:.3f} s; local down median {statistics.median(s[4] for s in flown):.2f} m")
    finally:
        probe.close()
        if agent.poll() is None:
            os.killpg(agent.pid, signal.SIGKILL)
            agent.wait(10)
