"""Faults in flight, thesis test 1 with six agents (agents 1 and 2 posed by the virtual
OptiTrack, the rest by telemetry):

- agent 6's process is SIGKILLed mid-flight;
- agent 4's control loop is frozen (SIGUSR1 with COMPANION_FAULT_INJECTION=1: the agent blocks
  its own event loop for FREEZE_S seconds, while MAVSDK keeps re-sending its last setpoint);
- agent 2's mocap body stops (SITL fault stop_mocap: tracking-valid bit cleared).

The three faulty agents hold formation slots 1, 3 and 5: the survivors (slots 0, 2, 4: agent 1
on mocap, agents 3 and 5 on telemetry) form an equilateral triangle. With normalised gradients
the swarm comes to rest where the agents' unit gradients cancel, which for an asymmetric set
of survivors is not their centroid (measured ~0.27 m off with slots 1, 2, 3 left, against
eps 0.29 m); for a symmetric set it is.

One flight, each promise its own test. What the vehicles do is read from the SITL world's own
state (its control port), not from what the agents say about themselves.
"""

from __future__ import annotations

import asyncio
import math
import os
import signal
import time

import pytest

from .conftest import failure_context, report, require_stack, thesis_test1

pytestmark = pytest.mark.slow  # whole swarms in flight

FREEZE_S = 4.0             # how long agent 5's event loop is blocked
FROZEN_STOP_WITHIN_S = 0.9  # at rest within this [s]: the watchdog's timeout, then braking from cruise
REST_MPS = 0.05             # "at rest": horizontal speed below this [m/s]
MOVING_MPS = 0.3            # the frozen vehicle must have been moving before (else vacuous)
HOLD_WITHIN_S = 1.6         # a vehicle whose pose went stale is held within this [s]: the stale
                            # limit on the agent's awake clock, a tick, then braking from cruise
# ...and starts landing this long after its pose stopped [s]: 2 s of the agent's own awake time
# (failsafe.AwakeAge), which on a machine at load 8 runs slower than the wall clock
LAND_AFTER_S = (2.0, 9.0)
MIN_SAMPLES = 8             # SITL status samples a window needs to show anything
SAMPLE_GAP_S = 0.6          # the longest a busy test process may leave between two samples [s]


def _speed(v) -> float:
    return math.hypot(v["velocity"][0], v["velocity"][1])


async def _sample(ctx, vehicle: int, seconds: float, into: list) -> None:
    """SITL truth for one vehicle at ~20 Hz: (time since call [s], speed [m/s], status)."""
    from sitl.faults import query_status

    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        try:
            st = await asyncio.to_thread(query_status, int(ctx.ready["control_port"]), timeout_s=0.5)
            v = st["vehicles"][vehicle]
            into.append((time.monotonic() - t0, _speed(v), v))
        except Exception as exc:  # keep sampling; the test judges the samples it has
            into.append((time.monotonic() - t0, math.nan, {"error": repr(exc)}))
        await asyncio.sleep(0.05)


@pytest.fixture(scope="module")
def fault_flight(tmp_path_factory):
    require_stack()
    from sitl.faults import send_fault

    from companion.swarm.cli import run_swarm
    from companion.swarm.launcher import SwarmOptions, TimedAction

    frozen: list = []
    mocap_stopped: list = []
    marks: dict[str, float] = {}

    async def freeze_agent4(ctx):
        before: list = []
        await _sample(ctx, 3, 0.3, before)
        marks["freeze_speed_before"] = max(s for _, s, _ in before)
        os.kill(ctx.agents[3].pid, signal.SIGUSR1)
        marks["freeze_at"] = ctx.mission_time()
        await _sample(ctx, 3, FREEZE_S - 0.5, frozen)

    def kill_agent6(ctx):
        marks["kill_at"] = ctx.mission_time()
        ctx.agents[5].signal_group(signal.SIGKILL)

    async def stop_mocap_agent2(ctx):
        await asyncio.to_thread(send_fault, int(ctx.ready["control_port"]), 1, "stop_mocap")
        marks["mocap_stop_at"] = ctx.mission_time()
        await _sample(ctx, 1, 12.0, mocap_stopped)

    work = tmp_path_factory.mktemp("faults")
    result = run_swarm(SwarmOptions(
        scenario_path=thesis_test1(work), mocap_agents=2, timeout_s=90.0,
        run_dir=work / "run", stop_when_located=True,
        agent_env={3: {"COMPANION_FAULT_INJECTION": "1", "COMPANION_FREEZE_S": str(FREEZE_S)}},
        actions=[
            # early: each fault's reaction (for the freeze: the watchdog's landing; for the lost
            # pose: the hold, the landing, the touchdown) must be over before the others locate
            # and the flight ends; by 0.8 s the swarm cruises, so the freeze catches a moving
            # vehicle
            TimedAction(0.8, freeze_agent4, "freeze agent 4's control loop", after="offboard"),
            TimedAction(1.0, kill_agent6, "SIGKILL agent 6", after="offboard"),
            TimedAction(1.2, stop_mocap_agent2, "stop agent 2's mocap body", after="offboard"),
        ],
    ))
    return result, marks, frozen, mocap_stopped


