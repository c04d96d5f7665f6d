"""companion.frames: known vectors and round trips for every conversion."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion import frames
from companion.frames import MOTIVE_Y_UP, MOTIVE_Z_UP, MotiveAxes, Quaternion

finite = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(finite, finite, finite)
angle = st.floats(min_value=-math.pi, max_value=math.pi, allow_nan=False)


@st.composite
def unit_quats(draw):
    c = [draw(st.floats(-1, 1, allow_nan=False)) for _ in range(4)]
    n = math.sqrt(sum(v * v for v in c))
    if n < 1e-3:
        return Quaternion.identity()
    return Quaternion(*(v / n for v in c))


# --------------------------------------------------------------- world <-> NED


def test_world_to_ned_known_vectors():
    assert frames.world_to_ned([1.0, 2.0, 3.0]).tolist() == [1.0, -2.0, -3.0]
    # 1 m up in world is 1 m "down = -1" in NED
    assert frames.world_to_ned([0, 0, 1]).tolist() == [0, 0, -1]
    assert frames.ned_to_world([5.0, -1.0, -2.5]).tolist() == [5.0, 1.0, 2.5]


def test_world_to_ned_is_a_proper_rotation_180_about_x():
    # Rotating a vector by the frame quaternion gives the same as the function.
    q = Quaternion.from_axis_angle([1, 0, 0], math.pi)
    v = np.array([0.3, -1.2, 2.0])
    assert np.allclose(q.rotate(v), frames.world_to_ned(v))


def test_world_to_ned_batches():
    p = np.arange(12.0).reshape(4, 3)
    out = frames.world_to_ned(p)
    assert out.shape == (4, 3)
    assert np.allclose(frames.ned_to_world(out), p)


@given(vec3)
def test_world_ned_round_trip(p):
    assert np.allclose(frames.ned_to_world(frames.world_to_ned(p)), p)
    assert np.allclose(frames.world_to_ned(frames.ned_to_world(p)), p)


def test_world_velocity_to_ned_2d_holds_altitude():
    v = frames.world_velocity_to_ned([0.5, 0.25])
    assert v.tolist() == [0.5, -0.25, 0.0]
    assert frames.world_velocity_to_ned([0.0, 0.0, 1.0]).tolist() == [0.0, 0.0, -1.0]
    assert np.allclose(frames.ned_velocity_to_world(frames.world_velocity_to_ned([1, 2, 3])), [1, 2, 3])


@pytest.mark.parametrize("bad", [[math.nan, 0.0], [0.0, math.inf], [1.0, 2.0, math.nan]])
def test_world_velocity_to_ned_refuses_non_finite(bad):
    with pytest.raises(ValueError, match="non-finite"):
        frames.world_velocity_to_ned(bad)


def test_world_velocity_to_ned_refuses_wrong_shape():
    with pytest.raises(ValueError, match="components"):
        frames.world_velocity_to_ned([1.0, 2.0, 3.0, 4.0])


def test_yaw_known_values():
    # nose along world +y (left of x) is west in NED: yaw -90 deg
    assert frames.world_yaw_to_ned(math.pi / 2) == pytest.approx(-math.pi / 2)
    assert frames.world_yaw_to_ned(0.0) == 0.0
    assert frames.world_yaw_to_ned(math.pi) == pytest.approx(math.pi)
    assert frames.ned_yaw_to_world(frames.world_yaw_to_ned(0.3)) == pytest.approx(0.3)


def test_world_quat_to_ned_known_yaw():
    q_world = frames.euler_zyx_to_quat(0.0, 0.0, math.pi / 2)  # FLU body yawed to +y
    q_ned = frames.world_quat_to_ned(q_world)
    roll, pitch, yaw = frames.quat_to_euler_zyx(q_ned)
    assert (roll, pitch) == (pytest.approx(0.0, abs=1e-12), pytest.approx(0.0, abs=1e-12))
    assert yaw == pytest.approx(-math.pi / 2)


def test_world_quat_to_ned_nose_up_pitch():
    # FLU body pitched nose-up (world: negative rotation about body y=left) is positive pitch in FRD.
    q_world = Quaternion.from_axis_angle([0, 1, 0], -0.2)
    _, pitch, _ = frames.quat_to_euler_zyx(frames.world_quat_to_ned(q_world))
    assert pitch == pytest.approx(0.2)


@given(unit_quats(), vec3)
def test_world_quat_to_ned_rotates_vectors_consistently(q, v):
    # Rotating a body vector then converting == converting body vector and orientation.
    lhs = frames.world_to_ned(q.rotate(v))
    rhs = frames.world_quat_to_ned(q).rotate(frames.world_to_ned(v))
    assert np.allclose(lhs, rhs, atol=1e-6)
    assert frames.ned_quat_to_world(frames.world_quat_to_ned(q)).same_rotation(q)


# --------------------------------------------------------------- Motive


def test_motive_y_up_known_vectors():
    # Motive (x, y=up, z) -> world (x, -z, y)
    assert frames.motive_to_world([1.0, 2.0, 3.0]).tolist() == [1.0, -3.0, 2.0]
    assert frames.world_to_motive([1.0, -3.0, 2.0]).tolist() == [1.0, 2.0, 3.0]
    # a marker 1.5 m above the floor in Motive is at world z = 1.5
    assert frames.motive_to_world([0, 1.5, 0])[2] == 1.5


def test_motive_yaw_about_up_is_world_yaw():
    q_motive = Quaternion.from_axis_angle([0, 1, 0], 0.7)  # turn about Motive's up axis
    q_world = frames.motive_quat_to_world(q_motive)
    roll, pitch, yaw = frames.quat_to_euler_zyx(q_world)
    assert yaw == pytest.approx(0.7)
    assert roll == pytest.approx(0.0, abs=1e-9) and pitch == pytest.approx(0.0, abs=1e-9)


def test_motive_z_up_is_identity():
    assert frames.motive_to_world([1, 2, 3], MOTIVE_Z_UP).tolist() == [1, 2, 3]
    q = Quaternion.from_axis_angle([1, 2, 3], 0.4)
    assert frames.motive_quat_to_world(q, MOTIVE_Z_UP).same_rotation(q)


def test_motive_axes_factory_and_custom_mapping():
    assert frames.motive_axes("y") == MOTIVE_Y_UP
    assert frames.motive_axes("Z") == MOTIVE_Z_UP
    custom = frames.motive_axes(mapping="z, x, y")  # world x = Motive z, world y = Motive x
    assert custom.to_world([1, 2, 3]).tolist() == [3, 1, 2]
    with pytest.raises(ValueError, match="up axis"):
        frames.motive_axes("w")


@pytest.mark.parametrize(
    "spec,message",
    [("x,y", "three"), ("x,x,y", "twice"), ("x,y,-z", "reflection"), ("x,q,z", "not one of")],
)
def test_motive_axes_rejects_bad_mappings(spec, message):
    with pytest.raises(ValueError, match=message):
        MotiveAxes.parse(spec)


@pytest.mark.parametrize("spec", ["x,-z,y", "x,y,z", "z,x,y", "-x,z,y", "y,-x,z", "-z,-x,y"])
@given(p=vec3, q=unit_quats())
@settings(max_examples=30)
def test_motive_round_trips_and_consistency(spec, p, q):
    axes = MotiveAxes.parse(spec)
    assert np.allclose(axes.from_world(axes.to_world(p)), p)
    assert axes.quat_from_world(axes.quat_to_world(q)).same_rotation(q, tol=1e-9)
    # orientation converted the same way as positions: R_world = M R_motive M^T
    qw = axes.quat_to_world(q)
    assert np.allclose(qw.rotation_matrix(), axes.m @ q.rotation_matrix() @ axes.m.T, atol=1e-9)


# --------------------------------------------------------------- quaternions, Euler, vision


def test_quaternion_orders():
    q = Quaternion.from_xyzw(0.1, 0.2, 0.3, 0.9)
    assert q.as_wxyz() == (0.9, 0.1, 0.2, 0.3)
    assert q.as_xyzw() == (0.1, 0.2, 0.3, 0.9)


def test_quaternion_rotate_known():
    q = Quaternion.from_axis_angle([0, 0, 1], math.pi / 2)
    assert np.allclose(q.rotate([1, 0, 0]), [0, 1, 0])
    with pytest.raises(ValueError):
        Quaternion(0, 0, 0, 0).normalized()


@given(
    st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1)
)
def test_euler_round_trip(roll, pitch, yaw):
    r, p, y = frames.quat_to_euler_zyx(frames.euler_zyx_to_quat(roll, pitch, yaw))
    assert (r, p, y) == (pytest.approx(roll, abs=1e-9), pytest.approx(pitch, abs=1e-9), pytest.approx(yaw, abs=1e-9))


def test_euler_matches_matrix_convention():
    # yaw then pitch then roll (Z-Y-X): R = Rz(yaw) Ry(pitch) Rx(roll)
    roll, pitch, yaw = 0.1, -0.3, 1.2
    cz, sz, cy, sy, cx, sx = (math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch), math.cos(roll), math.sin(roll))
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    assert np.allclose(frames.euler_zyx_to_quat(roll, pitch, yaw).rotation_matrix(), rz @ ry @ rx)


def test_pose_to_vision_frd_known():
    vp = frames.pose_to_vision_frd([1.0, 2.0, 1.5], frames.euler_zyx_to_quat(0, 0, math.pi / 4))
    assert vp.position == (1.0, -2.0, -1.5)
    assert vp.yaw == pytest.approx(-math.pi / 4)
    assert vp.roll == pytest.approx(0.0, abs=1e-12)
    assert frames.quat_to_euler_zyx(vp.q)[2] == pytest.approx(vp.yaw)


def test_pose_to_vision_frd_rejects_nan():
    with pytest.raises(ValueError, match="finite"):
        frames.pose_to_vision_frd([math.nan, 0, 0], Quaternion.identity())
    with pytest.raises(ValueError, match="finite"):
        frames.pose_to_vision_frd([0, 0, 0], Quaternion(math.nan, 0, 0, 0))


def test_motive_to_vision_chain():
    # A drone 1.2 m up, nose along Motive +x, in a Y-up Motive: PX4 sees z = -1.2, yaw 0.
    p_world = frames.motive_to_world([0.5, 1.2, -0.3])
    q_world = frames.motive_quat_to_world(Quaternion.identity())
    vp = frames.pose_to_vision_frd(p_world, q_world)
    assert vp.position == pytest.approx((0.5, -0.3, -1.2))
    assert (vp.roll, vp.pitch, vp.yaw) == (pytest.approx(0, abs=1e-12),) * 3


def test_world_velocity_to_body_frd():
    # nose along world +y: moving along world +y is forward; moving along world +x is to the right
    q = frames.euler_zyx_to_quat(0.0, 0.0, math.pi / 2)
    assert np.allclose(frames.world_velocity_to_body_frd([0.0, 1.0, 0.0], q), [1.0, 0.0, 0.0])
    assert np.allclose(frames.world_velocity_to_body_frd([1.0, 0.0, 0.0], q), [0.0, 1.0, 0.0])
    assert np.allclose(frames.world_velocity_to_body_frd([0.0, 0.0, 1.0], q), [0.0, 0.0, -1.0])
    with pytest.raises(ValueError):
        frames.world_velocity_to_body_frd([math.nan, 0, 0], q)


@given(unit_quats(), vec3)
def test_body_frd_velocity_consistent_with_ned_attitude(q, v):
    # the FRD body velocity, rotated by the NED attitude, is the NED velocity
    v_body = frames.world_velocity_to_body_frd(v, q)
    assert np.allclose(frames.world_quat_to_ned(q).rotate(v_body), frames.world_velocity_to_ned(v), atol=1e-6)
