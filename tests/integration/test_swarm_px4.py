"""The launcher against real PX4 v1.16 SITL (SIH): homes where the scenario puts each vehicle,
and not one PX4 process left behind, whatever ends the run.

The PX4 build folder comes from COMPANION_PX4_DIR: without it these tests skip with one line,
in CI (CI set) they fail. COMPANION_PX4_INSTANCES (LO-HI) limits the instance numbers used.
"""

from __future__ import annotations

import asyncio
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.geo import GeoOrigin
from companion.swarm import px4

from .conftest import REPO, SCENARIOS, require_stack

pytestmark = [pytest.mark.px4, pytest.mark.slow]

PY = sys.executable
START_TIMEOUT_S = 120.0  # PX4 says "Ready for takeoff!" after ~5 s idle; a loaded machine takes longer
GPS_NOISE_M = 1.5        # SIH's GPS: home and position within this of where they were placed


_FOLDER = os.environ.get(px4.PX4_DIR_ENV)
if not _FOLDER:
    if os.environ.get("CI"):
        pytest.fail(f"{px4.PX4_DIR_ENV} is not set in CI: the real-PX4 tests must run there",
                    pytrace=False)
    pytest.skip(f"{px4.PX4_DIR_ENV} is not set: real-PX4 tests skipped", allow_module_level=True)


@pytest.fixture(scope="module")
def px4_dir() -> Path:
    return px4.find_px4_build(_FOLDER).root  # a bad folder fails every test here, by name


def instance_range() -> tuple[int, int]:
    return px4.parse_instance_range(os.environ.get(px4.PX4_INSTANCES_ENV, "1-254"))


