"""Thesis test 1 (Figure 9.a / 14.a) flown by six real agent processes against the SITL stub,
compared with the simulator on the same scenario.

What must hold: the target is located with no collision, every agent lands and exits 0 with a
flight record, and the SITL formation centroid follows the simulator's centroid path: within
PATH_TOLERANCE_M of the simulated path (shape, nearest point) and within TIME_TOLERANCE_M at
equal times after the swarm went offboard. The stub flies the scenario's dynamics (single
integrator, no lag) but the loop is closed over MAVLink, Zenoh and two event loops, with the
agents not starting offboard at exactly the same instant. The equal-time comparison therefore
first finds the time shift that best aligns the two paths (reported; at most MAX_SHIFT_S), so
that it measures the path followed, and the skew separately.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from companion.scenario import load_scenario
from companion.swarm.trajectory import best_time_shift, centroid_path, path_distance

from .conftest import failure_context, report, require_stack, thesis_test1

PATH_TOLERANCE_M = 0.35   # max distance from the simulator's centroid path [m] (measured 0.15-0.19)
# At equal mission time (after the best shift) the SITL centroid lags or leads the simulated
# one where the swarm turns around the obstacle: measured max 0.40-0.86 m, mean 0.08-0.18 m.
TIME_TOLERANCE_M = 1.0       # max distance at equal mission time [m]
TIME_MEAN_TOLERANCE_M = 0.25  # mean distance at equal mission time [m]
MAX_SHIFT_S = 1.0         # ...and that shift [s] (agents go offboard up to ~1 s apart)


def simulated_centroid(scenario):
    """The simulator's centroid path for the scenario as flown (no Monte Carlo perturbation)."""
    from companion.sim.engine import simulate

    sc = dataclasses.replace(scenario, sim=dataclasses.replace(scenario.sim, perturbation=0.0, trials=1))
    res = simulate(sc, trials=1, seed=0)
    times = np.asarray(res.times, dtype=float)
    positions = np.asarray(res.positions[0] if np.ndim(res.positions) == 4 or isinstance(res.positions, list)
                           else res.positions, dtype=float)
    return times, centroid_path(positions)


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_thesis_test1_six_agents_locate_the_target_like_the_simulator(tmp_path):
    require_stack("companion.sim.engine")
    from companion.swarm.cli import run_swarm, summary_dict
    from companion.swarm.launcher import SwarmOptions

    scenario_path = thesis_test1(tmp_path)
    result = run_swarm(SwarmOptions(scenario_path=scenario_path, timeout_s=90.0,
                                    run_dir=tmp_path / "run"))
    ctx = failure_context(result)
    assert result.located, ctx
    assert not result.collision, ctx
    # (no agent-collision check: chapter 2's law has no agent-to-agent avoidance, and its
    # agents merge in the simulator too; the flown default with the safety suite is checked in
    # test_swarm_load.py. A merge is a collision all the same: the exit code says so.)
    assert result.exit_code == (1 if result.agent_collision else 0), ctx
    assert result.agent_exit_codes == {i: 0 for i in range(1, 7)}, ctx
    for aid in range(1, 7):  # every agent landed and disarmed (its own journal says so)
        assert "landed and disarmed" in result.logs[f"agent-{aid}"].read_text(), ctx
    assert len([p for p in result.records if p.suffix == ".mcap" and p.stat().st_size > 0]) == 6, ctx

    summary = summary_dict(result, result.eps_m)
    assert summary["located"] == 1 and summary["collisions"] == 0 and summary["trials"] == 1

    # Centroid path against the simulator, from the moment every agent flies offboard.
    scenario = load_scenario(scenario_path)
    t0 = result.t_all_offboard_s
    assert t0 is not None, ctx
    keep = result.times >= t0
    sitl_t = result.times[keep] - t0
    sitl_c = centroid_path(result.positions[keep])
    sim_t, sim_c = simulated_centroid(scenario)
    unshifted = path_distance(sitl_t, sitl_c, sim_t, sim_c)
    shift = best_time_shift(sitl_t, sitl_c, sim_t, sim_c)
    d = path_distance(sitl_t, sitl_c, sim_t, sim_c, shift_s=shift)
    report("thesis-test1", start_to_located_s=result.wall_start_to_located_s,
           launch_to_located_s=result.wall_launch_to_located_s,
           offboard_at_s=t0, path_max_m=d.path_max_m, path_mean_m=d.path_mean_m,
           time_max_m=d.time_max_m, time_mean_m=d.time_mean_m, shift_s=shift,
           unshifted_time_max_m=unshifted.time_max_m, unshifted_time_mean_m=unshifted.time_mean_m,
           final_centroid_error_m=result.metrics.final_centroid_error_m)
    assert d.path_max_m <= PATH_TOLERANCE_M, (d, ctx)
    assert abs(shift) <= MAX_SHIFT_S, (shift, d)
    assert d.time_max_m <= TIME_TOLERANCE_M, (d, ctx)
    assert d.time_mean_m <= TIME_MEAN_TOLERANCE_M, (d, ctx)
