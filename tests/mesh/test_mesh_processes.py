"""Mesh across processes: peers in their own process groups on free loopback ports;
a crashed peer's liveliness goes within about a lease; the mission CLI end to end."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.mesh import Mesh, MeshConfig
from meshtest_util import free_ports, wait_for

ROOT = Path(__file__).resolve().parents[2]
PEER = Path(__file__).with_name("mesh_peer.py")


def start_peer(swarm, agent_id, listen, connect=(), lease=1.0, extra=()):
    cmd = [sys.executable, str(PEER), "--swarm", swarm, "--id", str(agent_id), "--listen", str(listen), "--lease", str(lease),
           *extra]
    for c in connect:
        cmd += ["--connect", str(c)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    line = proc.stdout.readline()
    assert json.loads(line)["event"] == "ready", (line, proc.stderr.read() if proc.poll() is not None else "")
    return proc


def stop(proc, sig=signal.SIGTERM):
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


@pytest.fixture
def swarm_of_two():
    p1, p2, po = free_ports(3)
    procs = []
    try:
        procs.append(start_peer("px", 1, p1))
        procs.append(start_peer("px", 2, p2, connect=[p1]))
        yield procs, (p1, p2, po)
    finally:
        for p in procs:
            stop(p, signal.SIGKILL)


def observer(ports, listen=None, ttl=1.0):
    return Mesh(MeshConfig("px", None, listen=() if listen is None else (f"tcp/127.0.0.1:{listen}",),
                           connect=tuple(f"tcp/127.0.0.1:{p}" for p in ports), observer=True, ttl_s=ttl, lease_s=1.0)).open()


def test_states_across_processes_and_crash_detection(swarm_of_two):
    procs, (p1, p2, po) = swarm_of_two
    with observer([p1, p2], listen=po) as obs:
        assert wait_for(lambda: obs.alive() == {1, 2}, timeout=5)
        assert wait_for(lambda: {p.agent_id for p in obs.neighbours()} == {1, 2}, timeout=5)
        # each peer sees the other as a neighbour (published neighbour count)
        assert wait_for(lambda: all(p.state.neighbours == 1 for p in obs.neighbours()), timeout=5)
        # a hung peer (SIGSTOP: its sockets stay open, it sends nothing): states go stale by TTL
        # first, then its liveliness goes when the 1 s lease expires
        t_stop = time.monotonic()
        os.killpg(procs[1].pid, signal.SIGSTOP)
        assert wait_for(lambda: {p.agent_id for p in obs.neighbours()} == {1}, timeout=5)
        stale_after = time.monotonic() - t_stop
        assert wait_for(lambda: 2 not in obs.alive(), timeout=6)
        gone_after = time.monotonic() - t_stop
        print(f"hung peer: stale by TTL after {stale_after:.2f} s (ttl 1 s), liveliness gone after "
              f"{gone_after:.2f} s (lease 1 s)")
        assert 0.9 <= gone_after < 4.0
        # a crash (SIGKILL): the kernel closes its sockets, so its liveliness goes at once
        os.killpg(procs[0].pid, signal.SIGKILL)
        t_kill = time.monotonic()
        assert wait_for(lambda: 1 not in obs.alive(), timeout=5)
        print(f"crashed peer's liveliness gone after {time.monotonic() - t_kill:.2f} s")
        stop(procs[1], signal.SIGKILL)
        procs[0] = start_peer("px", 1, p1)
        # restart with the same id: new boot id, seq from 1 again, accepted
        old_boot = obs.latest()[2].state.boot
        procs[1] = start_peer("px", 2, p2, connect=[p1])
        obs.close()
    with observer([p1, p2], listen=po) as obs:  # a fresh observer: the old one dropped its links
        assert wait_for(lambda: 2 in obs.latest() and obs.latest()[2].state.boot != old_boot, timeout=5)
        assert obs.latest()[2].state.seq < 100


def _mission(*args, timeout=30):
    return subprocess.run([sys.executable, "-m", "companion", "mission", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, start_new_session=True)


def test_mission_cli_start_then_land_one_agent(swarm_of_two):
    procs, (p1, p2, _) = swarm_of_two
    ep = [f"--connect=tcp/127.0.0.1:{p}" for p in (p1, p2)]
    out = _mission("start", "--swarm", "px", *ep, "--json")
    assert out.returncode == 0, out.stdout + out.stderr
    rep = json.loads(out.stdout)
    assert rep["ok"] and sorted(a["id"] for a in rep["agents"]) == [1, 2]
    assert all(a["status"] == "acknowledged" and a["phase"] == "flying" for a in rep["agents"])
    print("mission start ack latencies [ms]:", [a["ack_ms"] for a in rep["agents"]])
    out = _mission("land", "--swarm", "px", *ep, "--agent", "2")
    assert out.returncode == 0, out.stdout + out.stderr
    assert "agent 2: acknowledged" in out.stdout and "agent 1" not in out.stdout
    # each peer acted once per command id although copies were repeated
    with observer([p1, p2]) as obs:
        assert wait_for(lambda: obs.latest().get(2) and obs.latest()[2].state.phase == "landing", timeout=5)
        assert wait_for(lambda: obs.latest().get(1) and obs.latest()[1].state.phase == "flying", timeout=5)


def test_mission_cli_confirms_by_phase_and_reports_deaf_agents():
    p1, p2 = free_ports(2)
    procs = [start_peer("py", 1, p1, extra=["--no-ack"]), start_peer("py", 2, p2, connect=[p1], extra=["--deaf"])]
    try:
        ep = [f"--connect=tcp/127.0.0.1:{p}" for p in (p1, p2)]
        out = _mission("start", "--swarm", "py", *ep, "--agent", "1", "--json")
        rep = json.loads(out.stdout)
        assert out.returncode == 0, out.stdout
        assert rep["agents"] == [{"id": 1, "status": "confirmed by phase", "phase": "flying", "ack_ms": rep["agents"][0]["ack_ms"]}]
        out = _mission("stop", "--swarm", "py", *ep, "--timeout", "1")
        assert out.returncode == 1, out.stdout
        assert "agent 1: phase flying -> holding" in out.stdout
        assert "agent 2: no acknowledgement" in out.stdout and "NOT acknowledged by: 2" in out.stdout
    finally:
        for p in procs:
            stop(p, signal.SIGKILL)


def test_mission_cli_reports_absent_swarm():
    (free,) = free_ports(1)
    out = _mission("stop", "--swarm", "nobody", f"--connect=tcp/127.0.0.1:{free}", "--discover", "0.3", "--timeout", "0.5")
    assert out.returncode == 1
    assert "no agent seen" in out.stdout


def test_mission_cli_argument_errors():
    out = _mission("start")
    assert out.returncode == 2 and "--connect" in out.stderr
    out = _mission("start", "--swarm", "bad name", "--connect=tcp/127.0.0.1:1")
    assert out.returncode == 2 and "swarm name" in out.stderr
