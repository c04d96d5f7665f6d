"""One real PX4 SITL instance (SIH quadrotor) for a test: a free instance number, its own
working directory, its own process group, ended by its id.

Everything PX4-specific (the build's layout, which instance numbers are free, the ports of
instance N, the command links a flattened copy lacks, the environment that places its home) is
the launcher's, ``companion.swarm.px4``: the tests start PX4 exactly as ``companion swarm --px4``
does, only one vehicle at a time.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from companion.geo import PX4_DEFAULT_HOME
from companion.swarm import px4 as px4_launch

SIH_HOME = PX4_DEFAULT_HOME[:2]   # where every instance starts unless its home is placed
OFFBOARD_MAIN_MODE = 6            # PX4 px4_custom_mode.h


def free_instance(instances: range) -> int:
    return px4_launch.allocate_instances(1, (instances.start, instances.stop - 1))[0]


@dataclass
class Px4Sitl:
    px4_dir: Path
    instance: int
    work: Path
    home: tuple[float, float] = SIH_HOME
    proc: subprocess.Popen | None = None

    @property
    def system_id(self) -> int:
        return self.instance + 1

    @property
    def api_url(self) -> str:
        return px4_launch.agent_url(self.instance)

    @property
    def gcs_port(self) -> int:
        return px4_launch.bound_udp_ports(self.instance)["gcs"]

    def start(self) -> None:
        self.work.mkdir(parents=True, exist_ok=True)
        build = px4_launch.find_px4_build(self.px4_dir)
        binary = px4_launch.link_px4_commands(build, self.work / "bin")
        env = px4_launch.px4_env((*self.home, PX4_DEFAULT_HOME[2]), os.environ)
        env["PATH"] = f"{binary.parent}:{env.get('PATH', '')}"
        self.log = open(self.work / "px4.log", "w")
        self.proc = subprocess.Popen(px4_launch.px4_argv(binary, build, self.instance), cwd=self.work,
                                     env=env, stdin=subprocess.DEVNULL, stdout=self.log,
                                     stderr=subprocess.STDOUT, start_new_session=True)

    def wait_ready(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"PX4 instance {self.instance} exited ({self.proc.returncode}):\n{self.tail()}")
            if any(px4_launch.ready_line(line) for line in self.tail(200).splitlines()):
                return
            time.sleep(0.2)
        raise RuntimeError(f"PX4 instance {self.instance} not ready within {timeout_s:.0f} s:\n{self.tail()}")

    def tail(self, lines: int = 30) -> str:
        return "\n".join((self.work / "px4.log").read_text(errors="replace").splitlines()[-lines:])

    def pause(self) -> None:
        """SIGSTOP the whole PX4 process: silent on every link, as a dead autopilot is."""
        os.killpg(self.proc.pid, signal.SIGSTOP)

    def resume(self) -> None:
        os.killpg(self.proc.pid, signal.SIGCONT)

    def stop(self) -> None:
        p = self.proc
        if p is None:
            return
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGCONT)
            os.killpg(p.pid, signal.SIGTERM)
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(10)
        self.log.close()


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
        self.main_mode = None     # PX4's custom main mode (px4_custom_mode.h: 6 is OFFBOARD)
        self.modes: list[tuple[float, int]] = []   # (time, main mode) at each change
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
                main_mode = (msg.custom_mode >> 16) & 0xFF
                if main_mode != self.main_mode:
                    self.modes.append((time.monotonic(), main_mode))
                self.main_mode = main_mode

    def mode_since(self, t0: float) -> list[int]:
        """The main modes PX4 reported after ``t0``, in order."""
        return [m for t, m in self.modes if t >= t0]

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


def _free_port() -> int:
    from companion.swarm.ports import PortAllocator

    alloc = PortAllocator()
    port = alloc.one()
    alloc.release()
    return port


def start_agent(px4: Px4Sitl, tmp_path: Path, altitude_m: float, failsafe: str = ""):
    """The real agent (``companion run``) on one PX4, flying the solo scenario (the formation's
    centre term alone: from (0, 0) towards (3, 0) at 0.5 m/s); (process, Output)."""
    from tests.agent.sitl_harness import SOLO_SCENARIO, Output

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
flight: {{altitude_m: {altitude_m}}}
failsafe: {{on_sigterm: land, hold_when_alone: false{failsafe}}}
start: {{wait_for_command: false, barrier_timeout_s: 10, connect_timeout_s: 60, takeoff_timeout_s: 40}}
""")
    agent = subprocess.Popen([sys.executable, "-m", "companion", "run", "--config", str(config)], cwd=tmp_path,
                             env=dict(os.environ, PYTHONUNBUFFERED="1"), stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True, start_new_session=True)
    return agent, Output(agent.stdout)


def end_agent(agent: subprocess.Popen) -> None:
    if agent.poll() is None:
        os.killpg(agent.pid, signal.SIGCONT)
        os.killpg(agent.pid, signal.SIGKILL)
        agent.wait(10)
