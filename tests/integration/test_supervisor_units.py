"""Unit tests of the swarm launcher's own parts, with small real subprocesses (no SITL)."""

from __future__ import annotations

import asyncio
import io
import json
import os
import signal
import socket
import sys
import time

import numpy as np
import pytest

from companion.swarm.ports import PortAllocator, allocate_swarm_ports, ephemeral_port_range
from companion.swarm.procs import ChildExited, ProcessSupervisor, parse_ready_line
from companion.swarm.table import AgentView, LiveDisplay, SwarmView, render_line, render_table
from companion.swarm.trajectory import (
    TrackRecorder, centroid_path, centroid_speed, path_distance,
)

PY = sys.executable


# ---------------------------------------------------------------- ports

def test_swarm_ports_are_distinct_free_and_below_the_ephemeral_range():
    ports = allocate_swarm_ports(6)
    every = ports.all()
    assert len(every) == len(set(every)) == 6 + 6 + 4
    assert ports.mavlink == tuple(range(ports.mavlink_base, ports.mavlink_base + 6))
    assert max(every) < ephemeral_port_range()[0]
    # released: each one can be bound now, TCP and UDP
    for p in every:
        for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
            with socket.socket(socket.AF_INET, kind) as s:
                s.bind(("127.0.0.1", p))


def test_allocator_never_hands_out_a_port_twice_even_after_release():
    alloc = PortAllocator(low=40000, high=40040, seed=3)
    first = alloc.many(10)
    alloc.release()
    second = alloc.many(10)
    assert not set(first) & set(second)


def test_allocator_skips_ports_somebody_else_holds():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        alloc = PortAllocator(low=port, high=port + 3, seed=0)
        got = alloc.many(2)
        alloc.release()
    assert port not in got


def test_allocator_reports_exhaustion_clearly():
    alloc = PortAllocator(low=41000, high=41004, seed=1)
    with pytest.raises(RuntimeError, match="no block of 5 free loopback ports"):
        alloc.block(5, attempts=5)


def test_two_allocators_at_once_never_collide():
    a, b = PortAllocator(seed=7), PortAllocator(seed=7)  # same random sequence on purpose
    pa = a.many(20)
    pb = b.many(20)  # a still holds its reservations
    a.release(), b.release()
    assert not set(pa) & set(pb)


# ---------------------------------------------------------------- ready line

def test_ready_line_parsing():
    ready = {"event": "ready", "vehicles": [{"index": 0, "sysid": 1, "mavlink_port": 20001,
                                             "start": [0, 0, 0]}],
             "natnet": None, "control_port": 20100}
    assert parse_ready_line(json.dumps(ready)) == ready
    assert parse_ready_line("sitl: vehicle 1 on udp 14540") is None
    assert parse_ready_line('{"event": "tick"}') is None
    assert parse_ready_line("{not json") is None
    with pytest.raises(ValueError, match="no vehicle list"):
        parse_ready_line('{"event": "ready", "vehicles": []}')
    with pytest.raises(ValueError, match="mavlink_port"):
        parse_ready_line('{"event": "ready", "vehicles": [{"index": 0}]}')


# ---------------------------------------------------------------- process supervisor

def _group_exists(pgid: int) -> bool:
    """True while any non-zombie process is in process group `pgid` (from /proc).

    Zombies are dead already (waiting for their new parent, init, to reap them)."""
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat", encoding="ascii", errors="replace") as f:
                stat = f.read()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        state, pgrp = fields[0], int(fields[2])
        if pgrp == pgid and state not in ("Z", "X"):
            return True
    return False


READY_CHILD = r"""
import json, sys, time
print("starting up")
print(json.dumps({"event": "ready", "vehicles": [{"index": 0, "sysid": 1,
      "mavlink_port": 1, "start": [0, 0, 0]}], "natnet": None, "control_port": 2}))
sys.stdout.flush()
time.sleep(60)
"""

