"""Plots of a run, as the thesis draws them. Plain arrays in, PNG files out.

- :func:`plot_trajectories`: x-y paths with obstacles, their virtual boxes, the detection
  circles, the room and the target (Figures 10, 14; many trials overlaid: Figures 15-16).
- :func:`plot_centroid`: the formation centroid's x and y against time, target dashed
  (Figures 27, 31).
- :func:`plot_gradient_field`: one agent's estimated gradient over a grid of formation-centre
  positions, with the ghost obstacles algorithm 1 makes it see (Figures 12-13).

Every function takes numpy arrays and a :class:`companion.scenario.Scenario`, so the swarm
launcher can draw SITL tracks the same way: ``times (T,)`` [s], ``positions (T, N, 2)``
[m, world frame] (or a list of such arrays, one per trial). Matplotlib is imported here and
only here, without pyplot (no global backend state): the flight agent never needs it.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

# Distinct, colour-blind-safe colours for agents 1..N (the thesis: 1 blue, 2 red, 3, 4 yellow...)
AGENT_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#e6ab02", "#9467bd", "#8c564b",
                 "#e377c2", "#17becf", "#7f7f7f", "#bcbd22")


@dataclass(frozen=True)
class BoxView:
    """A virtual box as an agent placed it: centre [m, world], the angle of its x' axis [rad]
    (toward the estimated target), half side h [m], and which agent saw it (None: unknown)."""

    center: tuple[float, float]
    angle: float
    h: float
    agent: int | None = None


def _figure(rows: int = 1, cols: int = 1, size=(7.5, 5.5)):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=110, layout="constrained")
    fig.get_layout_engine().set(w_pad=0.08, h_pad=0.08)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False)
    return fig, axes


def save(fig, path: str | os.PathLike[str]) -> str:
    """Write ``fig`` as PNG to ``path``; returns the path."""
    path = os.fspath(path)
    parent = os.path.dirname(path)
    if parent:
        os.makedirs(parent, exist_ok=True)
    fig.savefig(path, format="png")
    return path


def _as_trials(positions) -> list[np.ndarray]:
    if isinstance(positions, np.ndarray) and positions.ndim == 3:
        trials = [positions]
    else:
        trials = [np.asarray(p, dtype=float) for p in positions]
    for k, p in enumerate(trials):
        if p.ndim != 3 or p.shape[2] != 2:
            raise ValueError(f"positions of trial {k} must have shape (T, N, 2), got {p.shape}")
    return trials


def default_boxes(scenario) -> list[BoxView]:
    """Boxes oriented from the swarm's start toward the target: what an agent with a good
    gradient estimate places at detection (2.3.4). Used when no recorded boxes are given."""
    start = scenario.start_positions().mean(axis=0)
    out = []
    for o in scenario.obstacles:
        tx, ty = scenario.signal.target
        # the agent reaches the obstacle from the start side: the gradient there points to the target
        ang = math.atan2(ty - o.at[1], tx - o.at[0])
        if math.hypot(tx - o.at[0], ty - o.at[1]) < 1e-9:
            ang = math.atan2(o.at[1] - start[1], o.at[0] - start[0])
        out.append(BoxView(center=o.at, angle=ang, h=scenario.avoidance.h))
    return out


def _draw_box(ax, box: BoxView, colour: str, alpha: float, label: str | None):
    c, s = math.cos(box.angle), math.sin(box.angle)
    h = box.h
    corners = np.array([[-h, -h], [h, -h], [h, h], [-h, h], [-h, -h]])
    pts = corners @ np.array([[c, s], [-s, c]]) + np.asarray(box.center)
    ax.plot(pts[:, 0], pts[:, 1], color=colour, lw=1.2, alpha=alpha, label=label)


def draw_environment(ax, scenario, *, boxes: Iterable[BoxView] | None = None,
                     target=None, obstacles=None, detection: bool = True) -> None:
    """Room (light red), radius-of-effect zone, obstacles with their physical radius, virtual
    boxes (red), detection circles (dotted) and the target (star) on ``ax``."""
    from matplotlib.patches import Circle, Rectangle

    b = scenario.boundary
    if b is not None:
        ax.add_patch(Rectangle((b.x[0], b.y[0]), b.x[1] - b.x[0], b.y[1] - b.y[0], fill=False,
                               ec="#e06666", lw=1.5, label="boundary"))
        if scenario.safety.version:
            rx, ry = scenario.safety.boundary.radius_of_effect
            ax.add_patch(Rectangle((b.x[0] + rx, b.y[0] + ry), b.x[1] - b.x[0] - 2 * rx,
                                   b.y[1] - b.y[0] - 2 * ry, fill=False, ec="#e06666", lw=0.8,
                                   ls="--", label="boundary radius of effect"))
    obst = scenario.obstacle_positions() if obstacles is None else np.asarray(obstacles).reshape(-1, 2)
    radii = [o.radius for o in scenario.obstacles] or [0.1] * len(obst)
    for k, p in enumerate(obst):
        r = radii[k] if k < len(radii) else radii[-1]
        ax.add_patch(Circle(p, r, color="black", zorder=5,
                            label="obstacle" if k == 0 else None))
        if detection:
            ax.add_patch(Circle(p, scenario.avoidance.kappa, fill=False, ec="0.6", ls=":",
                                lw=0.8, label="detection radius kappa" if k == 0 else None))
    boxes = default_boxes(scenario) if boxes is None else list(boxes)
    seen_labels = False
    for box in boxes:
        _draw_box(ax, box, "#c00000", 0.8 if box.agent is None else 0.35,
                  None if seen_labels else "virtual box")
        seen_labels = True
    a = scenario.agents
    if a.formation == "rotating_circle" and a.center is not None:
        ax.add_patch(Circle(a.center, a.radius, fill=False, ec="black", lw=1.0, ls="--",
                            label="commanded formation circle [24]"))
    tx, ty = scenario.signal.target if target is None else target
    ax.plot([tx], [ty], marker="*", ms=16, color="#ffbf00", mec="black", zorder=6,
            ls="none", label="target")


def plot_trajectories(scenario, positions, *, boxes: Iterable[BoxView] | None = None,
                      title: str | None = None, targets=None, obstacles=None):
    """x-y trajectories of every agent (Figures 10, 14); several trials overlaid (15-16).

    positions: (T, N, 2) [m, world] for one trial, or a list of them (one per trial); the first
    trial is drawn bold with start (circle) and end (square) markers, the others thin.
    boxes: virtual boxes as the agents placed them (None: oriented toward the target).
    targets / obstacles: the per-trial perturbed positions of trial 0, if any.
    Returns the matplotlib Figure.
    """
    trials = _as_trials(positions)
    fig, axes = _figure()
    ax = axes[0, 0]
    draw_environment(ax, scenario, boxes=boxes, target=targets, obstacles=obstacles)
    n = trials[0].shape[1]
    many = len(trials) > 1
    for k, p in enumerate(reversed(trials)):
        first = k == len(trials) - 1
        for i in range(n):
            col = AGENT_COLOURS[i % len(AGENT_COLOURS)]
            ax.plot(p[:, i, 0], p[:, i, 1], color=col, lw=1.6 if first else 0.7,
                    alpha=1.0 if first or not many else 0.35,
                    label=f"agent {i + 1}" if first else None)
    p0 = trials[0]
    ax.scatter(p0[0, :, 0], p0[0, :, 1], s=30, c=[AGENT_COLOURS[i % 10] for i in range(n)],
               edgecolors="black", zorder=7, label="start")
    ax.scatter(p0[-1, :, 0], p0[-1, :, 1], s=30, marker="s",
               c=[AGENT_COLOURS[i % 10] for i in range(n)], edgecolors="black", zorder=7,
               label="end")
    cen = p0[-1].mean(axis=0)
    ax.plot([cen[0]], [cen[1]], marker="+", ms=14, mew=2, color="black", zorder=8,
            ls="none", label="final centroid")
    _fit(ax, scenario, [t.reshape(-1, 2) for t in trials])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, lw=0.3)
    label = scenario.name + (f" ({scenario.figure})" if scenario.figure else "")
    ax.set_title(title or (f"{label}: trajectories" + (f", {len(trials)} trials" if many else "")))
    _outside_legend(fig, ax)
    return fig


def _outside_legend(fig, ax) -> None:
    """Legend to the right of the axes, inside the figure (constrained layout makes room)."""
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside right center", fontsize=8, frameon=False)


def plot_centroid(scenario, times, positions, *, title: str | None = None, targets=None,
                  tolerance_m: float | None = None):
    """Formation centroid x and y against time, target dashed (Figures 27, 31).

    times: (T,) [s] (or a list, one per trial); positions (T, N, 2) or a list per trial.
    targets: per-trial (x, y) targets if perturbed (else the scenario's).
    tolerance_m: draws the success band around the target.
    """
    trials = _as_trials(positions)
    times_list = [np.asarray(times, dtype=float)] * len(trials) if (
        isinstance(times, np.ndarray) or (len(times) and np.isscalar(times[0]))) else \
        [np.asarray(t, dtype=float) for t in times]
    fig, axes = _figure(2, 1, size=(7.5, 5.0))
    tgt = np.asarray(scenario.signal.target, dtype=float)
    tg = [tgt] * len(trials) if targets is None else [np.asarray(t, float) for t in np.atleast_2d(targets)]
    for k, (t, p) in enumerate(zip(times_list, trials)):
        c = p.mean(axis=1)
        for d, ax in enumerate(axes[:, 0]):
            ax.plot(t, c[:, d], color="#1f77b4", lw=1.3 if k == 0 else 0.7,
                    alpha=1.0 if k == 0 else 0.4, label="centroid" if k == 0 else None)
    for d, (ax, name) in enumerate(zip(axes[:, 0], ("x", "y"))):
        ax.axhline(tg[0][d], color="black", ls="--", lw=1.0, label="target")
        if tolerance_m:
            ax.axhspan(tg[0][d] - tolerance_m, tg[0][d] + tolerance_m, color="0.85", zorder=0,
                       label=f"tolerance {tolerance_m:.2f} m")
        ax.set_ylabel(f"centroid {name} [m]")
        ax.grid(True, lw=0.3)
    axes[1, 0].set_xlabel("time [s]")
    axes[0, 0].legend(loc="lower right", fontsize=8)
    label = scenario.name + (f" ({scenario.figure})" if scenario.figure else "")
    axes[0, 0].set_title(title or f"{label}: formation centroid"
                         + (f", {len(trials)} trials" if len(trials) > 1 else ""))
    return fig


def plot_gradient_field(scenario, X, Y, GX, GY, *, agent: int, formation=None,
                        agent_at: tuple[float, float] | None = None,
                        ghosts: Sequence[tuple[float, float]] | None = None,
                        title: str | None = None):
    """One agent's estimated gradient over a grid of formation-centre positions (Figures 12-13).

    X, Y: grid (ny, nx) of the agent's positions [m, world]; GX, GY: its estimated gradient
    there (arrows are normalised; colour is the magnitude). formation: (N, 2) the offsets the
    swarm holds while the grid is swept (drawn as an inset of where the others are).
    ghosts: points where the agent perceives an obstacle (algorithm 1's ghost obstacles).
    """
    X, Y, GX, GY = (np.asarray(a, dtype=float) for a in (X, Y, GX, GY))
    fig, axes = _figure()
    ax = axes[0, 0]
    mag = np.hypot(GX, GY)
    with np.errstate(invalid="ignore", divide="ignore"):
        ux = np.where(mag > 0, GX / mag, 0.0)
        uy = np.where(mag > 0, GY / mag, 0.0)
    q = ax.quiver(X, Y, ux, uy, np.log10(mag + 1e-12), cmap="viridis", angles="xy",
                  scale_units="xy", scale=1.0 / (0.8 * _grid_step(X, Y)), width=0.003)
    fig.colorbar(q, ax=ax, label="log10 |estimated gradient| (arrows: direction)",
                 location="bottom", shrink=0.7, pad=0.02)
    draw_environment(ax, scenario, detection=False)
    if ghosts is not None and len(ghosts):
        g = np.asarray(ghosts, dtype=float).reshape(-1, 2)
        ax.scatter(g[:, 0], g[:, 1], marker="x", s=70, lw=2, color="#c00000", zorder=8,
                   label="ghost obstacle (perceived)")
    if formation is not None and agent_at is not None:
        f = np.asarray(formation, dtype=float)
        mid = np.asarray(agent_at, dtype=float)
        others = mid + f - f[agent]
        ax.scatter(others[:, 0], others[:, 1], s=22, color="#1f77b4", edgecolors="white",
                   zorder=8, label="the others, for one position")
        ax.scatter([mid[0]], [mid[1]], s=40, color="#2ca02c", edgecolors="black", zorder=9,
                   label=f"agent {agent + 1}")
    _fit(ax, scenario, [np.c_[X.ravel(), Y.ravel()]])
    ax.set_xlabel(f"x of agent {agent + 1} [m]")
    ax.set_ylabel("y [m]")
    label = scenario.name + (f" ({scenario.figure})" if scenario.figure else "")
    ax.set_title(title or f"{label}\ngradient estimated by agent {agent + 1}", fontsize=10)
    _outside_legend(fig, ax)
    return fig


def _fit(ax, scenario, point_sets) -> None:
    """Equal-aspect limits around the data, the obstacles, the target and the room."""
    pts = [np.asarray(p, dtype=float).reshape(-1, 2) for p in point_sets]
    pts.append(np.asarray([scenario.signal.target], dtype=float))
    if scenario.obstacles:
        pts.append(scenario.obstacle_positions())
    b = scenario.boundary
    if b is not None:
        pts.append(np.array([[b.x[0], b.y[0]], [b.x[1], b.y[1]]]))
    allp = np.concatenate(pts)
    allp = allp[np.all(np.isfinite(allp), axis=1)]
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = 0.06 * max(float(np.max(hi - lo)), 1.0)
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal", adjustable="box")
    # size the figure to the data so a long thin room does not float in white space
    ratio = float((hi[1] - lo[1] + 2 * pad) / (hi[0] - lo[0] + 2 * pad))
    extra = 1.9 if len(ax.figure.axes) > 1 else 1.1  # room for a colour bar below
    ax.figure.set_size_inches(8.5, float(np.clip(5.6 * ratio + extra, 3.6, 9.5)))


def _grid_step(X, Y) -> float:
    steps = [np.min(np.diff(np.unique(a))) for a in (X, Y) if np.unique(a).size > 1]
    return float(min(steps)) if steps else 1.0


# ---------------------------------------------------------------------------------------------
# Views of a simulator result (companion.sim.engine.SimResult) as the plain arrays above.


def tracks_of(result):
    """(times (R,), [positions (R, N, 2) per trial], targets (K, 2), obstacles (K, M, 2))."""
    positions = np.asarray(result.positions, dtype=float)
    trials = [positions[k] for k in range(positions.shape[0])]
    return (np.asarray(result.times, dtype=float), trials,
            np.asarray(result.targets, dtype=float), np.asarray(result.obstacles, dtype=float))


def boxes_of(result, scenario, trial: int = 0) -> list[BoxView] | None:
    """The virtual boxes each agent placed in ``trial`` (the frame it last used), or None."""
    frames = getattr(result, "box_frames", None)
    seen = getattr(result, "box_seen", None)
    if frames is None or seen is None or np.size(frames) == 0:
        return None
    frames = np.asarray(frames)[trial]  # (N, M, 2) cos, sin
    seen = np.asarray(seen)[trial]  # (N, M)
    centres = np.asarray(result.obstacles, dtype=float)[trial]
    out = []
    for i in range(frames.shape[0]):
        for m in range(frames.shape[1]):
            if seen[i, m]:
                c, s = frames[i, m]
                out.append(BoxView(center=tuple(centres[m]), angle=math.atan2(s, c),
                                   h=scenario.avoidance.h, agent=i))
    return out if out else []


def gradient_field(scenario, algorithm: int, agent: int, X, Y, *, offsets=None):
    """Agent ``agent``'s gradient estimate over a grid of its positions (Figures 12-13).

    The formation is held rigid (offsets F, default the scenario's) while the agent sweeps the
    grid X, Y (ny, nx) [m, world]. At each grid point every agent runs one tick of the control
    core's batched law (``companion.control.Law``, the grid points as the batch axis) on what it
    senses, so that algorithm-1 agents near an obstacle share their augmented J_q; then the
    chosen agent estimates the gradient from what the others shared, from the current formation
    only (no memory), as in the thesis' figures.
    Returns (GX, GY, ghosts): the raw estimate (ny, nx) and the ghost obstacles, the points where
    the agent's field points outward most strongly (local maxima of the divergence of the unit
    field), which for algorithm 1 with a large formation sit away from the true obstacles.
    """
    import dataclasses

    from companion.control import Law, LawState
    from companion.sim.world import Signal

    X = np.asarray(X, dtype=float)
    Y = np.asarray(Y, dtype=float)
    params = dataclasses.replace(scenario.control_params(algorithm, agent=agent), memory=0)
    F = np.asarray(scenario.formation_offsets() if offsets is None else offsets, dtype=float)
    n = F.shape[0]
    g_count = X.size
    b = (n, g_count)
    grid = np.stack([X.ravel(), Y.ravel()])  # (2, G) positions of `agent`
    pos = grid[:, None, :] + (F - F[agent]).T[:, :, None]  # (2, N, G)
    J = np.asarray(Signal.from_spec(scenario.signal).value(np.moveaxis(pos, 0, -1)),
                   dtype=float).reshape(b)
    Fb = np.broadcast_to(F.T[:, :, None], (2, n, g_count))
    nb_F = F.T[:, :, None, None]  # (2, K, 1, 1): slot k's offset
    mask = np.broadcast_to((1.0 - np.eye(n))[:, :, None], (n, n, g_count))  # (K, N, G)
    obs = scenario.obstacle_positions()
    m = obs.shape[0]
    rel = pos[:, None] - obs.T[:, :, None, None]  # (2, M, N, G)
    law = Law(params)

    def views(value):
        nb = np.empty((3, n, n, g_count))
        nb[:2] = pos[:, :, None, :]  # slot k's position, for every receiving agent
        nb[2] = value[:, None, :]
        return nb

    first = law.step(LawState.initial(params, b), pos, J, Fb, views(J), mask, nb_F, rel,
                     np.zeros((m, *b), dtype=int), np.zeros((2, m, *b)))
    second = law.step(LawState.initial(params, b), pos, J, Fb, views(first.shared), mask, nb_F,
                      rel, first.mode, first.frame)
    g = np.where(second.gvalid[agent], second.g[:, agent], 0.0)  # (2, G)
    GX = g[0].reshape(X.shape)
    GY = g[1].reshape(X.shape)
    return GX, GY, _ghosts(scenario, X, Y, GX, GY)


def _ghosts(scenario, X, Y, GX, GY) -> list[tuple[float, float]]:
    """Local maxima of the divergence of the unit gradient field near the obstacles."""
    if X.ndim != 2 or min(X.shape) < 3 or not scenario.obstacles:
        return []
    mag = np.hypot(GX, GY)
    ux = np.divide(GX, mag, out=np.zeros_like(GX), where=mag > 0)
    uy = np.divide(GY, mag, out=np.zeros_like(GY), where=mag > 0)
    dx = float(np.mean(np.diff(X[0]))) if X.shape[1] > 1 else 1.0
    dy = float(np.mean(np.diff(Y[:, 0]))) if Y.shape[0] > 1 else 1.0
    div = np.gradient(ux, dx, axis=1) + np.gradient(uy, dy, axis=0)
    reach = scenario.avoidance.kappa + 2.0 * scenario.agents.radius
    out = []
    for r in range(1, X.shape[0] - 1):
        for c in range(1, X.shape[1] - 1):
            v = div[r, c]
            if v <= 1.0 / max(abs(dx), abs(dy)):
                continue  # a source must turn the field around within about a cell
            if v < div[r - 1:r + 2, c - 1:c + 2].max():
                continue
            p = (float(X[r, c]), float(Y[r, c]))
            if min(math.dist(p, o.at) for o in scenario.obstacles) <= reach:
                out.append(p)
    return out


def closest_agent_to_obstacles(scenario, positions) -> int:
    """The agent that came closest to any obstacle in one trial's (R, N, 2) positions."""
    if not scenario.obstacles:
        return 0
    p = np.asarray(positions, dtype=float)
    d = np.linalg.norm(p[:, :, None, :] - scenario.obstacle_positions()[None, None], axis=3)
    return int(np.argmin(d.min(axis=(0, 2))))
