"""The plot functions take plain arrays (as the swarm launcher has them) and write PNGs."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from companion.scenario import load_scenario  # noqa: E402
from companion.sim import plots  # noqa: E402

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _tracks(sc, T=120, trials=3):
    start = sc.start_positions()
    off = sc.formation_offsets()
    rest = np.asarray(sc.target) + off - off.mean(axis=0)
    a = np.linspace(0.0, 1.0, T)[:, None, None]
    base = start[None] * (1 - a) + rest[None] * a
    rng = np.random.default_rng(0)
    return np.linspace(0.0, 30.0, T), [base + rng.normal(0, 0.05, (1, sc.agents.count, 2))
                                       for _ in range(trials)]


def _is_png(path):
    data = path.read_bytes()
    return len(data) > 5000 and data[:8] == PNG_MAGIC


def test_trajectories_centroid_and_gradient_field_write_pngs(tmp_path):
    sc = load_scenario("configs/scenarios/lab-2.yaml")
    times, trials = _tracks(sc)
    p1 = tmp_path / "traj.png"
    plots.save(plots.plot_trajectories(sc, trials), p1)
    p2 = tmp_path / "sub" / "centroid.png"
    plots.save(plots.plot_centroid(sc, times, trials, tolerance_m=0.25), p2)
    X, Y = np.meshgrid(np.linspace(0.5, 7.0, 14), np.linspace(-3.4, -0.8, 7))
    tx, ty = sc.target
    p3 = tmp_path / "grad.png"
    plots.save(plots.plot_gradient_field(sc, X, Y, tx - X, ty - Y, agent=3,
                                         formation=sc.formation_offsets(), agent_at=(1.5, -2.0),
                                         ghosts=[(3.5, -2.0)]), p3)
    for p in (p1, p2, p3):
        assert _is_png(p), p


def test_one_trial_array_and_recorded_boxes(tmp_path):
    sc = load_scenario("configs/scenarios/paper-test1.yaml")
    _, trials = _tracks(sc, trials=1)
    boxes = [plots.BoxView(center=(3.0, 0.0), angle=0.3, h=0.4, agent=0)]
    p = tmp_path / "one.png"
    plots.save(plots.plot_trajectories(sc, trials[0], boxes=boxes), p)
    assert _is_png(p)


def test_default_boxes_face_the_target():
    sc = load_scenario("configs/scenarios/paper-test4.yaml")
    (box,) = plots.default_boxes(sc)
    assert box.center == (2.25, 2.25) and box.h == 0.4
    assert box.angle == pytest.approx(np.pi / 4)


def test_bad_shapes_are_refused():
    sc = load_scenario("configs/scenarios/paper-test1.yaml")
    with pytest.raises(ValueError, match=r"\(T, N, 2\)"):
        plots.plot_trajectories(sc, [np.zeros((10, 6, 3))])


def test_ghost_obstacles_move_toward_the_true_ones_as_the_formation_shrinks():
    """Figures 12-13: with A0 2.0 algorithm 1's agents perceive the obstacles far from where
    they are; with A0 0.5 the perceived (ghost) obstacles converge toward the true ones.
    Algorithm 2 estimates from raw J: its field has no source near an obstacle at all."""
    import dataclasses
    import math

    sc = load_scenario("configs/scenarios/alg1-limitation.yaml")
    X, Y = np.meshgrid(np.arange(1.5, 6.5, 0.2), np.arange(-2.0, 1.6, 0.2))

    def ghost_distances(a0, algorithm):
        s = dataclasses.replace(sc, agents=dataclasses.replace(sc.agents, radius=a0))
        out = []
        for agent in range(4):
            _, _, ghosts = plots.gradient_field(s, algorithm, agent, X, Y)
            out += [min(math.dist(g, o.at) for o in sc.obstacles) for g in ghosts]
        return out

    large, small = ghost_distances(2.0, 1), ghost_distances(0.5, 1)
    assert large and small
    assert np.median(large) > 1.5 * np.median(small)
    assert ghost_distances(2.0, 2) == []


def test_gradient_field_without_obstacles_points_at_each_agents_equilibrium():
    """No obstacle: for a quadratic J and a rigid formation, least squares sees the same
    neighbour geometry everywhere, so agent i's estimate is the true gradient -2 (r - r*) shifted
    by a constant: a field that converges on one point offset from the target (Figure 12's
    per-agent equilibria)."""
    sc = load_scenario("configs/scenarios/lab-0.yaml")
    X, Y = np.meshgrid(np.linspace(1.0, 5.0, 5), np.linspace(-3.0, -1.0, 3))
    GX, GY, ghosts = plots.gradient_field(sc, 2, 0, X, Y)
    tx, ty = sc.target
    ex, ey = GX + 2 * (X - tx), GY + 2 * (Y - ty)
    np.testing.assert_allclose(ex, ex.flat[0], atol=1e-6)
    np.testing.assert_allclose(ey, ey.flat[0], atol=1e-6)
    assert np.hypot(ex.flat[0], ey.flat[0]) < 2 * 1.5 * sc.agents.radius  # within the formation
    assert ghosts == []
