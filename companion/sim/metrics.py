"""Metrics of a run (DESIGN section 3), for simulated and for flown (SITL) trajectories alike.

``evaluate_trajectory`` judges one trial from its sampled positions; ``summarize`` turns a list
of trials into the JSON object of issue 2 (item 4).
"""

from __future__ import annotations

import math
import statistics
from dataclasses import asdict, dataclass

import numpy as np

#: the window at the end of a run over which the residual speed is measured [s]
REST_WINDOW_S = 1.0


@dataclass(frozen=True)
class TrialMetrics:
    """One trial. Distances in m, times in s, speeds in m/s.

    located: centroid within tolerance of the target at the end AND the swarm at rest (every
        agent's mean speed over the last second <= rest_speed);
    time_to_locate_s: first time from which the centroid stays within tolerance (None if never);
    collision: an agent closer to an obstacle point than obstacle radius + agent radius;
    keepout_entry: an agent inside a virtual box (inside the box's inscribed disc of radius h
        when the boxes' frames are not given: inside the box whatever its rotation);
    agent_collision: two agents closer than twice the agent radius;
    left_room: an agent outside the scenario's boundary (None when there is none).
    """

    located: bool
    time_to_locate_s: float | None
    collision: bool
    keepout_entry: bool
    agent_collision: bool
    min_obstacle_distance_m: float | None
    min_agent_separation_m: float | None
    final_centroid_error_m: float
    residual_speed_mps: float
    left_room: bool | None
    max_boundary_overshoot_m: float | None = None

    def as_dict(self) -> dict:
        return asdict(self)


def _get(obj, path, default=None):
    for name in path.split("."):
        if obj is None:
            return default
        obj = obj.get(name) if isinstance(obj, dict) else getattr(obj, name, None)
    return default if obj is None else obj


def _default(key: str):
    """The declared default of a scenario key, for a scenario-like object that lacks it."""
    from companion.scenario import SCHEMA

    return SCHEMA[key].default


def tolerance_for(scenario, eps_m: float | None) -> float:
    """The tolerance [m] that judges "located", by the scenario's one rule."""
    from companion.scenario import success_tolerance_m

    return success_tolerance_m(_get(scenario, "success.tolerance_m"), eps_m)


def boundary_overshoot(positions: np.ndarray, boundary) -> float:
    """Largest distance [m] any sample lies outside the box ((xlo, xhi), (ylo, yhi)); 0 inside."""
    (xlo, xhi), (ylo, yhi) = boundary
    p = np.asarray(positions, dtype=float)
    ox = np.maximum(np.maximum(xlo - p[..., 0], p[..., 0] - xhi), 0.0)
    oy = np.maximum(np.maximum(ylo - p[..., 1], p[..., 1] - yhi), 0.0)
    return float(np.max(np.hypot(ox, oy))) if p.size else 0.0


