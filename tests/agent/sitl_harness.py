"""One real agent process against one SITL vehicle: ports, processes, an operator, a probe.

Everything on 127.0.0.1 with ports from the swarm's allocator; both processes in their own
process groups, ended with killpg in ``close()``. The probe is a second MAVLink client of the
vehicle (the stub answers any address that talks to its socket), so the test measures what the
vehicle does, not what the agent says it does.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

SOLO_SCENARIO = """
name: solo-goto
# One agent, no neighbours (so no gradient): the formation's centre term [24] alone flies it
# from (0, 0) towards (3, 0) at max_speed, which gives the failsafe tests a moving vehicle.
algorithm: 2
signal: {kind: quadratic, target: [3.0, 0.0], P: [[1, 0], [0, 1]]}
obstacles: []
agents: {count: 1, formation: rotating_circle, radius: 0.5, omega: 0.01, center: [3.0, 0.0],
         center_gain: 0.5, start: [0.0, 0.0]}
max_speed: 0.5
"""


class Output:
    """Collects a child's stdout lines from a thread; wait_for(text) with a timeout."""

    def __init__(self, stream) -> None:
        self.lines: list[str] = []
        self._cv = threading.Condition()
        self._thread = threading.Thread(target=self._pump, args=(stream,), daemon=True)
        self._thread.start()

    def _pump(self, stream) -> None:
        for line in iter(stream.readline, ""):
            with self._cv:
                self.lines.append(line.rstrip("\n"))
                self._cv.notify_all()
        with self._cv:
            self.lines.append("<eof>")
            self._cv.notify_all()

    def wait_for(self, text: str, timeout: float) -> str:
        deadline = time.monotonic() + timeout
        seen = 0
        with self._cv:
            while True:
                for line in self.lines[seen:]:
                    if text in line:
                        return line
                seen = len(self.lines)
                left = deadline - time.monotonic()
                if left <= 0 or (self.lines and self.lines[-1] == "<eof>"):
                    raise AssertionError(f"no line with {text!r} within {timeout} s; output:\n" + "\n".join(self.lines[-40:]))
                self._cv.wait(left)

    def text(self) -> str:
        with self._cv:
            return "\n".join(self.lines)


