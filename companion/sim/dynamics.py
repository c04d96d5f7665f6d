"""Agent dynamics of the simulator: single integrator (the thesis' virtual drones), optional
first-order velocity lag and transport delay of the command (the ~700 ms the thesis measured,
3.2.1.3). Arrays (2, *b) [m, m/s, world frame]."""

from __future__ import annotations

import math

import numpy as np


class Dynamics:
    """pos <- pos + v dt, with v the command delayed by ``delay_s`` (a ring buffer of whole
    steps, zero velocity before the first command arrives) and filtered by a first-order lag of
    time constant ``lag_s`` (exact discretisation; 0 = none)."""

    def __init__(self, dt: float, shape: tuple[int, ...], lag_s: float = 0.0, delay_s: float = 0.0):
        if dt <= 0 or lag_s < 0 or delay_s < 0:
            raise ValueError("dynamics: dt > 0, lag_s >= 0, delay_s >= 0")
        self.dt = float(dt)
        self.delay_steps = int(round(delay_s / dt))
        self.lag_alpha = 1.0 if lag_s == 0 else 1.0 - math.exp(-dt / lag_s)
        self.velocity = np.zeros(shape)  # actual velocity [m/s]
        self._ring = np.zeros((self.delay_steps,) + tuple(shape)) if self.delay_steps else None
        self._k = 0

    def step(self, pos: np.ndarray, command: np.ndarray) -> np.ndarray:
        """Advance one step with the command issued now; returns the new position."""
        if self._ring is not None:
            slot = self._k % self.delay_steps
            applied = self._ring[slot].copy()
            self._ring[slot] = command
        else:
            applied = command
        self._k += 1
        if self.lag_alpha == 1.0:
            self.velocity = applied
        else:
            self.velocity = self.velocity + self.lag_alpha * (applied - self.velocity)
        return pos + self.velocity * self.dt
