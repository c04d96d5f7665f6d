"""The swarm's observed trajectories, sampled on a fixed clock from the mesh's state messages.

Agents publish their own positions at their control rate, asynchronously; the metrics and
plots of the simulator want arrays `times (T,)` and `positions (T, N, 2)` [s, m; world
frame]. `TrackRecorder` keeps each agent's latest position (by local receive time) and
samples all of them together every `period_s` (sample and hold). An agent that has not
reported yet is NaN; an agent that is gone keeps its last position (where it landed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class TrackRecorder:
    agent_ids: tuple[str, ...]
    _latest: dict[str, tuple[float, float]] = field(default_factory=dict)
    _times: list[float] = field(default_factory=list)
    _rows: list[np.ndarray] = field(default_factory=list)

    def update(self, agent_id: str, x: float, y: float) -> None:
        """Latest world position [m] of one agent; non-finite values are ignored."""
        if agent_id in self.agent_ids and math.isfinite(x) and math.isfinite(y):
            self._latest[agent_id] = (float(x), float(y))

    def latest(self) -> np.ndarray:
        """(N, 2) latest positions, NaN rows for agents never heard from."""
        out = np.full((len(self.agent_ids), 2), np.nan)
        for i, a in enumerate(self.agent_ids):
            if a in self._latest:
                out[i] = self._latest[a]
        return out

    def sample(self, t: float) -> None:
        """Record everyone's latest position at mission time `t` [s]."""
        if self._times and t <= self._times[-1]:
            return
        self._times.append(float(t))
        self._rows.append(self.latest())

    def __len__(self) -> int:
        return len(self._times)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """times (T,) [s], positions (T, N, 2) [m]."""
        if not self._times:
            return np.zeros(0), np.zeros((0, len(self.agent_ids), 2))
        return np.asarray(self._times), np.stack(self._rows)


def centroid_path(positions: np.ndarray, members: np.ndarray | None = None) -> np.ndarray:
    """(T, 2) formation centroid [m]; `members` (N,) bool selects the agents counted."""
    pos = positions if members is None else positions[:, members, :]
    with np.errstate(invalid="ignore"):
        return np.nanmean(pos, axis=1) if pos.shape[1] else np.full((len(pos), 2), np.nan)


def centroid_speed(times: np.ndarray, centroid: np.ndarray, window_s: float = 1.0) -> float:
    """Mean speed of the centroid [m/s] over the last `window_s` seconds (nan if too short)."""
    if len(times) < 2:
        return math.nan
    start = int(np.searchsorted(times, times[-1] - window_s))
    start = min(start, len(times) - 2)
    dt = times[-1] - times[start]
    if dt <= 0:
        return math.nan
    return float(np.linalg.norm(centroid[-1] - centroid[start]) / dt)


def centroid_settled(times: np.ndarray, centroid: np.ndarray, target, tolerance_m: float,
                     rest_speed: float, window_s: float) -> bool:
    """The swarm has stopped at the target: over the last ``window_s`` seconds the centroid
    (T, 2) [m] stayed within ``tolerance_m`` of the target, and it moved at most ``rest_speed``
    [m/s] net, from the window's start to its end.

    This is how a flight with GPS-grade positions is judged (the thesis judged by the centroid,
    DESIGN section 3): a vehicle that holds its place on such an estimate still wanders about it,
    so each agent's own residual speed says more about the autopilot's hover than about the
    law, while the centroid of the swarm does come to rest.
    """
    t = np.asarray(times, dtype=float)
    c = np.asarray(centroid, dtype=float)
    if len(t) < 2 or t[-1] - t[0] < window_s:
        return False
    start = int(np.searchsorted(t, t[-1] - window_s, side="right")) - 1
    seg = c[max(start, 0):]
    if not np.all(np.isfinite(seg)):
        return False
    error = np.linalg.norm(seg - np.asarray(target, dtype=float), axis=1)
    net_speed = float(np.linalg.norm(seg[-1] - seg[0])) / (t[-1] - t[max(start, 0)])
    return bool(np.all(error <= tolerance_m) and net_speed <= rest_speed)


