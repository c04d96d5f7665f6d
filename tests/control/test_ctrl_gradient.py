"""Least-squares gradient [5]-[8], degeneracy indicator [13], memory (2.2.1), normalisation."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.control.gradient import SampleMemory, least_squares_gradient, normalise_gradient


def rows_for(points, values, own_point, own_value):
    p = np.asarray(points, float)
    rows = np.stack([p[:, 0] - own_point[0], p[:, 1] - own_point[1], np.asarray(values) - own_value])
    return rows[:, :, None], np.ones((len(p), 1))


def test_exact_on_a_linear_field():
    g_true = np.array([0.7, -1.3])
    own = np.array([1.0, 2.0])
    pts = own + np.array([[0.5, 0.0], [0.0, 0.4], [-0.3, 0.2], [0.1, -0.6]])
    J = lambda p: 3.0 + p @ g_true
    rows, w = rows_for(pts, J(pts), own, J(own))
    g, valid = least_squares_gradient(rows, w, 1e-3)
    assert valid[0]
    np.testing.assert_allclose(g[:, 0], g_true, atol=1e-12)


def test_close_on_the_quadratic_field_of_eq4():
    target = np.array([6.0, 0.0])
    J = lambda p: -np.sum((p - target) ** 2, axis=-1)
    own = np.array([1.0, 0.0])
    ang = 2 * np.pi * np.arange(1, 6) / 6
    pts = own + 0.05 * np.stack([np.cos(ang), np.sin(ang)], 1)
    rows, w = rows_for(pts, J(pts), own, J(own))
    g, valid = least_squares_gradient(rows, w, 1e-5)
    true = -2 * (own - target)
    assert valid[0]
    assert np.linalg.norm(g[:, 0] - true) < 0.02 * np.linalg.norm(true)


def test_collinear_points_are_degenerate_and_give_zero():
    own = np.array([0.0, 0.0])
    pts = np.array([[1.0, 0.0], [2.0, 0.0], [-1.0, 0.0]])
    rows, w = rows_for(pts, [1.0, 2.0, -1.0], own, 0.0)
    g, valid = least_squares_gradient(rows, w, 1e-3)
    assert not valid[0] and np.all(g == 0.0)
    # nearly collinear: smallest eigenvalue of R^T R below the tolerance, not det == 0
    pts2 = pts + np.array([[0, 1e-3], [0, 0], [0, 0]])
    rows, w = rows_for(pts2, [1.0, 2.0, -1.0], own, 0.0)
    g, valid = least_squares_gradient(rows, w, 1e-3)
    assert not valid[0]


def test_too_few_points_is_degenerate():
    rows, w = rows_for([[1.0, 0.0]], [1.0], np.zeros(2), 0.0)
    g, valid = least_squares_gradient(rows, w, 1e-6)
    assert not valid[0]


def test_padding_rows_do_not_count():
    own = np.zeros(2)
    pts = np.array([[1.0, 0.0], [0.0, 1.0], [5.0, 5.0]])
    rows, w = rows_for(pts, [1.0, 2.0, 99.0], own, 0.0)
    w[2] = 0.0
    g, valid = least_squares_gradient(rows, w, 1e-6)
    np.testing.assert_allclose(g[:, 0], [1.0, 2.0])


def test_memory_restores_rank_in_the_collinear_three_agent_case():
    """Figure 1: three agents on a line -> invalid; with the agent's own earlier samples
    (taken off that line) the estimate is valid again."""
    J = lambda p: 2.0 * p[..., 0] + 1.0 * p[..., 1]
    own = np.array([0.0, 0.0])
    nbrs = np.array([[1.0, 0.0], [-1.0, 0.0]])
    mem = SampleMemory.empty(5, (1,))
    rows, w = rows_for(nbrs, J(nbrs), own, J(own))
    g, valid = least_squares_gradient(rows, w, 1e-3)
    assert not valid[0]
    for p in ([0.0, -0.3], [0.1, -0.2], [0.1, -0.1]):
        p = np.array(p)
        mem.push(np.array([[p[0]], [p[1]], [J(p)]]), 0.05)
    assert mem.used.sum() == 3
    mrows = np.concatenate([rows, mem.data - np.array([[own[0]], [own[1]], [J(own)]])[:, None]], axis=1)
    mw = np.concatenate([w, mem.used], axis=0)
    g, valid = least_squares_gradient(mrows, mw, 1e-3)
    assert valid[0]
    np.testing.assert_allclose(g[:, 0], [2.0, 1.0], atol=1e-12)


def test_memory_stores_only_after_moving_the_minimum_spacing_and_wraps():
    mem = SampleMemory.empty(2, (1,))
    for x in (0.0, 0.01, 0.02, 0.06, 0.12, 0.2):
        mem.push(np.array([[x], [0.0], [x]]), 0.05)
    # stored at 0.0, 0.06, 0.12, 0.2 -> ring of 2 keeps 0.12 and 0.2
    assert sorted(mem.data[0, :, 0].tolist()) == [0.12, 0.2]


@pytest.mark.parametrize("strategy, g, expected", [
    ("never", [3.0, 4.0], [3.0, 4.0]),
    ("always", [3.0, 4.0], [0.6, 0.8]),
    ("always", [0.03, 0.04], [0.6, 0.8]),
    ("always", [0.0, 0.0], [0.0, 0.0]),
    ("selective", [3.0, 4.0], [0.6, 0.8]),
    ("selective", [0.06, 0.08], [0.6, 0.8]),  # |g| = 0.1 -> normalised
    ("selective", [0.03, 0.04], [0.03, 0.04]),  # |g| = 0.05 < 0.1 -> unchanged
    ("saturate", [3.0, 4.0], [0.6, 0.8]),
    ("saturate", [0.03, 0.04], [0.3, 0.4]),  # g / 0.1: continuous, tapering
])
def test_normalisation_strategies(strategy, g, expected):
    out = normalise_gradient(np.array(g, float)[:, None], strategy, 0.1)
    np.testing.assert_allclose(out[:, 0], expected, atol=1e-15)


def _rot(a):
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


@settings(max_examples=60, deadline=None)
@given(angle=st.floats(-math.pi, math.pi), shift=st.tuples(st.floats(-50, 50), st.floats(-50, 50)),
       seed=st.integers(0, 1000))
def test_estimate_turns_and_moves_with_the_swarm(angle, shift, seed):
    """Rotating and translating the agents (and the field with them) rotates the estimate."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-1, 1, (6, 2))
    own = rng.uniform(-1, 1, 2)
    target = np.array([4.0, -1.0])
    J = lambda p: -np.sum((p - target) ** 2, axis=-1)
    rows, w = rows_for(pts, J(pts), own, J(own))
    g, valid = least_squares_gradient(rows, w, 1e-6)
    R = _rot(angle)
    s = np.array(shift)
    tp, to, tt = pts @ R.T + s, own @ R.T + s, target @ R.T + s
    J2 = lambda p: -np.sum((p - tt) ** 2, axis=-1)
    rows2, w2 = rows_for(tp, J2(tp), to, J2(to))
    g2, valid2 = least_squares_gradient(rows2, w2, 1e-6)
    assert valid[0] == valid2[0]
    np.testing.assert_allclose(g2[:, 0], R @ g[:, 0], atol=1e-6 * (1 + np.abs(g).max()))
