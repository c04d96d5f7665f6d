"""Virtual box, modes, jump map [12] (every branch), rotation (2.3.4), trap (b) segment end,
algorithm 2's repulsion (trap (a))."""

import math

import numpy as np
import pytest

from companion.control import make_barrier
from companion.control.obstacles import (avoid, box_geometry, detection_frame, jump_map,
                                         segment_end, sensed)

H, KAPPA, RHO = 0.4, 1.5, 0.4
X_END = segment_end(KAPPA, H, RHO)
BAR = make_barrier("strongly_scaled_inverse_squared", RHO, 1e-4, 1e9)


def geo_at(u, w, angle=0.0):
    """Geometry for an agent at box-frame coordinates (u, w), frame at ``angle``."""
    c, s = math.cos(angle), math.sin(angle)
    rel = np.array([[[c * u - s * w]], [[s * u + c * w]]])  # (2, 1, 1)
    frame = np.array([[[c]], [[s]]])
    return box_geometry(rel, frame, H, X_END)


def test_segment_ends_where_B_is_still_zero_on_the_detection_circle():
    # |(x_end, h)| = kappa - sqrt(rho)
    assert math.hypot(X_END, H) == pytest.approx(KAPPA - math.sqrt(RHO))
    assert X_END == pytest.approx(-math.sqrt((1.5 - math.sqrt(0.4)) ** 2 - 0.16))
    # every point of the detection circle is at least sqrt(rho) from both barrier sets: B = 0
    a = np.linspace(0, 2 * np.pi, 721)
    rel = np.stack([KAPPA * np.cos(a), KAPPA * np.sin(a)])[:, :, None]
    for angle in (0.0, 0.7, 2.0):
        frame = np.stack([np.full((721, 1), math.cos(angle)), np.full((721, 1), math.sin(angle))])
        g = box_geometry(rel, frame, H, X_END)
        assert g.z.min() >= RHO - 1e-12
        assert np.all(BAR(g.z) == 0.0)
    # a circle too small for any extension: the segment is empty
    assert segment_end(0.9, 0.4, 0.25) == -0.4


def test_distances_to_the_mode_barrier_sets():
    g = geo_at(-1.0, 0.0)  # straight behind the box: the segments' ends are nearer than the face
    end = (1.0 + X_END) ** 2 + H ** 2
    assert end < 0.36
    assert g.z[:, 0, 0].tolist() == pytest.approx([end, end])
    g = geo_at(-0.5, 0.0)  # closer in, the face (x' = -h) is nearest
    assert g.z[:, 0, 0].tolist() == pytest.approx([0.01, 0.01])
    g = geo_at(-0.6, 0.45)  # just above mode 1's segment (y' = +h, x' in [x_end, -h])
    assert g.z[0, 0, 0] == pytest.approx(0.05 ** 2)
    assert g.z[1, 0, 0] == pytest.approx(min(0.2 ** 2 + 0.05 ** 2, 0.85 ** 2))
    g = geo_at(-1.2, 0.4)  # beyond the segment's end: distance to its end point
    assert g.z[0, 0, 0] == pytest.approx((1.2 + X_END) ** 2)
    g = geo_at(0.1, 0.1)
    assert g.in_box[0, 0] and g.z[0, 0, 0] == 0.0


def test_valid_regions():
    assert geo_at(-1.0, 0.5).valid[:, 0, 0].tolist() == [False, True]  # behind, above: not O_1
    assert geo_at(-1.0, -0.5).valid[:, 0, 0].tolist() == [True, False]
    assert geo_at(-1.0, 0.0).valid[:, 0, 0].tolist() == [True, True]  # the corridor behind
    assert geo_at(0.0, 0.6).valid[:, 0, 0].tolist() == [True, True]  # beside the box


def test_rotation_of_the_frame_is_applied():
    # same box-frame point in a box frame rotated by 1 rad: same distances
    a, b = geo_at(-0.6, 0.45, 0.0), geo_at(-0.6, 0.45, 1.0)
    np.testing.assert_allclose(a.z, b.z, atol=1e-12)
    np.testing.assert_allclose([b.u[0, 0], b.w[0, 0]], [-0.6, 0.45], atol=1e-12)


def test_detection_frame_follows_gradient_else_points_at_the_obstacle():
    rel = np.array([[[-1.0]], [[-1.0]]])  # agent at (-1, -1) from the obstacle
    f = detection_frame(rel, np.array([[0.0], [2.0]]), np.array([True]))
    np.testing.assert_allclose(f[:, 0, 0], [0.0, 1.0])
    f = detection_frame(rel, np.array([[0.0], [2.0]]), np.array([False]))
    np.testing.assert_allclose(f[:, 0, 0], [1 / math.sqrt(2), 1 / math.sqrt(2)])
    f = detection_frame(np.zeros((2, 1, 1)), np.zeros((2, 1)), np.array([False]))
    np.testing.assert_allclose(f[:, 0, 0], [1.0, 0.0])  # on top of the obstacle: finite


