"""An EKF-like estimate error: slow, smooth and random-walk-like, never white.

PX4's EKF2 with GPS as the height reference (EKF2_HGT_REF = 1) fuses SIH's GPS altitude,
which is noisy by decimetres; what a client sees is not that noise but the filter's answer
to it: a height that wanders by a few decimetres over seconds, on the ground as in the air,
so the ground is not at z = 0 and neither is home (set from the estimate at arming). The
horizontal position wanders the same way, by less.

Each axis is a second-order Gauss-Markov process: a random walk pulled back to zero with
time constant ``WANDER_TAU_S`` (an Ornstein-Uhlenbeck process), smoothed by a first-order
filter of ``SMOOTH_TAU_S`` as the EKF smooths it. :attr:`offset` is the estimate minus the
truth [m, world]. The velocity estimate stays clean (the EKF has GPS velocity and the IMU
for it): a position hold flies the estimate, so the truth sits off by the error, while a
velocity setpoint flies the truth and the reported position wanders by the error.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["EstimatorError", "WANDER_TAU_S", "SMOOTH_TAU_S"]

WANDER_TAU_S = 5.0
SMOOTH_TAU_S = 2.0


class EstimatorError:
    """The error of one vehicle's position estimate; ``std_m`` per world axis (x, y, z)."""

    def __init__(self, std_xy_m: float, std_z_m: float, seed: int | None = None) -> None:
        for name, v in (("std_xy_m", std_xy_m), ("std_z_m", std_z_m)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"estimator {name} must be a finite number >= 0, got {v!r}")
        self.std = np.array([std_xy_m, std_xy_m, std_z_m], dtype=float)
        # the smoothing lowers the walk's spread: drive it harder so that offset has std_m
        self._walk_std = self.std * math.sqrt((WANDER_TAU_S + SMOOTH_TAU_S) / WANDER_TAU_S)
        self._rng = np.random.default_rng(seed)
        self._walk = self._rng.normal(0.0, 1.0, 3) * self.std      # start in the stationary spread
        self.offset = self._walk.copy()

    @property
    def active(self) -> bool:
        return bool(np.any(self.std > 0))

    def step(self, dt: float) -> None:
        if dt <= 0 or not self.active:
            return
        a = math.exp(-dt / WANDER_TAU_S)
        self._walk = a * self._walk + self._walk_std * math.sqrt(1.0 - a * a) * self._rng.normal(0.0, 1.0, 3)
        b = math.exp(-dt / SMOOTH_TAU_S)
        self.offset = self._walk + b * (self.offset - self._walk)