# A child that ignores SIGTERM and leaves a grandchild in its group.
STUBBORN_CHILD = r"""
import signal, subprocess, sys, time
signal.signal(signal.SIGTERM, signal.SIG_IGN)
subprocess.Popen([sys.executable, "-c", "import signal,time; signal.signal(signal.SIGTERM, signal.SIG_IGN); time.sleep(60)"])
print("up", flush=True)
time.sleep(60)
"""


def test_children_run_in_their_own_groups_and_ready_line_is_read(tmp_path):
    async def main():
        async with ProcessSupervisor(log_dir=tmp_path, grace_s=2.0) as sup:
            child = await sup.spawn("sitl", [PY, "-c", READY_CHILD])
            ready = await child.wait_for_line(parse_ready_line, timeout=10, what="ready line")
            assert ready["control_port"] == 2
            assert os.getpgid(child.pid) == child.pid != os.getpgid(0)
            pgid = child.pid
        assert not child.alive
        assert child.returncode == -signal.SIGTERM
        assert not _group_exists(pgid)
        assert "starting up" in (tmp_path / "sitl.log").read_text()

    asyncio.run(main())


def test_stubborn_children_and_their_grandchildren_are_killed(tmp_path):
    async def main():
        sup = ProcessSupervisor(log_dir=tmp_path, grace_s=0.5)
        child = await sup.spawn("stubborn", [PY, "-c", STUBBORN_CHILD])
        await child.wait_for_line(lambda line: line == "up", timeout=10, what="'up'")
        t0 = time.monotonic()
        await sup.stop_all()
        assert time.monotonic() - t0 < 5
        assert child.returncode == -signal.SIGKILL
        # the grandchild got its SIGKILL too; give the kernel a moment to finish it
        for _ in range(50):
            if not _group_exists(child.pid):
                break
            await asyncio.sleep(0.05)
        assert not _group_exists(child.pid)

    asyncio.run(main())


def test_a_child_that_dies_before_its_ready_line_is_reported_with_its_output(tmp_path):
    async def main():
        async with ProcessSupervisor(log_dir=tmp_path) as sup:
            child = await sup.spawn(
                "bad", [PY, "-c", "import sys; print('config.yaml: x: wrong'); sys.exit(2)"])
            with pytest.raises(ChildExited, match=r"exited with code 2.*\n.*config.yaml: x: wrong"):
                await child.wait_for_line(parse_ready_line, timeout=10, what="ready line")

    asyncio.run(main())


def test_timeout_waiting_for_a_line(tmp_path):
    async def main():
        async with ProcessSupervisor() as sup:
            child = await sup.spawn("quiet", [PY, "-c", "import time; time.sleep(30)"])
            with pytest.raises(TimeoutError, match="quiet .* printed no ready line"):
                await child.wait_for_line(parse_ready_line, timeout=0.5, what="ready line")
        assert not child.alive

    asyncio.run(main())


def test_an_exception_in_the_launcher_still_ends_every_child(tmp_path):
    pgids = []

    async def main():
        async with ProcessSupervisor(grace_s=1.0) as sup:
            for i in range(3):
                c = await sup.spawn(f"c{i}", [PY, "-c", "import time; time.sleep(30)"])
                pgids.append(c.pid)
            raise RuntimeError("launcher bug")

    with pytest.raises(RuntimeError, match="launcher bug"):
        asyncio.run(main())
    assert pgids and not any(_group_exists(p) for p in pgids)


def test_cancellation_like_ctrl_c_still_ends_every_child():
    pgids = []

    async def flying(sup):
        for i in range(2):
            c = await sup.spawn(f"c{i}", [PY, "-c", "import time; time.sleep(30)"])
            pgids.append(c.pid)
        await asyncio.sleep(30)

    async def main():
        async with ProcessSupervisor(grace_s=1.0) as sup:
            task = asyncio.create_task(flying(sup))
            await asyncio.sleep(1.0)
            task.cancel()  # what asyncio.run does to the main task on SIGINT
            with pytest.raises(asyncio.CancelledError):
                await task

    asyncio.run(main())
    assert len(pgids) == 2 and not any(_group_exists(p) for p in pgids)


