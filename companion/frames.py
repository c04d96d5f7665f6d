"""Every coordinate-frame conversion of the project, and nothing else.

Frames (all right-handed, metres, radians):

- **world**: the thesis' frame. x, y horizontal, z up. The control core, the
  simulator, scenarios and the mesh speak only this frame.
- **NED**: what PX4 flies. N = x, E = -y, D = -z: a 180 deg rotation about x.
  The SITL stub reports LOCAL_POSITION_NED in a world-aligned NED frame whose
  origin is the world origin, so ``ned_to_world(local_ned)`` is a world position.
- **FRD** (MAV_FRAME_LOCAL_FRD): the frame PX4 EKF2 fuses external vision in
  (VISION_POSITION_ESTIMATE, ODOMETRY). x Forward along world x, y Right, z Down:
  numerically the same rotation as world -> NED, but without a claim that x is north.
  Body frames follow the same rule: our body frame is FLU (x forward, y left, z up),
  PX4's is FRD.
- **Motive**: OptiTrack's frame, Y-up by default. How Motive's axes sit in the
  world depends on how the lab calibrated its ground plane, so it is an explicit,
  configurable :class:`MotiveAxes` mapping (default ``MOTIVE_Y_UP``:
  world x = Motive x, world y = -Motive z, world z = Motive y).

Quaternions are :class:`Quaternion` (w, x, y, z), Hamilton convention, rotating a
body-frame vector into the parent frame. NatNet sends (qx, qy, qz, qw); MAVSDK wants
(w, x, y, z): build a ``Quaternion`` at each edge and never pass bare tuples around.

A change of frame by a proper rotation R maps a position p to R p and an
orientation q to q_R * q * q_R^-1 (the body axes are re-expressed the same way, so
a body that is FLU in world becomes FRD in NED). Arrays of shape (..., 3) work
everywhere a vector is taken.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Quaternion",
    "world_to_ned",
    "ned_to_world",
    "world_velocity_to_ned",
    "ned_velocity_to_world",
    "world_quat_to_ned",
    "ned_quat_to_world",
    "world_yaw_to_ned",
    "ned_yaw_to_world",
    "MotiveAxes",
    "MOTIVE_Y_UP",
    "MOTIVE_Z_UP",
    "motive_axes",
    "motive_to_world",
    "world_to_motive",
    "motive_quat_to_world",
    "world_quat_to_motive",
    "VisionPoseFRD",
    "pose_to_vision_frd",
    "world_velocity_to_body_frd",
    "quat_to_euler_zyx",
    "euler_zyx_to_quat",
]


# --------------------------------------------------------------------------- quaternions


@dataclass(frozen=True)
class Quaternion:
    """Unit quaternion (w, x, y, z), Hamilton convention, body -> parent frame."""

    w: float
    x: float
    y: float
    z: float

    @staticmethod
    def identity() -> "Quaternion":
        return Quaternion(1.0, 0.0, 0.0, 0.0)

    @staticmethod
    def from_xyzw(qx: float, qy: float, qz: float, qw: float) -> "Quaternion":
        """From NatNet's order (qx, qy, qz, qw)."""
        return Quaternion(float(qw), float(qx), float(qy), float(qz))

    @staticmethod
    def from_axis_angle(axis, angle_rad: float) -> "Quaternion":
        a = np.asarray(axis, dtype=float)
        n = float(np.linalg.norm(a))
        if not math.isfinite(n) or n == 0.0:
            raise ValueError(f"rotation axis must be a finite non-zero vector, got {axis!r}")
        a = a / n
        s = math.sin(angle_rad / 2.0)
        return Quaternion(math.cos(angle_rad / 2.0), a[0] * s, a[1] * s, a[2] * s)

    def as_wxyz(self) -> tuple[float, float, float, float]:
        return (self.w, self.x, self.y, self.z)

    def as_xyzw(self) -> tuple[float, float, float, float]:
        return (self.x, self.y, self.z, self.w)

    def norm(self) -> float:
        return math.sqrt(self.w**2 + self.x**2 + self.y**2 + self.z**2)

    def normalized(self) -> "Quaternion":
        n = self.norm()
        if not math.isfinite(n) or n < 1e-9:
            raise ValueError(f"quaternion cannot be normalised: {self.as_wxyz()!r}")
        return Quaternion(self.w / n, self.x / n, self.y / n, self.z / n)

    def conjugate(self) -> "Quaternion":
        return Quaternion(self.w, -self.x, -self.y, -self.z)

    def __mul__(self, o: "Quaternion") -> "Quaternion":
        """Hamilton product self * o (apply o first, then self)."""
        w1, x1, y1, z1 = self.as_wxyz()
        w2, x2, y2, z2 = o.as_wxyz()
        return Quaternion(
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        )

    def rotation_matrix(self) -> np.ndarray:
        """3x3 matrix R with v_parent = R @ v_body (for a unit quaternion)."""
        w, x, y, z = self.normalized().as_wxyz()
        return np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
            ]
        )

    def rotate(self, v) -> np.ndarray:
        """Rotate body-frame vector(s) (..., 3) into the parent frame."""
        return np.asarray(v, dtype=float) @ self.rotation_matrix().T

    def same_rotation(self, o: "Quaternion", tol: float = 1e-9) -> bool:
        """True if self and o are the same rotation (q and -q are)."""
        d = abs(self.w * o.w + self.x * o.x + self.y * o.y + self.z * o.z)
        return abs(d - self.norm() * o.norm()) <= tol