def px4_alive(pid: int) -> bool:
    """Whether `pid` is still a live PX4 process (not reaped, not a zombie, not reused)."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as f:
            state = f.read().rsplit(")", 1)[1].split()[0]
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            cmd = f.read()
    except OSError:
        return False
    return state not in ("Z", "X") and b"px4" in cmd


def _wait_gone(pids, timeout=30.0) -> list[int]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        left = [p for p in pids if px4_alive(p)]
        if not left:
            return []
        time.sleep(0.2)
    return [p for p in pids if px4_alive(p)]


# -------------------------------------------------------------------------- home placement

def _gcs_position(instance: int, timeout: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """(HOME_POSITION lat/lon, GLOBAL_POSITION_INT lat/lon) [deg] from the instance's GCS
    link (never its API link: PX4 answers the first sender there for good)."""
    from pymavlink import mavutil

    link = mavutil.mavlink_connection(f"udpout:127.0.0.1:{px4.bound_udp_ports(instance)['gcs']}",
                                      source_system=250)
    home = glob = None
    deadline = time.monotonic() + timeout
    last_hb = 0.0
    try:
        while time.monotonic() < deadline and (home is None or glob is None):
            if time.monotonic() - last_hb > 0.5:
                link.mav.heartbeat_send(6, 8, 0, 0, 0)  # a GCS: PX4 then streams to us
                last_hb = time.monotonic()
            msg = link.recv_match(type=["HOME_POSITION", "GLOBAL_POSITION_INT"], blocking=True,
                                  timeout=0.5)
            if msg is None:
                continue
            if msg.get_type() == "HOME_POSITION":
                home = (msg.latitude * 1e-7, msg.longitude * 1e-7)
            else:
                glob = (msg.lat * 1e-7, msg.lon * 1e-7)
    finally:
        link.close()
    assert home is not None and glob is not None, f"no HOME_POSITION/GLOBAL_POSITION_INT in {timeout} s"
    return home, glob


def test_a_started_px4_reports_its_home_at_the_world_position_it_was_given(px4_dir, tmp_path):
    from companion.swarm.procs import ProcessSupervisor

    origin = GeoOrigin()
    start = (3.0, -4.0)  # world x north, y west

    async def fly() -> tuple[int, tuple, tuple]:
        sup = ProcessSupervisor(log_dir=tmp_path / "logs", grace_s=10.0)
        async with sup:
            build = px4.find_px4_build(px4_dir)
            [n] = px4.allocate_instances(1, instance_range())
            [v] = px4.plan_vehicles([0], [start], origin, [n], tmp_path)
            v.workdir.mkdir(parents=True)
            binary = px4.link_px4_commands(build, tmp_path / "bin")
            v.child = await sup.spawn(v.name, px4.px4_argv(binary, build, n),
                                      env=px4.px4_env(v.home, os.environ), cwd=v.workdir)
            await v.child.wait_for_line(px4.ready_line, START_TIMEOUT_S, "Ready for takeoff!")
            home, glob = await asyncio.to_thread(_gcs_position, n, 30.0)
        return v.child.pid, home, glob

    pid, home, glob = asyncio.run(fly())
    for lat, lon in (home, glob):
        x, y = origin.global_to_world(lat, lon)
        assert abs(x - start[0]) < GPS_NOISE_M and abs(y - start[1]) < GPS_NOISE_M, ((x, y), start)
    assert _wait_gone([pid]) == []


# --------------------------------------------------------------------------------- clean-up

def test_a_refused_agent_config_ends_every_px4_it_started(px4_dir, tmp_path):
    """The config is refused after the PX4 instances are up (configs are written once the
    autopilots are ready): exit 2, and every PX4 pid is gone."""
    require_stack()
    from companion.errors import ConfigError
    from companion.swarm.cli import run_swarm
    from companion.swarm.launcher import SwarmOptions
    from companion.swarm.procs import ProcessSupervisor

    sup = ProcessSupervisor(grace_s=10.0)
    with pytest.raises(ConfigError, match="flight.altitude_m"):
        run_swarm(SwarmOptions(
            scenario_path=SCENARIOS / "paper-test1-flight.yaml", agents=2, run_dir=tmp_path / "run",
            px4_dir=px4_dir, px4_instances=instance_range(), startup_timeout_s=START_TIMEOUT_S,
            config_overrides={1: {"flight": {"altitude_m": -1.0}}}), sup)
    started = [c for c in sup.children if c.name.startswith("px4-")]
    assert len(started) == 2, [c.name for c in sup.children]
    assert all(c.returncode is not None for c in started)
    assert _wait_gone([c.pid for c in started]) == []
    logs = sorted((tmp_path / "run" / "logs").glob("px4-*.log"))
    assert len(logs) == 2 and all(px4.READY_TEXT in p.read_text() for p in logs)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_ctrl_c_sigterm_or_sigkill_to_the_launcher_ends_every_px4_it_started(px4_dir, tmp_path, sig):
    """Ctrl-C and SIGTERM: the launcher ends them. SIGKILL: nothing of the launcher runs any
    more, the kernel ends them (each PX4 is started to die with its launcher)."""
    require_stack()
    lo, hi = instance_range()
    proc = subprocess.Popen(
        [PY, "-m", "companion", "swarm", str(SCENARIOS / "paper-test1-flight.yaml"), "--agents", "2",
         "--px4", str(px4_dir), "--px4-instances", f"{lo}-{hi}", "--timeout", "120",
         "--run-dir", str(tmp_path / "run")],
        cwd=REPO, text=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    pids: list[int] = []
    lines: list[str] = []
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while len(pids) < 2 and time.monotonic() < deadline:
            line = proc.stderr.readline()
            if not line:
                break
            lines.append(line)
            m = re.search(r"PX4 instance \d+ \(pid (\d+)\)", line)
            if m:
                pids.append(int(m.group(1)))
        assert len(pids) == 2, "".join(lines[-20:])
        assert all(px4_alive(p) for p in pids)
        time.sleep(3.0)  # PX4 in the middle of its start-up
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
        if sig == signal.SIGKILL:
            assert proc.returncode == -signal.SIGKILL
        else:
            assert proc.returncode == 130, "".join(lines) + err[-3000:]
            assert "interrupted; every process it started has been stopped" in err
        assert _wait_gone(pids) == [], pids
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
        for pid in pids:  # the test owns what the launcher it started left behind
            if px4_alive(pid):
                os.killpg(pid, signal.SIGKILL)


# ------------------------------------------------------------------------------ mixed swarm

def test_three_agents_of_the_flown_default_locate_two_on_px4_one_on_the_stub(px4_dir, tmp_path):
    """Thesis test 1 as flown, three agents, the last two on PX4 and the first on the stub (the
    thesis' mix of real and virtual drones): located with no collision, the summary names each
    PX4 agent's instance, pid and log, and nothing is left running."""
    require_stack()
    from companion.swarm.cli import run_swarm
    from companion.swarm.launcher import SwarmOptions
    from companion.swarm.summary import summary_dict

    result = run_swarm(SwarmOptions(
        scenario_path=SCENARIOS / "paper-test1-flight.yaml", agents=3, px4_agents=2,
        px4_dir=px4_dir, px4_instances=instance_range(), run_dir=tmp_path / "run", timeout_s=90.0,
        startup_timeout_s=START_TIMEOUT_S, land_timeout_s=90.0))
    summary = summary_dict(result, result.eps_m)
    assert result.located and not result.collision, {k: summary[k] for k in (
        "max_final_centroid_error_m", "max_residual_speed_mps", "min_agent_separation_m", "collisions")}
    assert summary["agent_collisions"] == 0 and summary["located"] == 1
    assert summary["swarm"]["located_by"] in ("agents at rest", "centroid settled")
    assert [v["agent"] for v in result.px4] == [2, 3]
    lo, hi = instance_range()
    for v in result.px4:
        assert lo <= v["instance"] <= hi and v["system_id"] == v["instance"] + 1
        assert Path(v["log"]).is_file() and px4.READY_TEXT in Path(v["log"]).read_text()
        assert v["exit_code"] is not None
    assert _wait_gone([v["pid"] for v in result.px4]) == []
    assert result.sitl_exit_code is not None  # the stub ran, for agent 1
    status = result.notes.get("sitl_status_at_end")
    assert status and "error" not in status, status
    assert summary["swarm"]["px4"][0]["pid"] == result.px4[0]["pid"]
    assert summary["swarm"]["px4_dir"] == str(px4_dir)
    cfg = (tmp_path / "run" / "drones" / "agent-3.yaml").read_text()
    assert px4.agent_url(result.px4[1]["instance"]) in cfg and "origin:" in cfg
    # the stub's agent carries the same world origin: the stub's georeference is the swarm's
    stub_cfg = (tmp_path / "run" / "drones" / "agent-1.yaml").read_text()
    assert "origin:" in stub_cfg and "udpin://127.0.0.1:" in stub_cfg
    # no false failsafe: no agent lost its link or stopped for a stale pose
    for log in sorted((tmp_path / "run" / "logs").glob("agent-*.log")):
        text = log.read_text()
        assert "failsafe: STOP" not in text and "pose stale" not in text, log.name


def test_an_instance_number_another_px4_takes_first_is_replaced_by_a_free_one(px4_dir, tmp_path,
                                                                               monkeypatch):
    """Two launchers checking at the same moment can both find N free; the one whose PX4
    starts second gets "PX4 server already running" and must start on another number. Here
    another PX4 holds N and the check is made to miss it."""
    require_stack()
    import companion.swarm.launcher as launcher_mod
    from companion.errors import ConfigError
    from companion.swarm.cli import run_swarm
    from companion.swarm.launcher import SwarmOptions
    from companion.swarm.procs import ProcessSupervisor

    build = px4.find_px4_build(px4_dir)
    [n0] = px4.allocate_instances(1, instance_range())
    work = tmp_path / "squatter"
    work.mkdir()
    binary = px4.link_px4_commands(build, tmp_path / "squatter-bin")
    with open(tmp_path / "squatter.log", "w") as log:
        squatter = subprocess.Popen(px4.px4_argv(binary, build, n0), cwd=work, stdout=log,
                                    stderr=subprocess.STDOUT, start_new_session=True,
                                    env=px4.px4_env(GeoOrigin().world_to_global(0, 0) + (489.4,),
                                                    os.environ))
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while not px4.lock_held(n0) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert px4.lock_held(n0)
        real = launcher_mod.allocate_instances
        calls: list[int] = []

        def stale_check(count, instances, **kw):
            calls.append(count)
            return [n0] if len(calls) == 1 else real(count, instances, **kw)

        monkeypatch.setattr(launcher_mod, "allocate_instances", stale_check)
        sup = ProcessSupervisor(grace_s=10.0)
        with pytest.raises(ConfigError, match="flight.altitude_m"):  # stop once PX4 is ready
            run_swarm(SwarmOptions(
                scenario_path=SCENARIOS / "paper-test1-flight.yaml", agents=1,
                run_dir=tmp_path / "run", px4_dir=px4_dir, px4_instances=instance_range(),
                startup_timeout_s=START_TIMEOUT_S,
                config_overrides={0: {"flight": {"altitude_m": -1.0}}}), sup)
        started = [c for c in sup.children if c.name.startswith("px4-")]
        assert [c.name for c in started][0] == f"px4-{n0}" and len(started) == 2, started
        lost, replacement = started
        assert px4.ALREADY_RUNNING_TEXT in Path(lost.log_path).read_text()
        assert px4.READY_TEXT in Path(replacement.log_path).read_text()
        assert replacement.name != lost.name
        assert _wait_gone([c.pid for c in started]) == []
        assert squatter.poll() is None  # not ours to end from the launcher
    finally:
        os.killpg(squatter.pid, signal.SIGTERM)
        try:
            squatter.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(squatter.pid, signal.SIGKILL)
            squatter.wait(timeout=10)