def test_the_launcher_itself_on_sigint_ends_its_children(tmp_path):
    """A real Ctrl-C: SIGINT to a launcher process whose children ignore SIGINT."""
    script = tmp_path / "launcher.py"
    script.write_text(
        "import asyncio, sys\n"
        "from companion.swarm.procs import ProcessSupervisor\n"
        "async def main():\n"
        "    async with ProcessSupervisor(grace_s=1.0) as sup:\n"
        "        c = await sup.spawn('child', [sys.executable, '-c', 'import time; time.sleep(60)'])\n"
        "        print(c.pid, flush=True)\n"
        "        await asyncio.sleep(60)\n"
        "try:\n"
        "    asyncio.run(main())\n"
        "except KeyboardInterrupt:\n"
        "    print('interrupted', flush=True)\n"
    )
    import subprocess
    proc = subprocess.Popen([PY, str(script)], stdout=subprocess.PIPE, text=True,
                            start_new_session=True,
                            env={**os.environ, "PYTHONPATH": os.getcwd()})
    try:
        child_pid = int(proc.stdout.readline())
        assert _group_exists(child_pid)
        os.kill(proc.pid, signal.SIGINT)
        out, _ = proc.communicate(timeout=15)
        assert "interrupted" in out
        assert not _group_exists(child_pid)
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


# ---------------------------------------------------------------- live table

def _views():
    agents = [
        AgentView("a0", phase="offboard", modes="o1:1", distance_m=1.234, neighbours=5,
                  loop_hz=20.0, age_s=0.05),
        AgentView("a1", phase="landed", distance_m=None, neighbours=None, alive=False),
        AgentView("a2*", phase="offboard", modes="", distance_m=2.5, neighbours=4, loop_hz=25.0,
                  age_s=0.02, alive=False, gone="killed by SIGKILL"),
    ]
    swarm = SwarmView("flying", 12.34, 0.456, 0.02, 0.3)
    return agents, swarm


def test_table_rendering_aligns_columns_and_marks_gone_agents():
    agents, swarm = _views()
    lines = render_table(agents, swarm)
    assert lines[0].startswith("flying") and "t=  12.3 s" in lines[0]
    assert "centroid error 0.46 m (tolerance 0.30)" in lines[0]
    header, r0, r1, r2 = lines[1:5]
    assert header.split()[:2] == ["agent", "phase"]
    assert r0.split() == ["a0", "offboard", "o1:1", "1.23", "5", "20.0", "0.1"]
    # a dead agent's row says how it ended and its last phase, and no stale numbers
    assert r1.startswith("a1 ") and "gone: exited (last landed)" in r1 and r1.split()[-5:] == ["-"] * 5
    assert "gone: killed by SIGKILL (last offboard)" in r2 and "2.50" not in r2 and r2.split()[-5:] == ["-"] * 5
    # columns line up: 'phase' starts where each row's phase starts
    col = header.index("phase")
    assert r0[col:].startswith("offboard") and r1[col:].startswith("gone")
    assert lines[5] == "* posed by the virtual OptiTrack"   # the mark after a2 is explained


def test_plain_line_for_non_tty():
    agents, swarm = _views()
    line = render_line(agents, swarm)
    assert line.startswith("[swarm] flying t=12.3s err=0.46m")
    assert "a0:offboard/d=1.23/n=5/20Hz/modes=o1:1" in line
    assert "a1:gone(exited,last-landed)" in line and "a2*:gone(killed-by-SIGKILL,last-offboard)" in line


def test_live_display_redraws_in_place_on_tty_and_throttles_plain_lines():
    agents, swarm = _views()
    tty = io.StringIO()
    d = LiveDisplay(tty, tty=True)
    d.update(0.0, agents, swarm)
    d.update(0.1, agents, swarm)
    out = tty.getvalue()
    assert out.count("\x1b[6F") == 1  # second draw moves up over the 6 lines of the first
    plain = io.StringIO()
    d = LiveDisplay(plain, tty=False, line_period_s=2.0)
    for t in (0.0, 0.5, 1.9, 2.0, 3.0):
        d.update(t, agents, swarm)
    assert plain.getvalue().count("\n") == 2 and "\x1b" not in plain.getvalue()


