"""The README's main command, `companion swarm` with its default scenario (thesis test 1 as
flown, six agents), in the two worlds a real flight lives in:

- vehicles that answer late: every stub vehicle takes a velocity command 0.3 s late and
  follows it with a 0.2 s lag (what a real multicopter and its radio do);
- a busy machine: the unchanged default while two CPU hogs of ordinary priority run, one per
  core of a 2-core runner (the six agents and the stub already fill it).

What must hold in both: the target is located with no collision, every agent lands and exits
0, and no agent's journal shows a failsafe acting (in a flight where nothing failed, any
failsafe is a false one: the link, the pose and the loop were only late).
"""

from __future__ import annotations

import pytest

from .conftest import (assert_no_agent_collision, busy_while, failure_context, false_failsafes,
                       load_average, report, require_stack, truth_min_separation, wait_for_load)

COMMAND_DELAY_S = 0.3
LAG_S = 0.2
MISSION_S = 90.0   # as the thesis test-1 flight: an idle machine locates in well under half of it


def _assert_clean_flight(result) -> None:
    ctx = failure_context(result)
    falses = false_failsafes(result)
    assert not falses, (falses, ctx)
    assert result.located, ctx
    assert not result.collision, ctx
    assert_no_agent_collision(result, ctx)
    assert result.agent_exit_codes == {i: 0 for i in range(1, 7)}, ctx
    for aid in range(1, 7):
        assert "landed and disarmed" in result.logs[f"agent-{aid}"].read_text(), ctx


def _measured(name: str, result, **extra) -> None:
    m = result.metrics
    report(name, located=result.located, collision=result.collision,
           start_to_located_s=result.wall_start_to_located_s,
           final_centroid_error_m=None if m is None else m.final_centroid_error_m,
           min_agent_separation_m=None if m is None else m.min_agent_separation_m,
           truth_min_separation_m=truth_min_separation(result),
           sitl_world=(result.notes.get("sitl_status_at_end") or {}).get("world"), **extra)




@pytest.mark.slow
@pytest.mark.timeout(300)
def test_default_swarm_locates_with_vehicles_that_answer_late(tmp_path):
    require_stack()
    from companion.swarm.cli import run_swarm
    from companion.swarm.launcher import SwarmOptions

    result = run_swarm(SwarmOptions(
        run_dir=tmp_path / "run", timeout_s=MISSION_S,
        sitl_args=["--delay-s", str(COMMAND_DELAY_S), "--lag-s", str(LAG_S)]))
    _measured("default-swarm-delayed-vehicles", result, command_delay_s=COMMAND_DELAY_S, lag_s=LAG_S,
              load_average=load_average())
    _assert_clean_flight(result)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_default_swarm_locates_on_a_busy_machine(tmp_path, cpu_hogs):
    require_stack()
    from companion.swarm.cli import run_swarm
    from companion.swarm.launcher import SwarmOptions

    wait_for_load(cpu_hogs)
    result = run_swarm(SwarmOptions(run_dir=tmp_path / "run", timeout_s=MISSION_S))
    loaded = busy_while(cpu_hogs)
    _measured("default-swarm-cpu-hogs", result, hogs=len(cpu_hogs), load_average=load_average())
    assert loaded, "a hog ended before the flight did: the load was not there throughout"
    _assert_clean_flight(result)