def _quat_from_matrix(m: np.ndarray) -> Quaternion:
    """Quaternion of a proper rotation matrix (Shepperd's method, stable everywhere)."""
    t = np.trace(m)
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        q = Quaternion(0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = Quaternion((m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s)
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = Quaternion((m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s)
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = Quaternion((m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s)
    return q.normalized()


def _change_frame(q_r: Quaternion, q: Quaternion) -> Quaternion:
    """Re-express orientation q (body->A) in frame B where v_B = R v_A and body axes follow."""
    return q_r * q * q_r.conjugate()


# --------------------------------------------------------------------------- world <-> NED

# world -> NED is diag(1, -1, -1): a 180 deg rotation about x, its own inverse.
_WORLD_TO_NED = np.diag([1.0, -1.0, -1.0])
_Q_WORLD_TO_NED = Quaternion(0.0, 1.0, 0.0, 0.0)


def world_to_ned(p_world) -> np.ndarray:
    """World (x, y, z-up) [m] -> NED (N=x, E=-y, D=-z) [m]. Works on (..., 3)."""
    return np.asarray(p_world, dtype=float) * np.array([1.0, -1.0, -1.0])


def ned_to_world(p_ned) -> np.ndarray:
    """NED [m] -> world (x=N, y=-E, z=-D) [m]. Works on (..., 3)."""
    return np.asarray(p_ned, dtype=float) * np.array([1.0, -1.0, -1.0])


def world_velocity_to_ned(v_world) -> np.ndarray:
    """World velocity [m/s] -> NED velocity (north, east, down) [m/s].

    Accepts (..., 2) horizontal velocities (vertical taken as 0, i.e. hold
    altitude) or (..., 3). Always returns (..., 3). Raises ValueError on a
    non-finite input: nothing downstream may ever command a NaN velocity.
    """
    v = np.asarray(v_world, dtype=float)
    if v.shape[-1] == 2:
        v = np.concatenate([v, np.zeros(v.shape[:-1] + (1,))], axis=-1)
    if v.shape[-1] != 3:
        raise ValueError(f"velocity must have 2 or 3 components, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"refusing to convert a non-finite velocity: {v.tolist()}")
    return world_to_ned(v)


def ned_velocity_to_world(v_ned) -> np.ndarray:
    """NED velocity [m/s] -> world velocity [m/s], (..., 3)."""
    return ned_to_world(v_ned)


def world_quat_to_ned(q_world: Quaternion) -> Quaternion:
    """Orientation of an FLU body in world -> orientation of its FRD body in NED."""
    # q_r * (w,x,y,z) * q_r^-1 for q_r = 180 deg about x is (w, x, -y, -z).
    return Quaternion(q_world.w, q_world.x, -q_world.y, -q_world.z)


def ned_quat_to_world(q_ned: Quaternion) -> Quaternion:
    """Orientation of an FRD body in NED -> its FLU body in world (self-inverse)."""
    return Quaternion(q_ned.w, q_ned.x, -q_ned.y, -q_ned.z)


def world_yaw_to_ned(yaw_world_rad: float) -> float:
    """World heading (from +x, counter-clockwise about z-up) -> NED yaw (from N, clockwise), (-pi, pi]."""
    return _wrap_pi(-yaw_world_rad)


def ned_yaw_to_world(yaw_ned_rad: float) -> float:
    """NED yaw -> world heading, (-pi, pi]."""
    return _wrap_pi(-yaw_ned_rad)


def _wrap_pi(a: float) -> float:
    w = math.atan2(math.sin(a), math.cos(a))
    return math.pi if w == -math.pi else w


# --------------------------------------------------------------------------- Motive <-> world

_AXIS_INDEX = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class MotiveAxes:
    """Where Motive's axes sit in the world frame, as the lab calibrated them.

    ``spec`` gives world x, y, z in terms of signed Motive axes, e.g. ``"x,-z,y"``
    means world x = Motive x, world y = -Motive z, world z = Motive y (the default
    for Motive's Y-up). The mapping must be a proper rotation (a reflection would
    turn every quaternion inside out), which :meth:`parse` checks.
    """

    spec: str
    matrix: tuple[tuple[float, float, float], ...]  # world = M @ motive

    @staticmethod
    def parse(spec: str) -> "MotiveAxes":
        parts = [p.strip().lower() for p in str(spec).split(",")]
        if len(parts) != 3:
            raise ValueError(f"Motive axis mapping {spec!r}: need three comma-separated axes like 'x,-z,y'")
        m = np.zeros((3, 3))
        used: set[int] = set()
        for row, part in enumerate(parts):
            sign = -1.0 if part.startswith("-") else 1.0
            name = part.lstrip("+-")
            if name not in _AXIS_INDEX:
                raise ValueError(f"Motive axis mapping {spec!r}: {part!r} is not one of x, y, z, -x, -y, -z")
            col = _AXIS_INDEX[name]
            if col in used:
                raise ValueError(f"Motive axis mapping {spec!r}: Motive axis {name} used twice")
            used.add(col)
            m[row, col] = sign
        if round(np.linalg.det(m)) != 1:
            raise ValueError(
                f"Motive axis mapping {spec!r} is a reflection (left-handed); flip the sign of one axis"
            )
        return MotiveAxes(",".join(parts), tuple(tuple(float(v) for v in r) for r in m))

    @property
    def m(self) -> np.ndarray:
        return np.array(self.matrix)

    @property
    def quaternion(self) -> Quaternion:
        """Rotation taking Motive-frame vectors to world-frame vectors."""
        return _quat_from_matrix(self.m)

    def to_world(self, p_motive) -> np.ndarray:
        return np.asarray(p_motive, dtype=float) @ self.m.T

    def from_world(self, p_world) -> np.ndarray:
        return np.asarray(p_world, dtype=float) @ self.m

    def quat_to_world(self, q_motive: Quaternion) -> Quaternion:
        return _change_frame(self.quaternion, q_motive)

    def quat_from_world(self, q_world: Quaternion) -> Quaternion:
        return _change_frame(self.quaternion.conjugate(), q_world)


MOTIVE_Y_UP = MotiveAxes.parse("x,-z,y")
MOTIVE_Z_UP = MotiveAxes.parse("x,y,z")


def motive_axes(up_axis: str = "y", mapping: str | None = None) -> MotiveAxes:
    """The Motive mapping for a lab: an explicit ``mapping`` wins, else by ``up_axis`` ("y" or "z")."""
    if mapping:
        return MotiveAxes.parse(mapping)
    up = str(up_axis).lower()
    if up == "y":
        return MOTIVE_Y_UP
    if up == "z":
        return MOTIVE_Z_UP
    raise ValueError(f"Motive up axis must be 'y' or 'z', got {up_axis!r} (or give an explicit mapping)")


def motive_to_world(p_motive, axes: MotiveAxes = MOTIVE_Y_UP) -> np.ndarray:
    """Motive position(s) (..., 3) [m] -> world [m]."""
    return axes.to_world(p_motive)


def world_to_motive(p_world, axes: MotiveAxes = MOTIVE_Y_UP) -> np.ndarray:
    """World position(s) (..., 3) [m] -> Motive [m] (what a virtual OptiTrack sends)."""
    return axes.from_world(p_world)


def motive_quat_to_world(q_motive: Quaternion, axes: MotiveAxes = MOTIVE_Y_UP) -> Quaternion:
    """Rigid-body orientation in Motive -> in world (body axes remapped alike)."""
    return axes.quat_to_world(q_motive)


def world_quat_to_motive(q_world: Quaternion, axes: MotiveAxes = MOTIVE_Y_UP) -> Quaternion:
    return axes.quat_from_world(q_world)


# --------------------------------------------------------------------------- Euler and vision


def quat_to_euler_zyx(q: Quaternion) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad], aerospace Z-Y-X order (what MAVLink attitude fields use)."""
    w, x, y, z = q.normalized().as_wxyz()
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    sp = max(-1.0, min(1.0, 2 * (w * y - z * x)))
    pitch = math.asin(sp)
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def euler_zyx_to_quat(roll: float, pitch: float, yaw: float) -> Quaternion:
    """Inverse of :func:`quat_to_euler_zyx`."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return Quaternion(
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


@dataclass(frozen=True)
class VisionPoseFRD:
    """A mocap pose as PX4 EKF2 fuses it (MAV_FRAME_LOCAL_FRD, body FRD).

    position: (x forward, y right, z down) [m]; q: body FRD -> local FRD;
    roll, pitch, yaw [rad] the same attitude in Z-Y-X Euler angles
    (VISION_POSITION_ESTIMATE carries Euler angles, ODOMETRY the quaternion).
    """

    position: tuple[float, float, float]
    q: Quaternion
    roll: float
    pitch: float
    yaw: float


def pose_to_vision_frd(position_world, q_world: Quaternion) -> VisionPoseFRD:
    """World pose (position [m], FLU body orientation) -> the FRD pose to send PX4.

    Raises ValueError for non-finite input: a NaN vision estimate would poison EKF2.
    """
    p = np.asarray(position_world, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"vision position must be 3 finite numbers, got {p.tolist()}")
    if not all(math.isfinite(c) for c in q_world.as_wxyz()):
        raise ValueError(f"vision orientation must be finite, got {q_world.as_wxyz()}")
    frd = world_to_ned(p)
    q = world_quat_to_ned(q_world.normalized())
    roll, pitch, yaw = quat_to_euler_zyx(q)
    return VisionPoseFRD((float(frd[0]), float(frd[1]), float(frd[2])), q, roll, pitch, yaw)


def world_velocity_to_body_frd(v_world, q_world: Quaternion) -> np.ndarray:
    """World velocity [m/s] -> the same velocity in the vehicle's FRD body axes [m/s]
    (ODOMETRY with child_frame_id MAV_FRAME_BODY_FRD). q_world: FLU body -> world."""
    v = np.asarray(v_world, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"velocity must be 3 finite numbers, got {v.tolist()}")
    v_flu = q_world.normalized().rotation_matrix().T @ v
    return v_flu * np.array([1.0, -1.0, -1.0])