# ---------------------------------------------------------------- trajectories

def test_track_recorder_samples_and_holds():
    rec = TrackRecorder(("a", "b"))
    rec.update("a", 1.0, 2.0)
    rec.sample(0.0)
    rec.update("b", 3.0, 4.0)
    rec.update("a", float("nan"), 0.0)  # ignored
    rec.update("zz", 9.0, 9.0)  # not ours, ignored
    rec.sample(0.1)
    rec.sample(0.1)  # same time twice: once
    times, pos = rec.arrays()
    assert times.tolist() == [0.0, 0.1]
    assert np.isnan(pos[0, 1]).all() and pos[0, 0].tolist() == [1.0, 2.0]
    assert pos[1].tolist() == [[1.0, 2.0], [3.0, 4.0]]
    c = centroid_path(pos)
    assert c[0].tolist() == [1.0, 2.0] and c[1].tolist() == [2.0, 3.0]


def test_centroid_speed_over_window():
    t = np.arange(0, 3.01, 0.1)
    c = np.stack([0.5 * t, 0 * t], axis=1)
    assert centroid_speed(t, c, window_s=1.0) == pytest.approx(0.5)
    assert np.isnan(centroid_speed(t[:1], c[:1]))


def test_path_distance_against_a_shifted_and_a_delayed_copy():
    t = np.linspace(0, 10, 101)
    ref = np.stack([0.6 * t, 0 * t], axis=1)
    shifted = ref + [0.0, 0.2]
    d = path_distance(t, shifted, t, ref)
    assert d.time_max_m == pytest.approx(0.2) and d.path_mean_m == pytest.approx(0.2)
    delayed = np.stack([0.6 * np.clip(t - 1.0, 0, None), 0 * t], axis=1)
    d = path_distance(t, delayed, t, ref)
    assert d.time_max_m == pytest.approx(0.6)  # one second late at 0.6 m/s
    assert d.path_max_m == pytest.approx(0.0, abs=1e-12)  # but on the same line
    assert d.overlap_s == pytest.approx(10.0)
    from companion.swarm.trajectory import best_time_shift
    shift = best_time_shift(t, delayed, t, ref)
    assert shift == pytest.approx(-1.0, abs=0.021)  # the delayed copy is 1 s behind
    d = path_distance(t, delayed, t, ref, shift_s=shift)
    assert d.time_mean_m < 0.02 and d.shift_s == shift


# ---------------------------------------------------------------- generated drone configs

from pathlib import Path  # noqa: E402

from companion.errors import ConfigError  # noqa: E402
from companion.scenario import load_scenario  # noqa: E402
from companion.swarm.configs import (  # noqa: E402
    resize_scenario, validate_drone_config, write_drone_configs,
)

REPO = Path(__file__).resolve().parents[2]
TEST1 = REPO / "configs" / "scenarios" / "paper-test1.yaml"
NATNET = {"command_port": 21510, "data_port": 21511, "multicast_group": None,
          "rigid_body_ids": [1, 2, 3, 4, 5, 6], "up_axis": "y"}


def test_generated_configs_validate_and_wire_a_complete_mesh(tmp_path):
    sc = load_scenario(TEST1)
    ports = allocate_swarm_ports(sc.agents.count)
    plans = write_drone_configs(
        scenario=sc, scenario_path=TEST1, ports=ports, run_dir=tmp_path, swarm_name="t1",
        mocap_agents=2, natnet=NATNET, mission_timeout_s=90.0)
    cfgs = [validate_drone_config(p.config_path, sc) for p in plans]
    assert [c.agent_id for c in cfgs] == [1, 2, 3, 4, 5, 6]
    assert [c.slot for c in cfgs] == [0, 1, 2, 3, 4, 5]
    assert [c.pose_source for c in cfgs] == ["mocap"] * 2 + ["autopilot"] * 4
    assert cfgs[0].mocap.rigid_body_id == 1 and cfgs[1].mocap.command_port == 21510
    assert [c.autopilot_url for c in cfgs] == [
        f"udpin://127.0.0.1:{ports.mavlink_base + i}" for i in range(6)]
    assert len({c.altitude_m for c in cfgs}) == 6  # altitude separation
    # every pair of agents is linked by one side's connect to the other's listen
    listen = {c.mesh.listen[0]: c.agent_id for c in cfgs}
    links = {frozenset((c.agent_id, listen[e])) for c in cfgs for e in c.mesh.connect}
    assert len(links) == 6 * 5 // 2
    assert all(c.mission_timeout_s == 90.0 for c in cfgs)


