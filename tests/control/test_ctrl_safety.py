"""Safety suite 3.2, version 1 and version 2, numeric cases worked from the pseudocode, and
the speed clamp."""

import math

import numpy as np
import pytest

from companion.control import SafetyParams
from companion.control.safety import (apply_safety, boundary_scale_v1, boundary_term_v2,
                                      clamp_speed, noncollision_scale_v1, noncollision_terms_v2)


def f(x):
    return np.array([x], dtype=float)


def test_boundary_v1_pseudocode():
    lo, hi, d = 0.2, 7.0, 0.5  # Table 5, x
    assert boundary_scale_v1(f(6.8), f(1.0), lo, hi, d)[0] == pytest.approx((7.0 - 6.8) / 0.5)
    assert boundary_scale_v1(f(6.8), f(-1.0), lo, hi, d)[0] == 1.0  # moving away: unscaled
    assert boundary_scale_v1(f(0.3), f(-1.0), lo, hi, d)[0] == pytest.approx((0.3 - 0.2) / 0.5)
    assert boundary_scale_v1(f(3.0), f(1.0), lo, hi, d)[0] == 1.0
    # beyond the boundary and still moving out: negative, sent back
    assert boundary_scale_v1(f(7.1), f(1.0), lo, hi, d)[0] == pytest.approx(-0.2)


def test_noncollision_v1_pseudocode():
    assert noncollision_scale_v1(f(0.5), 0.75, 0.0)[0] == pytest.approx(0.5 / 0.75)
    assert noncollision_scale_v1(f(0.5), 0.75, 0.25)[0] == pytest.approx(0.25 / 0.5)
    assert noncollision_scale_v1(f(0.8), 0.75, 0.0)[0] == 1.0
    assert noncollision_scale_v1(f(0.1), 0.75, 0.25)[0] == 0.0  # inside s: stop (clipped)


def test_suite_v1_scales_boundary_then_every_neighbour():
    p = SafetyParams(version=1, boundary=((0.2, 7.0), (-3.0, -0.5)), boundary_margin=(0.5, 0.5),
                     danger_zone=0.75, safety_radius=0.0)
    pos = np.array([[6.8], [-1.0]])
    v = np.array([[1.0], [0.5]])
    rel = np.array([[[0.5], [2.0]], [[0.0], [0.0]]])  # neighbours 0.5 m and 2 m away
    out = apply_safety(p, pos, v, rel, np.ones((2, 1)), 1)
    s = 0.5 / 0.75
    np.testing.assert_allclose(out[:, 0], [0.4 * 1.0 * s, 0.5 * s])


def test_boundary_v2_pseudocode():
    a, dz, s = 0.5, 0.3, 0.0  # Tables 6-7
    # minimum bound 0.1, agent at 0.25 (0.15 inside), v = -1: k = min(0.5*1/0.15, 2) = 2 -> +2
    assert boundary_term_v2(f(0.25), f(-1.0), 0.1, -1, dz, s, a)[0] == pytest.approx(2.0)
    # agent at 0.3 (0.2 inside), v = +0.2 (moving away, still repelled): min(0.5*0.2/0.2, 0.4)
    assert boundary_term_v2(f(0.3), f(0.2), 0.1, -1, dz, s, a)[0] == pytest.approx(0.4)
    # agent at 0.35 (0.25 inside), v = +0.2: 0.5*0.2/0.25 = 0.4 ... and at 0.38: 0.5*0.2/0.28
    assert boundary_term_v2(f(0.38), f(0.2), 0.1, -1, dz, s, a)[0] == pytest.approx(0.1 / 0.28)
    # maximum bound 7.7, agent at 7.44, v = 0.4: k = 0.5*0.4/0.26 < 2*0.4, pushes -x
    assert boundary_term_v2(f(7.44), f(0.4), 7.7, +1, dz, s, a)[0] == pytest.approx(-0.2 / 0.26)
    # at 7.5 the cap 2 |v| binds
    assert boundary_term_v2(f(7.5), f(0.4), 7.7, +1, dz, s, a)[0] == pytest.approx(-0.8)
    # outside the danger zone: 0
    assert boundary_term_v2(f(7.0), f(0.4), 7.7, +1, dz, s, a)[0] == 0.0
    # at / beyond the boundary: -2 |v| minmax (full push inward)
    assert boundary_term_v2(f(7.7), f(0.4), 7.7, +1, dz, s, a)[0] == pytest.approx(-0.8)
    assert boundary_term_v2(f(7.9), f(-0.4), 7.7, +1, dz, s, a)[0] == pytest.approx(-0.8)
    assert boundary_term_v2(f(0.0), f(0.3), 0.1, -1, dz, s, a)[0] == pytest.approx(0.6)
    # with a safety radius: inside it counts as beyond
    assert boundary_term_v2(f(0.15), f(1.0), 0.1, -1, dz, 0.1, a)[0] == pytest.approx(2.0)
    # at rest: nothing (v_n = 0), as printed
    assert boundary_term_v2(f(0.2), f(0.0), 0.1, -1, dz, s, a)[0] == 0.0