class SoloFlight:
    def __init__(self, tmp: Path, *, on_sigterm: str = "land", extra_env: dict[str, str] | None = None,
                 pose: str = "autopilot", members: tuple[int, ...] = (1,), scenario: str = SOLO_SCENARIO,
                 failsafe: str = "", barrier_timeout_s: float = 20, vision_only: bool = False) -> None:
        from companion.swarm.ports import PortAllocator

        self.tmp = tmp
        alloc = PortAllocator()
        self.mavlink_port = alloc.one()
        self.zenoh_port = alloc.one()
        self.control_port = alloc.one()
        natnet_cmd, natnet_data = alloc.many(2)
        alloc.release()
        self.procs: list[subprocess.Popen] = []
        argv = [sys.executable, "-m", "sitl.cli", "--vehicles", "1", "--base-port", str(self.mavlink_port),
                "--control-port", str(self.control_port),
                # quicker climb, landing and disarm than PX4's defaults: the suite's time budget
                "--param", "MPC_TKO_SPEED=3", "--param", "MPC_LAND_SPEED=2", "--param", "COM_DISARM_LAND=0.3"]
        if vision_only:   # the vehicle's EKF has no position but the vision estimates we forward
            argv += ["--position-source", "vision"]
        if pose == "mocap":
            argv += ["--natnet", "--natnet-unicast", "--natnet-command-port", str(natnet_cmd),
                     "--natnet-data-port", str(natnet_data)]
        self.sitl = self._spawn(argv)
        self.sitl_out = Output(self.sitl.stdout)
        ready = json.loads(self.sitl_out.wait_for('"event": "ready"', 20))
        self.vehicle_port = ready["vehicles"][0]["local_port"]
        (tmp / "solo.yaml").write_text(scenario)
        if pose == "mocap":
            body = ready["vehicles"][0]["rigid_body_name"]
            pose_yaml = (f"{{source: mocap, mocap: {{server_address: 127.0.0.1, local_address: 127.0.0.1, "
                         f"multicast_group: null, command_port: {natnet_cmd}, data_port: {natnet_data}, "
                         f"rigid_body_name: {body}, up_axis: y}}}}")
        else:
            pose_yaml = "{source: autopilot, origin: {lat_deg: 47.397742, lon_deg: 8.545594}}"
        self.swarm = f"solo{self.zenoh_port}"
        self.records = tmp / "records"
        self.config = tmp / "drone.yaml"
        self.config.write_text(f"""
agent: {{id: 1, name: solo, slot: 0}}
swarm: {{name: {self.swarm}, members: [{", ".join(map(str, members))}]}}
scenario: solo.yaml
autopilot: {{url: "udpin://127.0.0.1:{self.mavlink_port}", system_id: 1}}
pose: {pose_yaml}
mesh: {{listen: ["tcp/127.0.0.1:{self.zenoh_port}"], lease_s: 2.0}}
flight: {{altitude_m: 0.6}}
failsafe: {{on_sigterm: {on_sigterm}, pose_stale_land_s: 2.0, hold_when_alone: false{failsafe}}}
start: {{wait_for_command: true, barrier_timeout_s: {barrier_timeout_s}, connect_timeout_s: 20, takeoff_timeout_s: 20}}
records: {{directory: records}}
""")
        self._env = dict(os.environ, COMPANION_FAULT_INJECTION="1", PYTHONUNBUFFERED="1", **(extra_env or {}))
        self.restart_agent()
        self.operator = None
        self.probe = None

    def restart_agent(self) -> None:
        """Start the agent process (again, as systemd's Restart= would) on the same vehicle."""
        self.agent = self._spawn([sys.executable, "-m", "companion", "run", "--config", str(self.config)],
                                 env=self._env)
        self.out = Output(self.agent.stdout)

    def _spawn(self, argv, env=None) -> subprocess.Popen:
        p = subprocess.Popen(argv, cwd=self.tmp, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                             text=True, start_new_session=True)
        self.procs.append(p)
        return p

    # -- the operator: `companion mission` over the mesh, as an observer session
    def command(self, kind: str) -> None:
        from companion.mesh import Mesh, MeshConfig

        if self.operator is None:
            self.operator = Mesh(MeshConfig(swarm=self.swarm, observer=True,
                                            connect=(f"tcp/127.0.0.1:{self.zenoh_port}",))).open()
            deadline = time.monotonic() + 15
            while 1 not in self.operator.alive():
                assert time.monotonic() < deadline, "agent never became alive on the mesh"
                time.sleep(0.05)
        self.operator.send_command(kind, repeats=3)

    # -- the probe: the vehicle's own LOCAL_POSITION_NED
    def open_probe(self):
        from pymavlink import mavutil

        self.probe = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.vehicle_port}", source_system=251,
                                                dialect="common")
        self.probe.mav.heartbeat_send(6, 8, 0, 0, 0)  # GCS heartbeat: the stub now answers us too
        return self.probe

    def vehicle_speed(self, timeout: float = 1.0) -> tuple[float, float, float]:
        """(time, horizontal speed [m/s], x [m]) of the next LOCAL_POSITION_NED."""
        msg = self.probe.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=timeout)
        assert msg is not None, "no telemetry from the vehicle"
        return time.monotonic(), (msg.vx ** 2 + msg.vy ** 2) ** 0.5, msg.x

    def current_speed(self) -> float:
        """Horizontal speed [m/s] now: drop the backlog, then read a fresh message."""
        while self.probe.recv_match(type="LOCAL_POSITION_NED", blocking=False) is not None:
            pass
        return self.vehicle_speed()[1]

    def wait_exit(self, timeout: float) -> int:
        return self.agent.wait(timeout)

    def close(self) -> None:
        if self.operator is not None:
            self.operator.close()
        if self.probe is not None:
            self.probe.close()
        for p in reversed(self.procs):
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            p.wait(5)