def test_a_bad_override_is_caught_by_the_drone_config_loader(tmp_path):
    sc = load_scenario(TEST1)
    ports = allocate_swarm_ports(sc.agents.count)
    plans = write_drone_configs(
        scenario=sc, scenario_path=TEST1, ports=ports, run_dir=tmp_path, swarm_name="t1",
        mocap_agents=0, natnet=None, mission_timeout_s=None,
        overrides={3: {"flight": {"altitude_m": -1.0}}})
    validate_drone_config(plans[2].config_path, sc)
    with pytest.raises(ConfigError, match=r"agent-4.yaml: flight.altitude_m: must be in"):
        validate_drone_config(plans[3].config_path, sc)


def test_resizing_a_circle_scenario_and_refusing_a_fixed_one(tmp_path):
    sc = load_scenario(TEST1)
    same, path = resize_scenario(sc, None, tmp_path)
    assert same is sc and path == TEST1.resolve()
    four, path4 = resize_scenario(sc, 4, tmp_path)
    assert four.agents.count == 4 and path4.parent == tmp_path
    assert four.signal.target == sc.signal.target and four.obstacles == sc.obstacles
    fixed = load_scenario(REPO / "configs" / "scenarios" / "paper-test5.yaml")
    if fixed.agents.start_groups is not None or fixed.agents.positions is not None:
        with pytest.raises(ConfigError, match="--agents 3 works only for circle"):
            resize_scenario(fixed, 3, tmp_path)


def test_higher_tiers_are_stopped_first(tmp_path):
    """Agents (tier 1) must get their SIGTERM, and finish, while SITL (tier 0) still runs."""
    order = []
    code = ("import signal, sys, time\n"
            "def bye(*_):\n"
            "    print('term', flush=True); time.sleep(0.3); sys.exit(0)\n"
            "signal.signal(signal.SIGTERM, bye)\n"
            "print('up', flush=True)\n"
            "time.sleep(30)\n")

    async def main():
        async with ProcessSupervisor(grace_s=3.0) as sup:
            world = await sup.spawn("world", [PY, "-c", code], tier=0,
                                    on_line=lambda l: order.append(("world", l)))
            agent = await sup.spawn("agent", [PY, "-c", code], tier=1,
                                    on_line=lambda l: order.append(("agent", l)))
            for c in (world, agent):
                await c.wait_for_line(lambda l: l == "up", timeout=10, what="up")
        assert world.returncode == agent.returncode == 0

    asyncio.run(main())
    terms = [who for who, line in order if line == "term"]
    assert terms == ["agent", "world"]


def test_natnet_settings_from_the_ready_line():
    from companion.swarm.launcher import natnet_from_ready

    assert natnet_from_ready({"natnet": None, "vehicles": []}, 2) is None
    ready = {"vehicles": [{"index": 0}, {"index": 1, "mocap_id": 7}, {"index": 2}],
             "natnet": {"command_port": 1, "data_port": 2, "multicast_group": None,
                        "rigid_bodies": [{"id": 11, "name": "V1", "vehicle": 0},
                                         {"id": 50, "name": "obstacle-0"}]}}
    nat = natnet_from_ready(ready, 3)
    assert nat["rigid_body_ids"] == [11, 7, 3]
    assert nat["multicast_group"] is None and nat["up_axis"] == "y"
