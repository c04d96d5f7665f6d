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

from tests.agent.sitl_harness import SOLO_SCENARIO, Output
from tests.px4.px4_sitl import SIH_HOME

pytestmark = [pytest.mark.px4, pytest.mark.slow]

ALTITUDE_M = 1.5
OFFBOARD_S = 12.0        # of the law's flight: from (0, 0) towards (3, 0) at 0.5 m/s


class GcsProbe:
    """PX4's GCS link (UDP 18570 + N): PX4 sends to whoever spoke to it; we send heartbeats.
    Keeps (time, north, east, relative altitude) samples and the landed and armed states."""

    def __init__(self, port: int) -> None:
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=245,
                                               source_component=190)
        self.samples: list[tuple[float, float, float, float]] = []
        self.ned = None
        self.landed_state = None
        self.armed = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from pymavlink import mavutil

        last_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now - last_hb > 0.5:
                self.conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                last_hb = now
            msg = self.conn.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "LOCAL_POSITION_NED":
                self.ned = (msg.x, msg.y, msg.z)
            elif kind == "GLOBAL_POSITION_INT" and self.ned is not None:
                self.samples.append((time.monotonic(), self.ned[0], self.ned[1], msg.relative_alt / 1000.0,
                                     self.ned[2]))
            elif kind == "EXTENDED_SYS_STATE":
                self.landed_state = msg.landed_state
            elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                self.armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def between(self, t0: float, t1: float):
        return [s for s in self.samples if t0 <= s[0] <= t1]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.conn.close()


def _free_port() -> int:
    from companion.swarm.ports import PortAllocator

    alloc = PortAllocator()
    port = alloc.one()
    alloc.release()
    return port


def test_one_agent_flies_px4_through_offboard_and_lands_on_sigterm(px4, tmp_path):
    (tmp_path / "solo.yaml").write_text(SOLO_SCENARIO)
    zenoh = _free_port()
    config = tmp_path / "drone.yaml"
    config.write_text(f"""
agent: {{id: 1, name: px4solo, slot: 0}}
swarm: {{name: px4solo{zenoh}, members: [1]}}
scenario: solo.yaml
autopilot: {{url: "{px4.api_url}", system_id: {px4.system_id}}}
pose: {{source: autopilot, origin: {{lat_deg: {SIH_HOME[0]}, lon_deg: {SIH_HOME[1]}}}}}
mesh: {{listen: ["tcp/127.0.0.1:{zenoh}"]}}
flight: {{altitude_m: {ALTITUDE_M}}}
failsafe: {{on_sigterm: land, hold_when_alone: false}}
start: {{wait_for_command: false, barrier_timeout_s: 10, connect_timeout_s: 60, takeoff_timeout_s: 40}}
""")
    probe = GcsProbe(px4.gcs_port)
    agent = subprocess.Popen([sys.executable, "-m", "companion", "run", "--config", str(config)], cwd=tmp_path,
                             env=dict(os.environ, PYTHONUNBUFFERED="1"), stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True, start_new_session=True)
    out = Output(agent.stdout)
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