def test_boundary_v2_taper_starts_from_zero_at_the_zone_edge():
    near_edge = boundary_term_v2(f(0.1 + 0.2999), f(-1.0), 0.1, -1, 0.3, 0.0, 0.5, True)[0]
    assert 0 < near_edge < 1e-3
    assert boundary_term_v2(f(0.25), f(-1.0), 0.1, -1, 0.3, 0.0, 0.5, True)[0] == pytest.approx(
        min(0.5 / 0.15 * (0.3 - 0.15) / 0.3, 2.0))


def test_noncollision_v2_eq23():
    v = np.array([[1.0], [0.0]])
    rel = np.array([[[0.0], [0.5], [0.0]], [[0.4], [0.0], [0.0]]])  # neighbours at 0.4 m, 0.5 m, on top
    t = noncollision_terms_v2(rel, v, 0.75, 0.0, 0.6)
    # d = 0.4: min(0.6*1/(0.4*0.4), 2) = 2 along +y
    np.testing.assert_allclose(t[:, 0, 0], [0.0, 2.0])
    # d = 0.5: min(0.6/(0.25), 2) = 2 along +x ; with s = 0.2: 0.6/(0.5*0.3) = 4 -> 2
    np.testing.assert_allclose(t[:, 1, 0], [2.0, 0.0])
    # d = 0 (on top): -2 v
    np.testing.assert_allclose(t[:, 2, 0], [-2.0, 0.0])
    rel2 = np.array([[[0.7]], [[0.0]]])
    t2 = noncollision_terms_v2(rel2, np.array([[0.1], [0.0]]), 0.75, 0.0, 0.6)
    np.testing.assert_allclose(t2[:, 0, 0], [0.6 * 0.1 / (0.7 * 0.7), 0.0])
    assert np.all(noncollision_terms_v2(np.array([[[0.8]], [[0.0]]]), v, 0.75, 0.0, 0.6) == 0)


def test_suite_v2_adds_the_terms_of_the_incoming_velocity():
    p = SafetyParams(version=2, boundary=((0.1, 7.7), (-3.7, -0.5)), boundary_margin=(0.3, 0.3),
                     boundary_gain=0.5, danger_zone=0.75, noncollision_gain=0.6)
    pos = np.array([[7.5], [-2.0]])
    v = np.array([[0.4], [0.0]])
    rel = np.array([[[0.0]], [[0.7]]])
    out = apply_safety(p, pos, v, rel, np.ones((1, 1)), 1)
    # boundary x: taper on by default -> 0.5*0.4/0.2 * (0.3-0.2)/0.3 ; neighbour: +y
    bx = -0.5 * 0.4 / 0.2 * (0.1 / 0.3)
    ny = min(0.6 * 0.4 / (0.7 * 0.7) * (0.05 / 0.75), 0.8)
    np.testing.assert_allclose(out[:, 0], [0.4 + bx, ny])
    masked = apply_safety(p, pos, v, rel, np.zeros((1, 1)), 1)  # neighbour not heard
    np.testing.assert_allclose(masked[:, 0], [0.4 + bx, 0.0])


def test_clamp_speed():
    v = clamp_speed(np.array([[3.0, 0.3, np.nan, 0.0], [4.0, 0.4, 1.0, 0.0]]), 1.5)
    np.testing.assert_allclose(v, [[0.9, 0.3, 0.0, 0.0], [1.2, 0.4, 0.0, 0.0]])
