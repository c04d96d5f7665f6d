"""`companion swarm` as a user runs it: the real command line, its JSON, its plots, its exit
code, and its clean-up when the user presses Ctrl-C in the middle of a flight."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from .conftest import REPO, processes_mentioning as _processes_mentioning, require_stack, thesis_test1

PY = sys.executable
SIM_KEYS = ("scenario", "algorithm", "trials", "located", "collisions", "keepout_entries",
            "agent_collisions", "median_time_to_locate_s", "max_final_centroid_error_m",
            "min_obstacle_distance_m", "min_agent_separation_m", "eps_m")


def _start(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen([PY, "-m", "companion", "swarm", *args], cwd=REPO, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)


def _kill(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


@pytest.mark.slow
@pytest.mark.timeout(200)
def test_swarm_command_prints_the_simulator_summary_and_writes_its_plots(tmp_path):
    require_stack()
    run_dir = tmp_path / "run"
    plot = tmp_path / "swarm.png"
    proc = _start([str(thesis_test1(tmp_path)), "--agents", "3", "--timeout", "60",
                   "--json", "--plot", str(plot), "--run-dir", str(run_dir)])
    try:
        out, err = proc.communicate(timeout=180)
    finally:
        _kill(proc)
    assert proc.returncode == 0, err[-3000:]
    lines = [line for line in out.splitlines() if line.strip()]
    assert len(lines) == 1, out  # exactly one JSON object on stdout; the table went to stderr
    summary = json.loads(lines[0])
    for key in SIM_KEYS:
        assert key in summary, key
    assert summary["scenario"] == "paper-test1-3agents" and summary["trials"] == 1
    assert summary["located"] == 1 and summary["collisions"] == 0
    assert summary["swarm"]["agents"] == 3 and summary["swarm"]["start_to_located_s"] > 0
    assert len(summary["swarm"]["records"]) == 3
    for p in (plot, tmp_path / "swarm-centroid.png", tmp_path / "swarm-gradient.png"):
        assert p.is_file() and p.stat().st_size > 10_000, p
    assert "[swarm]" in err and "target located" in err
    assert not _processes_mentioning(str(run_dir))


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_ctrl_c_in_flight_lands_and_ends_every_process(tmp_path):
    require_stack()
    run_dir = tmp_path / "run"
    proc = _start([str(thesis_test1(tmp_path)), "--agents", "2", "--timeout", "60",
                   "--run-dir", str(run_dir)])
    try:
        deadline = time.monotonic() + 60
        seen = ""
        while "every agent flying offboard" not in seen:
            line = proc.stderr.readline()
            assert line and time.monotonic() < deadline, seen[-2000:]
            seen += line
        ours = _processes_mentioning(str(run_dir))
        assert len(ours) >= 3, ours  # the world and two agents are running
        os.kill(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 130, (out, err[-2000:])
        assert "interrupted" in err
        assert not _processes_mentioning(str(run_dir))
    finally:
        _kill(proc)
    for aid in (1, 2):  # SIGTERM from the launcher: each agent landed before exiting
        log = (run_dir / "logs" / f"agent-{aid}.log").read_text()
        assert "landed and disarmed" in log, log[-2000:]
