"""The lab (Table 6 room, configuration 1 of Figure 28) flown by a mixed swarm: agents 1 and 2
posed by the virtual OptiTrack (NatNet from the SITL world, forwarded to their autopilots as
vision), agents 3 and 4 by autopilot telemetry, while a raw Zenoh session floods the mesh with
malformed and hostile state messages.

One flight, several promises, each its own test: the mixed swarm locates the target without
collision and stays in the room; the mocap agents really flew on mocap; every hostile message
was counted and dropped and the flight went on.
"""

from __future__ import annotations

import pytest

from .conftest import SCENARIOS, failure_context, report, require_stack
from .hostile import Injector, catalogue_cases, hostile_cases

pytestmark = pytest.mark.slow  # whole swarms in flight

LAB = SCENARIOS / "lab-1.yaml"
MIN_SEPARATION_M = 0.25  # two small drones and a margin (issue 2's lab criterion)


@pytest.fixture(scope="module")
def lab_flight(tmp_path_factory):
    require_stack()
    from companion.swarm.cli import run_swarm
    from companion.swarm.launcher import SwarmOptions, TimedAction

    run_dir = tmp_path_factory.mktemp("lab-mixed")
    injectors: list[Injector] = []

    def inject(ctx):
        name = ctx.swarm_name
        endpoints = [p.zenoh_endpoint for p in ctx.plans] + [ctx.ports.observer_endpoint]
        states, commands = catalogue_cases(name, victim=2)
        inj = Injector(endpoints, hostile_cases(name, victim=2, other=3) + states, rounds=20)
        cmd = Injector(endpoints, commands, rounds=20)
        injectors.extend([inj, cmd])
        ctx.notes["injector_threads"] = [inj.start(), cmd.start()]

    result = run_swarm(SwarmOptions(
        scenario_path=LAB, mocap_agents=2, timeout_s=100.0, run_dir=run_dir,
        actions=[TimedAction(1.0, inject, "inject hostile mesh messages", after="offboard")],
    ))
    for thread in result.notes.get("injector_threads", []):
        thread.join(timeout=10)
    return result, injectors


def test_mixed_mocap_and_telemetry_swarm_locates_the_target_in_the_room(lab_flight):
    result, _ = lab_flight
    ctx = failure_context(result)
    m = result.metrics
    assert result.located, ctx
    assert not result.collision and not m.keepout_entry, ctx
    assert not m.left_room, ctx
    assert m.min_agent_separation_m >= MIN_SEPARATION_M, (m, ctx)
    assert result.exit_code == 0 and result.agent_exit_codes == {1: 0, 2: 0, 3: 0, 4: 0}, ctx
    report("lab-1-mixed", start_to_located_s=result.wall_start_to_located_s,
           final_centroid_error_m=m.final_centroid_error_m, residual_speed_mps=m.residual_speed_mps,
           min_agent_separation_m=m.min_agent_separation_m)


def test_mocap_agents_flew_on_the_virtual_optitrack(lab_flight):
    result, _ = lab_flight
    ctx = failure_context(result)
    for aid, pose in ((1, "mocap"), (2, "mocap"), (3, "autopilot"), (4, "autopilot")):
        log = result.logs[f"agent-{aid}"].read_text()
        assert f"pose {pose}" in log, (aid, ctx)
    status = result.notes["sitl_status_at_end"]
    vision = [v["vision_accepted"] for v in status["vehicles"]]  # estimates the stub took
    # mocap agents forward every pose (~ one per control tick); telemetry agents none
    assert vision[0] > 100 and vision[1] > 100 and vision[2:] == [0, 0], (vision, ctx)


def test_hostile_mesh_messages_are_counted_and_dropped_and_the_flight_goes_on(lab_flight):
    result, injectors = lab_flight
    ctx = failure_context(result)
    assert len(injectors) == 2 and not any(i.error for i in injectors), (injectors, ctx)
    states, commands = injectors
    assert sum(states.sent.values()) == 20 * len(states.cases) >= 20 * 25, states.sent
    assert sum(commands.sent.values()) == 20 * len(commands.cases), commands.sent
    stats = result.notes["observer_mesh_stats"]
    for reason, count in states.sent.items():
        assert stats["dropped"].get(reason, 0) >= count, (reason, count, stats)
    for reason, count in commands.sent.items():
        assert stats["commands_dropped"].get(reason, 0) >= count, (reason, count, stats)
    # nothing hostile was accepted as a state: every accepted state came from a real agent
    assert set(result.phases) == {1, 2, 3, 4}, result.phases
    # and the flight went on: located, every agent landed cleanly (first test checks more)
    assert result.located and all(c == 0 for c in result.agent_exit_codes.values()), ctx
    for aid in (1, 2, 3, 4):
        log = result.logs[f"agent-{aid}"].read_text()
        assert "Traceback" not in log, (aid, log[-2000:])