def evaluate_trajectory(scenario, times, positions, *, target=None, obstacles=None,
                        obstacle_radii=None, eps_m: float | None = None, in_box=None,
                        min_obstacle_distance=None, min_agent_separation=None,
                        agents=None) -> TrialMetrics:
    """Judge one trial. times (T,) [s]; positions (T, N, 2) [m, world].

    scenario: a ``companion.scenario.Scenario`` (its target, obstacles, agent radius, h,
    boundary, success criteria). target / obstacles (M, 2) / obstacle_radii (M,) override the
    scenario's (perturbed trials). eps_m: [14], the default tolerance. in_box: optional
    per-sample keep-out flags computed in the agents' own box frames (T,) or scalar.
    min_obstacle_distance / min_agent_separation: optional minima computed at a finer time step
    than the samples (the simulator's every-step values), used instead of the samples'.
    agents: indices to judge for left_room (e.g. those applying boundary avoidance).
    """
    t = np.asarray(times, dtype=float)
    p = np.asarray(positions, dtype=float)
    if p.ndim != 3 or p.shape[-1] != 2 or p.shape[0] != t.shape[0] or p.shape[0] == 0:
        raise ValueError(f"positions must be (T, N, 2) with T = len(times) > 0, got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("positions contain non-finite values")
    tgt = np.asarray(target if target is not None else _get(scenario, "signal.target"), dtype=float)
    if obstacles is None:
        obs_specs = _get(scenario, "obstacles", ()) or ()
        obstacles = np.array([o.at if hasattr(o, "at") else o for o in obs_specs], dtype=float).reshape(-1, 2)
        radii = np.array([getattr(o, "radius", 0.1) for o in obs_specs], dtype=float)
    else:
        obstacles = np.asarray(obstacles, dtype=float).reshape(-1, 2)
        radii = (np.full(len(obstacles), float(_get(scenario, "obstacle_radius",
                                                    _default("obstacle_radius"))))
                 if obstacle_radii is None else np.asarray(obstacle_radii, dtype=float))
    if obstacle_radii is not None:
        radii = np.asarray(obstacle_radii, dtype=float)
    agent_r = float(_get(scenario, "agents.agent_radius", _default("agents.agent_radius")))
    h = float(_get(scenario, "avoidance.h", _default("avoidance.h")))
    tol = tolerance_for(scenario, eps_m)
    rest_speed = float(_get(scenario, "success.rest_speed", _default("success.rest_speed")))

    centroid = p.mean(axis=1)
    err = np.linalg.norm(centroid - tgt, axis=1)
    inside = err <= tol
    if inside[-1]:
        outside = np.flatnonzero(~inside)
        first = 0 if outside.size == 0 else outside[-1] + 1
        time_to_locate = float(t[first] - t[0])
    else:
        time_to_locate = None
    # residual speed: mean speed of each agent over the last REST_WINDOW_S, the largest of them
    k0 = int(np.searchsorted(t, t[-1] - REST_WINDOW_S))
    k0 = min(k0, len(t) - 2) if len(t) >= 2 else 0
    if len(t) >= 2 and t[-1] > t[k0]:
        seg = np.linalg.norm(np.diff(p[k0:], axis=0), axis=-1).sum(axis=0)
        residual = float(np.max(seg / (t[-1] - t[k0])))
    else:
        residual = 0.0
    located = bool(inside[-1] and residual <= rest_speed)

    collision = keepout = False
    min_obs = None
    if len(obstacles):
        if min_obstacle_distance is None or in_box is None:
            d = np.linalg.norm(p[:, :, None, :] - obstacles[None, None], axis=-1)  # (T, N, M)
            min_obs = float(d.min())
            collision = bool(np.any(d.min(axis=(0, 1)) < radii + agent_r))
            keepout = bool(np.any(d < h))
        if min_obstacle_distance is not None:  # finer than the samples: trusted as is
            m = float(min_obstacle_distance)
            min_obs = m if min_obs is None else min(min_obs, m)
            collision = collision or m < float(np.min(radii)) + agent_r
    if in_box is not None:
        keepout = keepout or bool(np.any(in_box))
    n = p.shape[1]
    min_sep = None
    if n >= 2:
        if min_agent_separation is not None:
            min_sep = float(min_agent_separation)
        else:
            iu = np.triu_indices(n, 1)
            min_sep = float(np.linalg.norm(p[:, iu[0]] - p[:, iu[1]], axis=-1).min())
    agent_collision = bool(min_sep is not None and min_sep < 2 * agent_r)
    boundary = _get(scenario, "boundary")
    left = overshoot = None
    if boundary is not None:
        box = (tuple(_get(boundary, "x")), tuple(_get(boundary, "y")))
        sel = p if agents is None else p[:, list(agents)]
        overshoot = boundary_overshoot(sel, box)
        left = overshoot > 0.0
    return TrialMetrics(located=located, time_to_locate_s=time_to_locate, collision=collision,
                        keepout_entry=keepout, agent_collision=agent_collision,
                        min_obstacle_distance_m=min_obs, min_agent_separation_m=min_sep,
                        final_centroid_error_m=float(err[-1]), residual_speed_mps=residual,
                        left_room=left, max_boundary_overshoot_m=overshoot)


def summarize(scenario, algorithm: int, trials: list[TrialMetrics], eps_m: float | None) -> dict:
    """The JSON object of issue 2 item 4 (plus a few extra keys)."""
    times = [m.time_to_locate_s for m in trials if m.located and m.time_to_locate_s is not None]
    def _min(vals):
        vals = [v for v in vals if v is not None]
        return min(vals) if vals else None
    def _max(vals):
        vals = [v for v in vals if v is not None]
        return max(vals) if vals else None
    return {
        "scenario": _get(scenario, "name", "scenario"),
        "algorithm": int(algorithm),
        "trials": len(trials),
        "located": sum(m.located for m in trials),
        "collisions": sum(m.collision for m in trials),
        "keepout_entries": sum(m.keepout_entry for m in trials),
        "agent_collisions": sum(m.agent_collision for m in trials),
        "median_time_to_locate_s": statistics.median(times) if times else None,
        "max_final_centroid_error_m": _max(m.final_centroid_error_m for m in trials),
        "min_obstacle_distance_m": _min(m.min_obstacle_distance_m for m in trials),
        "min_agent_separation_m": _min(m.min_agent_separation_m for m in trials),
        "eps_m": eps_m if eps_m is not None and math.isfinite(eps_m) else None,
        "tolerance_m": tolerance_for(scenario, eps_m),
        "left_room": sum(bool(m.left_room) for m in trials),
        "max_residual_speed_mps": _max(m.residual_speed_mps for m in trials),
        "max_boundary_overshoot_m": _max(m.max_boundary_overshoot_m for m in trials),
    }