def test_the_others_still_locate_the_target_after_a_kill_a_freeze_and_a_lost_pose(fault_flight):
    result, marks, _, _ = fault_flight
    ctx = failure_context(result)
    assert {"kill_at", "freeze_at", "mocap_stop_at"} <= set(marks), (marks, ctx)
    assert result.located and not result.collision, ctx
    assert result.agent_exit_codes[6] == -signal.SIGKILL, ctx
    assert result.members.tolist() == [True, False, True, False, True, False], (result.members, ctx)
    assert all(result.agent_exit_codes[a] == 0 for a in (1, 3, 5)), ctx
    report("faults", start_to_located_s=result.wall_start_to_located_s,
           agents_counted=int(result.members.sum()),
           final_centroid_error_m=result.metrics.final_centroid_error_m)


def test_a_frozen_control_loop_stops_its_vehicle(fault_flight):
    """The agent's watchdog thread commands zero velocity within a few periods, then (the
    stall lasting) lands the vehicle; until that landing the vehicle must not move."""
    result, marks, frozen, _ = fault_flight
    ctx = failure_context(result)
    assert marks.get("freeze_speed_before", 0.0) >= MOVING_MPS, (marks, ctx)  # else proves nothing
    # The sampler runs in the test process, which a busy machine slows as much as anything
    # else: ask for samples across the window, not for a sampling rate.
    assert len(frozen) >= MIN_SAMPLES, frozen
    at_rest = [t for t, s, _ in frozen if s < REST_MPS]
    assert at_rest, frozen
    stopped_after = at_rest[0]
    landing = [t for t, _, v in frozen if v.get("mode") == "LAND"]
    land_at = landing[0] if landing else math.inf
    held = [(t, s) for t, s, _ in frozen if FROZEN_STOP_WITHIN_S <= t < land_at]
    report("frozen-loop", stopped_within_s=stopped_after,
           max_speed_while_held_mps=max(s for _, s in held), land_after_s=land_at)
    # At rest by FROZEN_STOP_WITHIN_S: every sample from then on shows it. (How soon after it
    # the first sample comes is the test process's own scheduling, not the vehicle's: a busy
    # machine starves the sampler as much as anything else.)
    after = [(t, s) for t, s, _ in frozen if t >= FROZEN_STOP_WITHIN_S]
    assert after and after[0][1] < REST_MPS, frozen[:15]
    assert len(held) >= MIN_SAMPLES and all(s < REST_MPS for _, s in held), held  # stays stopped
    assert held[-1][0] >= min(land_at, FREEZE_S - 0.5) - SAMPLE_GAP_S, held     # ...all the way
    log = result.logs["agent-4"].read_text()
    assert "stalled" in log, log[-3000:]


def test_an_agent_that_loses_its_mocap_pose_holds_then_lands(fault_flight):
    result, marks, _, samples = fault_flight
    ctx = failure_context(result)
    assert samples, ctx
    held = [t for t, s, v in samples if s < REST_MPS]
    assert held and held[0] <= HOLD_WITHIN_S, samples[:30]
    phases = result.phases[2]
    stop_t = marks["mocap_stop_at"]
    landing = [t for t, p in phases if p == "landing" and t is not None and t >= stop_t]
    assert landing, phases
    land_delay = landing[0] - stop_t
    report("mocap-stop", held_within_s=held[0], landing_after_s=land_delay)
    assert LAND_AFTER_S[0] <= land_delay <= LAND_AFTER_S[1], (land_delay, phases)
    # held in between: no horizontal motion from the hold until the landing began
    between = [s for t, s, _ in samples if HOLD_WITHIN_S <= t <= land_delay - 0.2]
    assert between and max(between) < REST_MPS, samples
    assert "landed and disarmed" in result.logs["agent-2"].read_text(), ctx
    assert any(v.get("on_ground") for t, _, v in samples if t > land_delay), samples[-5:]  # touched down
    assert result.agent_exit_codes[2] == 1  # a failsafe landing is not a clean exit
