"""What the launcher tells the user about agents that dropped out: the summary names each and
why, the verdict says whom it counted. Pure functions on a result, no flight."""

from __future__ import annotations

import signal
from types import SimpleNamespace

import numpy as np

from companion.swarm.procs import describe_exit
from companion.swarm.summary import dropouts


def _result(**kw):
    base = dict(
        members=np.array([True, False, True, False]),
        agent_exit_codes={1: 0, 2: -signal.SIGKILL, 3: 0, 4: 1},
        phases={1: [(None, "ready"), (0.5, "offboard"), (20.0, "landing")],
                2: [(None, "ready"), (0.5, "offboard"), (21.0, "landing")],   # after the end: not counted
                3: [(None, "ready"), (0.5, "offboard")],
                4: [(None, "ready"), (0.5, "offboard"), (6.0, "holding"), (8.0, "landing"), (11.0, "landed")]},
        notes={"launcher_landings": {2: {"outcome": "landed", "detail": "on the ground", "seconds": 2.7},
                                     4: {"outcome": "on the ground", "detail": "disarmed", "seconds": 0.4}}},
        t_flight_end_s=15.0,
    )
    base.update(kw)
    return SimpleNamespace(**base)


def test_exits_are_told_in_words():
    assert describe_exit(None) == "running"
    assert describe_exit(0) == "exited with code 0"
    assert describe_exit(1) == "exited with code 1"
    assert describe_exit(-signal.SIGKILL) == "killed by SIGKILL"


def test_every_agent_left_out_of_the_verdict_is_named_with_why():
    out = dropouts(_result())
    assert [d["agent"] for d in out] == [2, 4]
    killed, failsafe = out[0]["why"], out[1]["why"]
    assert killed.startswith("killed by SIGKILL; last seen offboard at t=0.5 s")   # not its later 'landing'
    assert "the launcher's landing of its vehicle: landed (on the ground)" in killed
    assert failsafe.startswith("exited with code 1; last seen landed at t=11.0 s")
    assert "on the ground (disarmed)" in failsafe


def test_an_agent_whose_state_stopped_arriving_is_said_so():
    out = dropouts(_result(members=np.array([True, True, False, True]),
                           agent_exit_codes={1: 0, 2: 0, 3: None, 4: 0}, notes={}))
    assert out == [{"agent": 3, "why": "still running at the end; last seen offboard at t=0.5 s; "
                                      "its state stopped arriving"}]


def test_the_human_summary_says_whom_the_verdict_counted(capsys):
    from companion.swarm.cli import print_human

    metrics = SimpleNamespace(final_centroid_error_m=0.05, residual_speed_mps=0.01,
                              min_obstacle_distance_m=0.4, min_agent_separation_m=0.3)
    result = SimpleNamespace(
        scenario=SimpleNamespace(name="paper-test1", agents=SimpleNamespace(count=4), algorithm=2),
        metrics=metrics, located=True, collision=False, agent_collision=False, px4=[], wall_start_to_located_s=None,
        run_dir="/tmp/run", notes={})
    summary = {"eps_m": 0.29, "swarm": {"counted": [1, 3], "dropped_out": dropouts(_result())}}
    print_human(result, summary)
    out = capsys.readouterr().out.splitlines()
    assert out[0] == ("paper-test1: 4 SITL agents, algorithm 2: LOCATED, "
                      "judged on the 2 that flew to the end (1, 3)")
    assert out[1].startswith("  dropped out: agent 2: killed by SIGKILL")
    assert out[2].startswith("  dropped out: agent 4: exited with code 1")
