"""Judging and reporting a SITL flight exactly as `companion sim` judges a simulated trial.

The same metrics (`companion.sim.metrics.evaluate_trajectory`), the same tolerance (the
scenario's, else eps of [14] computed as the simulator computes it), the same summary keys
(`summarize`), the same plots (`companion.sim.plots`, files named as `companion sim` names them).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from companion.scenario import Scenario


def eps_for_scenario(scenario: Scenario) -> float:
    """[14] eps = 2 alpha sqrt(N) / (beta lambda_2), lambda_2 of the scenario's graph at the
    start (all-to-all: N), as `companion.sim.engine.eps_for` computes it."""
    from companion.control import (algebraic_connectivity, all_to_all, convergence_radius,
                                   range_graph)

    p = scenario.control_params()
    n = scenario.agents.count
    if scenario.comms.graph == "all_to_all":
        adj = all_to_all(n)
    else:
        adj = range_graph(np.asarray(scenario.start_positions(), dtype=float), scenario.comms.range_m)
    return float(convergence_radius(p.alpha, p.beta, n, algebraic_connectivity(adj), 1.0))


def fill_unheard(positions: np.ndarray) -> np.ndarray:
    """Replace NaN rows (an agent not heard from yet) by its first known position; an agent
    never heard from at all is placed far away (it cannot collide with anything there)."""
    out = positions.copy()
    for i in range(out.shape[1]):
        col = out[:, i, :]
        ok = np.all(np.isfinite(col), axis=1)
        if not ok.any():
            col[:] = 1e6 + 10.0 * i
            continue
        first = int(np.argmax(ok))
        col[:first] = col[first]
    return out


def evaluate_members(scenario: Scenario, times: np.ndarray, positions: np.ndarray,
                     members: np.ndarray, eps_m: float):
    """The simulator's metrics on the agents still in the formation (`members` (N,) bool).

    Agents killed or landed by a failsafe are left out: the others' centroid is what must
    reach the target. With every agent (or none) counted, this is the plain evaluation."""
    from companion.sim.metrics import evaluate_trajectory

    pos = fill_unheard(positions)
    if members.all() or not members.any():
        return evaluate_trajectory(scenario, times, pos, eps_m=eps_m)
    sub = dataclasses.replace(scenario, agents=dataclasses.replace(
        scenario.agents, count=int(members.sum())))
    return evaluate_trajectory(sub, times, pos[:, members, :], eps_m=eps_m)


def any_collision(scenario: Scenario, times: np.ndarray, positions: np.ndarray, eps_m: float) -> bool:
    """An obstacle collision by ANY agent over the whole flight (members or not)."""
    from companion.sim.metrics import evaluate_trajectory

    return bool(evaluate_trajectory(scenario, times, fill_unheard(positions), eps_m=eps_m).collision)


def dropouts(result) -> list[dict[str, Any]]:
    """The agents the verdict did not count (``result.members`` False at the end of the
    flight), each with why: how its process ended, the last phase it was seen in while the
    flight lasted, and what the launcher's landing of its vehicle found."""
    from companion.swarm.procs import describe_exit

    if result.members is None:
        return []
    landings = result.notes.get("launcher_landings") or {}
    t_end = result.t_flight_end_s
    out = []
    for index, counted in enumerate(result.members):
        if counted:
            continue
        agent = index + 1
        seen = [(t, phase) for t, phase in result.phases.get(agent, [])
                if t is None or t_end is None or t <= t_end]
        code = result.agent_exit_codes.get(agent)
        parts = [describe_exit(code) if code is not None else "still running at the end"]
        if seen:
            t, phase = seen[-1]
            parts.append(f"last seen {phase}" + (f" at t={t:.1f} s" if t is not None else " before the start"))
        else:
            parts.append("never heard on the mesh")
        if code is None or code == 0:
            if seen and seen[-1][1] not in ("landing", "landed"):
                parts.append("its state stopped arriving")
        landing = landings.get(agent)
        if landing is not None:
            parts.append(f"the launcher's landing of its vehicle: {landing['outcome']} ({landing['detail']})")
        out.append({"agent": agent, "why": "; ".join(parts)})
    return out


