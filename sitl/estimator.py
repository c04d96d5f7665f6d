"""An EKF-like estimate error: slow, smooth and random-walk-like, never white.

PX4's EKF2 with GPS as the height reference (EKF2_HGT_REF = 1) fuses SIH's GPS altitude,
which is noisy by decimetres; what a client sees is not that noise but the filter's answer
to it: a height that wanders by a few decimetres over seconds, on the ground as in the air,
so the ground is not at z = 0 and neither is home (set from the estimate at arming). The
horizontal position wanders the same way, by less.

Each axis is a second-order Gauss-Markov process: a random walk pulled back to zero with
time constant ``WANDER_TAU_S`` (an Ornstein-Uhlenbeck process), smoothed by a first-order
filter of ``SMOOTH_TAU_S`` as the EKF smooths it. :attr:`offset` is the estimate minus the
truth [m, world]: a position hold flies the estimate, so the truth sits off by the error.

The horizontal velocity estimate has its own error of the same kind, :attr:`velocity_offset`
[m/s, world]: measured against SIH's ground truth, PX4's velocity estimate is off by a few
tenths of a m/s for seconds at a time while its position estimate stays close to the truth.
PX4 flies its velocity estimate, so a velocity setpoint flies the truth off by that error and
the vehicle drifts, which only a position component in the setpoint takes out.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["EstimatorError", "WANDER_TAU_S", "SMOOTH_TAU_S"]

WANDER_TAU_S = 5.0
SMOOTH_TAU_S = 2.0


class EstimatorError:
    """The error of one vehicle's position estimate; ``std_m`` per world axis (x, y, z)."""

    def __init__(self, std_xy_m: float, std_z_m: float, seed: int | None = None,
                 std_v_mps: float = 0.0) -> None:
        for name, v in (("std_xy_m", std_xy_m), ("std_z_m", std_z_m), ("std_v_mps", std_v_mps)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"estimator {name} must be a finite number >= 0, got {v!r}")
        # one process per axis: x, y, z of the position, then x, y of the velocity
        self.std = np.array([std_xy_m, std_xy_m, std_z_m, std_v_mps, std_v_mps], dtype=float)
        # the smoothing lowers the walk's spread: drive it harder so that offset has std_m
        self._walk_std = self.std * math.sqrt((WANDER_TAU_S + SMOOTH_TAU_S) / WANDER_TAU_S)
        self._rng = np.random.default_rng(seed)
        self._walk = self._rng.normal(0.0, 1.0, 5) * self.std      # start in the stationary spread
        self._error = self._walk.copy()

    @property
    def offset(self) -> np.ndarray:
        """Position estimate minus truth (3,) [m, world]."""
        return self._error[:3]

    @property
    def velocity_offset(self) -> np.ndarray:
        """Horizontal velocity estimate minus truth (3,) [m/s, world], z = 0."""
        return np.array([self._error[3], self._error[4], 0.0])

    @property
    def active(self) -> bool:
        return bool(np.any(self.std > 0))

    def step(self, dt: float) -> None:
        if dt <= 0 or not self.active:
            return
        a = math.exp(-dt / WANDER_TAU_S)
        self._walk = a * self._walk + self._walk_std * math.sqrt(1.0 - a * a) * self._rng.normal(0.0, 1.0, 5)
        b = math.exp(-dt / SMOOTH_TAU_S)
        self._error = self._walk + b * (self._error - self._walk)