def jm(mode, is_sensed, valid, jq):
    return int(jump_map(np.array([[mode]]), np.array([[is_sensed]]), np.array(valid).reshape(2, 1, 1),
                        np.array(jq, float).reshape(2, 1, 1), 0.8)[0, 0])


def test_jump_map_every_branch():
    assert jm(0, True, [True, True], [-1, -1]) == 1  # new, in O_1 -> 1
    assert jm(0, True, [False, True], [-1, -1]) == 2  # new, not in O_1 -> 2
    assert jm(1, True, [True, True], [-10, -7.9]) == 2  # other clearly cheaper: 7.9 < 0.8 * 10
    assert jm(1, True, [True, True], [-10, -8.1]) == 1  # within the hysteresis: keep
    assert jm(1, True, [True, False], [-10, -1]) == 1  # cheaper but not valid there: keep
    assert jm(2, True, [True, True], [-1, -10]) == 1  # 2 -> 1
    assert jm(2, True, [True, True], [-9, -10]) == 2  # hysteresis the other way
    assert jm(1, False, [True, True], [-1, -1]) == 0  # left kappa: deleted
    assert jm(2, False, [True, True], [-1, -1]) == 0
    assert jm(0, False, [True, True], [-1, -1]) == 0  # never seen, not sensed
    assert jm(1, True, [True, True], [0.0, 0.0]) == 1  # J = 0, no barrier: no toggling


def test_sensing_is_within_kappa_inclusive():
    rel = np.array([[1.5, 1.5 + 1e-9], [0.0, 0.0]])
    assert sensed(rel, 1.5).tolist() == [True, False]


def run_avoid(rel, mode, frame, J=-9.0, g=(1.0, 0.0), gvalid=True, alg2=True, scale=False):
    return avoid(np.asarray(rel, float).reshape(2, -1, 1), np.asarray(mode, np.int8).reshape(-1, 1),
                 np.asarray(frame, float).reshape(2, -1, 1), np.array([J]),
                 np.array(g, float).reshape(2, 1), np.array([gvalid]), kappa=KAPPA, h=H, mu=0.8,
                 x_end=X_END, barrier=BAR, scale_by_signal=scale, repulsion_limit=3.0,
                 tangential_gain=1.0, want_repulsion=alg2)


def test_mode_table_grows_on_detection_and_shrinks_on_leaving():
    r = run_avoid([[-1.4, -2.0], [0.0, 0.0]], [0, 0], [[1, 1], [0, 0]])
    assert r.mode[:, 0].tolist() == [1, 0]  # one in view gets mode 1, the other none
    r2 = run_avoid([[-1.6, -1.2], [0.0, 0.0]], r.mode[:, 0], r.frame[:, :, 0])
    assert r2.mode[:, 0].tolist() == [0, 1]


def test_detected_frame_is_kept_while_in_view():
    r = run_avoid([[-1.0], [-1.0]], [0], [[1.0], [0.0]], g=(0.0, 1.0))
    np.testing.assert_allclose(r.frame[:, 0, 0], [0.0, 1.0])
    r2 = run_avoid([[-1.0], [-1.0]], r.mode[:, 0], r.frame[:, :, 0], g=(1.0, 0.0))
    np.testing.assert_allclose(r2.frame[:, 0, 0], [0.0, 1.0])


def test_algorithm2_repulsion_behind_the_box_decides_the_side():
    """Trap (a): straight behind the box the face repels against the gradient; the mode adds a
    component toward its side: mode 1 -> -y', mode 2 -> +y'."""
    rel = [[-0.7], [0.0]]
    r1 = run_avoid(rel, [1], [[1.0], [0.0]])
    r2 = run_avoid(rel, [2], [[1.0], [0.0]])
    assert r1.avoiding[0] and r2.avoiding[0]
    assert r1.eta[0, 0] < 0 and r2.eta[0, 0] < 0  # away from the face
    assert r1.eta[1, 0] < 0 < r2.eta[1, 0]  # the side
    assert r1.eta[1, 0] == pytest.approx(-r2.eta[1, 0])
    B = BAR(np.array([0.3 ** 2]))[0]
    mag = -B / math.sqrt(1 + (B / 3.0) ** 2)
    np.testing.assert_allclose(r1.eta[:, 0], [-mag, -mag])  # n = -x', t = -y', gain 1


def test_repulsion_saturates_smoothly_and_stays_finite_inside_the_box():
    r = run_avoid([[0.0], [0.0]], [1], [[1.0], [0.0]])  # on top of the obstacle
    assert np.all(np.isfinite(r.eta)) and np.hypot(*r.eta[:, 0]) <= 3.0 * math.sqrt(2) + 1e-9
    assert r.in_box[0, 0]


def test_algorithm1_barrier_sum_is_scaled_by_the_signal():
    r = run_avoid([[-0.7], [0.0]], [1], [[1.0], [0.0]], J=-4.0, alg2=False, scale=True)
    assert r.barrier_sum[0] == pytest.approx(-25.0 * (0.4 - 0.09) ** 4 / 0.09 ** 2)
    assert np.all(r.eta == 0.0)