def closest_pair(times: np.ndarray, positions: np.ndarray) -> tuple[float, float, int, int] | None:
    """The closest two agents came over the track (T, N, 2) [m]: (separation [m], time [s],
    i, j) with i < j column indices, or None with fewer than two agents or no finite pair."""
    p = np.asarray(positions, dtype=float)
    if p.ndim != 3 or p.shape[1] < 2 or len(p) == 0:
        return None
    iu = np.triu_indices(p.shape[1], 1)
    d = np.linalg.norm(p[:, iu[0], :] - p[:, iu[1], :], axis=-1)   # (T, pairs)
    if not np.isfinite(d).any():
        return None
    k, pair = np.unravel_index(int(np.nanargmin(np.where(np.isfinite(d), d, np.inf))), d.shape)
    return float(d[k, pair]), float(np.asarray(times)[k]), int(iu[0][pair]), int(iu[1][pair])


@dataclass(frozen=True)
class PathDistance:
    """How far one centroid path stayed from a reference path [m].

    time_max_m / time_mean_m: at equal mission times (the reference interpolated at the
    observed times, over the time both cover); path_max_m / path_mean_m: from each observed
    point to the nearest point of the reference polyline (shape only, ignores timing).
    """

    time_max_m: float
    time_mean_m: float
    path_max_m: float
    path_mean_m: float
    overlap_s: float
    shift_s: float = 0.0           # the time shift applied to the observed path (see below)


def best_time_shift(times: np.ndarray, path: np.ndarray, ref_times: np.ndarray,
                    ref_path: np.ndarray, max_shift_s: float = 2.0, step_s: float = 0.02) -> float:
    """The shift s [s] (|s| <= max_shift_s) for which path(t) best matches ref_path(t + s) in
    mean distance: how much later (s > 0: earlier) the observed swarm followed the same path.

    The SITL agents start offboard within a second of each other and carry some command and
    telemetry delay; comparing at equal times without this shift measures that skew, not the
    path."""
    ok = np.all(np.isfinite(path), axis=1)
    times, path = times[ok], path[ok]
    best, best_err = 0.0, math.inf
    for s in np.arange(-max_shift_s, max_shift_s + step_s / 2, step_s):
        t = times + s
        inside = (t >= ref_times[0]) & (t <= ref_times[-1])
        if inside.sum() < max(2, len(times) // 2):
            continue
        rx = np.interp(t[inside], ref_times, ref_path[:, 0])
        ry = np.interp(t[inside], ref_times, ref_path[:, 1])
        err = float(np.mean(np.hypot(path[inside, 0] - rx, path[inside, 1] - ry)))
        if err < best_err - 1e-12:
            best, best_err = float(s), err
    return best


def _point_to_polyline(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance (K,) from each point (K,2) to the polyline (M,2)."""
    if len(line) == 1:
        return np.linalg.norm(points - line[0], axis=1)
    a = line[:-1][None, :, :]
    b = line[1:][None, :, :]
    p = points[:, None, :]
    ab = b - a
    denom = np.maximum(np.sum(ab * ab, axis=2), 1e-18)
    s = np.clip(np.sum((p - a) * ab, axis=2) / denom, 0.0, 1.0)
    nearest = a + s[..., None] * ab
    return np.min(np.linalg.norm(p - nearest, axis=2), axis=1)


def path_distance(times: np.ndarray, path: np.ndarray,
                  ref_times: np.ndarray, ref_path: np.ndarray, shift_s: float = 0.0) -> PathDistance:
    """Compare an observed centroid path with a reference one (both [s], (T,2) [m]); the
    equal-time comparison uses the observed path at times + shift_s."""
    times = np.asarray(times, dtype=float) + shift_s
    ok = np.all(np.isfinite(path), axis=1)
    times, path = times[ok], path[ok]
    rok = np.all(np.isfinite(ref_path), axis=1)
    ref_times, ref_path = ref_times[rok], ref_path[rok]
    if len(times) == 0 or len(ref_times) == 0:
        raise ValueError("cannot compare empty paths")
    lo, hi = max(times[0], ref_times[0]), min(times[-1], ref_times[-1])
    inside = (times >= lo) & (times <= hi)
    if inside.any():
        ref_x = np.interp(times[inside], ref_times, ref_path[:, 0])
        ref_y = np.interp(times[inside], ref_times, ref_path[:, 1])
        d_time = np.hypot(path[inside, 0] - ref_x, path[inside, 1] - ref_y)
        tmax, tmean = float(d_time.max()), float(d_time.mean())
    else:
        tmax = tmean = math.nan
    d_path = _point_to_polyline(path, ref_path)
    return PathDistance(tmax, tmean, float(d_path.max()), float(d_path.mean()),
                        float(max(0.0, hi - lo)), float(shift_s))
