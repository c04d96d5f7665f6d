"""A bad config stops everything before anything is armed, with a message naming file and key."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from .conftest import REPO, SCENARIOS, processes_mentioning, require_stack

PY = sys.executable


def _companion(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    proc = subprocess.Popen([PY, "-m", "companion", *args], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    finally:
        try:
            os.killpg(proc.pid, 9)
        except ProcessLookupError:
            pass
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def test_swarm_with_a_bad_scenario_exits_2_and_starts_nothing(tmp_path):
    bad = tmp_path / "bad.yaml"
    text = (SCENARIOS / "paper-test1.yaml").read_text().replace("radius: 0.5", "radius: -0.5")
    assert text != (SCENARIOS / "paper-test1.yaml").read_text()
    bad.write_text(text)
    run_dir = tmp_path / "run"
    t0 = time.monotonic()
    done = _companion("swarm", str(bad), "--run-dir", str(run_dir))
    assert done.returncode == 2, done
    line = done.stderr.strip().splitlines()[-1]
    assert line.startswith(f"{bad}: agents.radius: "), done.stderr
    assert not (run_dir / "logs").exists()  # no process was started
    assert time.monotonic() - t0 < 20


@pytest.mark.slow  # starts a swarm: the stub world and three agent processes
def test_swarm_stops_when_an_agent_refuses_its_config_and_nothing_is_armed(tmp_path):
    """The launcher's own validation is switched off so that the agent itself must refuse
    the config; the other agents wait at their start barrier, unarmed, and are stopped."""
    require_stack()
    from sitl.faults import query_status

    from companion.swarm.cli import run_swarm
    from companion.swarm.launcher import LaunchError, SwarmOptions

    armed_seen: list[dict] = []
    polls: list[int] = []
    stop = threading.Event()

    def watch_sitl(ctx):
        def poll():
            while not stop.is_set() and ctx.sitl.alive:
                try:
                    status = query_status(ctx.ready["control_port"], timeout_s=0.5)
                except Exception:
                    continue
                polls.append(1)
                armed_seen.extend(v for v in status["vehicles"] if v["armed"])
                time.sleep(0.1)
        threading.Thread(target=poll, daemon=True).start()

    opts = SwarmOptions(
        scenario_path=SCENARIOS / "paper-test1.yaml", agents=3, run_dir=tmp_path,
        startup_timeout_s=60.0, validate_configs=False, on_agents_started=watch_sitl,
        config_overrides={1: {"failsafe": {"pose_stale_hold": 0.5}}},  # misspelt key
    )
    try:
        with pytest.raises(LaunchError) as err:
            run_swarm(opts)
    finally:
        stop.set()
    assert err.value.exit_code == 2
    message = str(err.value)
    assert "agent-2" in message and "exited with code 2" in message
    assert f"{tmp_path / 'drones' / 'agent-2.yaml'}: failsafe.pose_stale_hold: unknown key" in message
    assert polls, "the SITL status was never read: the 'nothing armed' check saw nothing"
    assert not processes_mentioning(str(tmp_path)), "the world or an agent outlived the launcher"
    assert not armed_seen, armed_seen


def test_agent_with_a_bad_drone_config_exits_2_without_touching_the_autopilot(tmp_path):
    """`companion run` on a bad file: exit 2, one line FILE: KEY: PROBLEM, and the vehicle's
    refusal comes at load time, before any connection attempt."""
    require_stack()
    cfg = tmp_path / "bad-drone.yaml"
    cfg.write_text(
        "agent: {id: 1, slot: 0}\n"
        "swarm: {name: badcfg, members: [1]}\n"
        f"scenario: {SCENARIOS / 'paper-test1.yaml'}\n"
        "autopilot: {url: 'udpin://127.0.0.1:1', system_id: 1}\n"
        "pose: {source: autopilot, origin: {lat_deg: 47.397742, lon_deg: 8.545594}}\n"
        "mesh: {listen: ['tcp/127.0.0.1:1']}\n"
        "flight: {altitude_m: 150.0}\n"  # out of range
    )
    t0 = time.monotonic()
    done = _companion("run", "--config", str(cfg), timeout=30)
    assert done.returncode == 2, done
    assert done.stderr.strip().splitlines()[-1].endswith(
        f"{cfg}: flight.altitude_m: must be in [0.2, 100.0], got 150.0"), done.stderr
    assert time.monotonic() - t0 < 15  # refused at load, not after a connect timeout
