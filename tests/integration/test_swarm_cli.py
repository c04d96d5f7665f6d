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

from .conftest import (REPO, SCENARIOS, processes_mentioning as _processes_mentioning, report,
                       require_stack, thesis_test1)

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
    # the flown default (with the safety suite): chapter 2's law alone lets agents merge, which
    # is an agent collision and exit 1
    proc = _start([str(SCENARIOS / "paper-test1-flight.yaml"), "--agents", "3", "--timeout", "60",
                   "--json", "--plot", str(plot), "--run-dir", str(run_dir)])
    try:
        out, err = proc.communicate(timeout=180)
    finally:
        _kill(proc)
    assert proc.returncode == 0, (out[-3000:], err[-3000:])
    lines = [line for line in out.splitlines() if line.strip()]
    assert len(lines) == 1, out  # exactly one JSON object on stdout; the table went to stderr
    summary = json.loads(lines[0])
    for key in SIM_KEYS:
        assert key in summary, key
    assert summary["scenario"] == "paper-test1-flight-3agents" and summary["trials"] == 1
    assert summary["located"] == 1 and summary["collisions"] == 0
    assert summary["swarm"]["agents"] == 3 and summary["swarm"]["start_to_located_s"] > 0
    assert len(summary["swarm"]["records"]) == 3
    for p in (plot, tmp_path / "swarm-centroid.png", tmp_path / "swarm-gradient.png"):
        assert p.is_file() and p.stat().st_size > 10_000, p
    assert "[swarm]" in err and "target located" in err
    assert not _processes_mentioning(str(run_dir))


def _far_target(tmp_path):
    """Thesis test 1 with its target far away: the swarm is still flying when the test is done
    with it (it would locate the shipped target about as soon as the kill is handled)."""
    path = thesis_test1(tmp_path)
    text = path.read_text(encoding="utf-8")
    assert "target: [6.0, 0.0]" in text
    path.write_text(text.replace("target: [6.0, 0.0]", "target: [100.0, 0.0]"), encoding="utf-8")
    return path


def _stub_status(run_dir) -> dict:
    """The stub's own truth (its control port, from its ready line in its log)."""
    from sitl.faults import query_status
    from companion.swarm.procs import parse_ready_line

    for line in (run_dir / "logs" / "sitl.log").read_text().splitlines():
        ready = parse_ready_line(line)
        if ready:
            return query_status(int(ready["control_port"]))
    raise AssertionError("no ready line in the stub's log")


@pytest.mark.slow
@pytest.mark.timeout(150)
def test_a_killed_agent_is_landed_by_the_launcher_and_ctrl_c_lands_every_other(tmp_path):
    """Three agents: agent 3 is SIGKILLed in flight, and the launcher lands its vehicle through
    the stub (the stub's own state shows it down); then Ctrl-C: agents 1 and 2 land on the
    launcher's SIGTERM, within its grace period, and every process ends."""
    require_stack()
    run_dir = tmp_path / "run"
    proc = _start([str(_far_target(tmp_path)), "--agents", "3", "--timeout", "60",
                   "--run-dir", str(run_dir)])

    def read_until(text: str, seconds: float) -> str:
        nonlocal seen
        deadline = time.monotonic() + seconds
        while text not in seen:
            line = proc.stderr.readline()
            assert line and time.monotonic() < deadline, (text, seen[-3000:])
            seen += line
        return seen

    seen = ""
    try:
        read_until("every agent flying offboard", 90)
        ours = _processes_mentioning(str(run_dir))
        assert len(ours) >= 4, ours  # the world and three agents are running
        [agent3] = [pid for pid, cmd in ours if "agent-3.yaml" in cmd]
        os.killpg(agent3, signal.SIGKILL)
        t_kill = time.monotonic()
        read_until("the launcher's landing of agent 3's vehicle", 40)
        kill_to_landed_s = time.monotonic() - t_kill
        landed_line = [x for x in seen.splitlines() if "the launcher's landing of agent 3's vehicle" in x][0]
        assert "vehicle: landed" in landed_line, landed_line
        truth = _stub_status(run_dir)["vehicles"][2]
        assert truth["on_ground"] or not truth["armed"], truth
        with open(f"/proc/{proc.pid}/status") as f:
            sig_masks = [x.strip() for x in f if x.startswith(("SigIgn", "SigCgt", "SigBlk"))]
        t_int = time.monotonic()
        os.kill(proc.pid, signal.SIGINT)
        try:
            out, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            raise AssertionError(("no exit within 60 s of Ctrl-C", sig_masks)) from None
        ended_s = time.monotonic() - t_int
        said = [x for x in seen.splitlines() if x.startswith("[swarm]") and " t=" not in x[:20]]
        assert proc.returncode == 130, (kill_to_landed_s, sig_masks, said, out, err[-2000:])
        assert "interrupted" in err
        assert not _processes_mentioning(str(run_dir))
    finally:
        _kill(proc)
    from companion.swarm.cli import AGENT_LAND_GRACE_S

    report("launcher-lands-a-killed-agent", kill_to_landed_line_s=kill_to_landed_s, ctrl_c_to_exit_s=ended_s)
    assert ended_s < AGENT_LAND_GRACE_S, ended_s  # nobody waited for the SIGKILL
    for aid in (1, 2):  # SIGTERM from the launcher: each agent landed before exiting
        log = (run_dir / "logs" / f"agent-{aid}.log").read_text()
        assert "landed and disarmed" in log, log[-2000:]
    # every record reads with the standard MCAP reader: the two that ended on Ctrl-C were
    # finished by their agents, the killed one was repaired by the launcher
    from mcap.reader import make_reader

    unfinished = [x for x in err.splitlines() if "was not finished by its agent" in x]
    assert len(unfinished) == 1 and "agent3" in unfinished[0] and ": repaired," in unfinished[0], unfinished
    records = sorted((run_dir / "records").rglob("*.mcap"))
    assert len(records) == 3, records
    for path in records:
        with open(path, "rb") as f:
            reader = make_reader(f)
            topics = {c.topic for _, c, _ in reader.iter_messages()}
        assert "/agent/event" in topics, (path, topics)
        if "agent3" not in path.name:
            assert "/agent/tick" in topics, (path, topics)