def summary_dict(result, eps_m: float) -> dict[str, Any]:
    """`companion sim --json`'s object (H1's summarize, plus `file`), and a `swarm` entry."""
    from companion.sim.metrics import summarize

    sc = result.scenario
    summary = dict(summarize(sc, sc.algorithm, [result.metrics], eps_m))
    summary["file"] = sc.path
    # the flight's verdict, which a swarm with PX4 members may reach by its settled centroid
    # (companion.swarm.trajectory.centroid_settled) with agents still hovering about their places
    summary["located"] = int(result.located)
    summary["swarm"] = {
        "agents": sc.agents.count,
        "exit_code": result.exit_code,
        "located": result.located,
        "located_by": result.notes.get("located_by"),
        "collision": result.collision,
        "agent_collision": result.agent_collision,
        "closest_pair": result.notes.get("closest_pair"),
        "launch_to_start_s": _round(result.wall_launch_to_start_s),
        "start_to_offboard_s": _round(result.t_all_offboard_s),
        "start_to_located_s": _round(result.wall_start_to_located_s),
        "launch_to_located_s": _round(result.wall_launch_to_located_s),
        "agents_counted": None if result.members is None else int(result.members.sum()),
        "counted": None if result.members is None else [i + 1 for i, m in enumerate(result.members) if m],
        "dropped_out": dropouts(result),
        "launcher_landings": {str(k): v for k, v in (result.notes.get("launcher_landings") or {}).items()},
        "records_repaired": list(result.notes.get("records_repaired") or []),
        "agent_exit_codes": {str(k): v for k, v in result.agent_exit_codes.items()},
        "run_dir": str(result.run_dir),
        "records": [str(p) for p in result.records],
        # Agents that flew real PX4 SITL: instance, pid, home and PX4's own log, each.
        "px4_dir": None if result.px4_dir is None else str(result.px4_dir),
        "px4": list(result.px4),
        # the same flight's closest approaches on SIH's ground truth (companion.swarm.px4_truth)
        "px4_truth": result.notes.get("px4_truth"),
    }
    return summary


def _round(v: float | None) -> float | None:
    return None if v is None else round(float(v), 2)


def write_plots(result, base: Path, eps_m: float) -> list[str]:
    """The plots `companion sim --plot FILE.png` draws, for the observed SITL tracks:
    FILE.png trajectories, FILE-centroid.png centroid against time, FILE-gradient.png (with
    obstacles) the gradient field of the agent that came closest to one."""
    from companion.sim import plots
    from companion.sim.cli import _field_grid, plot_paths

    sc = result.scenario
    algorithm = sc.algorithm
    times, positions = result.times, fill_unheard(result.positions)
    traj_path, cen_path, grad_path = plot_paths(str(base))
    out = []
    fig = plots.plot_trajectories(sc, [positions],
                                  title=f"{sc.name}: SITL swarm, algorithm {algorithm}")
    out.append(plots.save(fig, traj_path))
    tol = sc.success.tolerance_m or eps_m
    fig = plots.plot_centroid(sc, times, [positions], tolerance_m=tol,
                              title=f"{sc.name}: formation centroid (SITL), algorithm {algorithm}")
    out.append(plots.save(fig, cen_path))
    if sc.obstacles and sc.reference is None:
        agent = plots.closest_agent_to_obstacles(sc, positions)
        X, Y = _field_grid(sc, positions[:, agent])
        GX, GY, ghosts = plots.gradient_field(sc, algorithm, agent, X, Y)
        fig = plots.plot_gradient_field(sc, X, Y, GX, GY, agent=agent, ghosts=ghosts,
                                        title=f"{sc.name}: gradient estimated by agent {agent + 1}, "
                                              f"algorithm {algorithm} (rigid formation)")
        out.append(plots.save(fig, grad_path))
    return out
