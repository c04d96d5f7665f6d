"""Agent dynamics of the simulator: single integrator (the thesis' virtual drones), optional
first-order velocity lag, transport delay of the command (the ~700 ms the thesis measured,
3.2.1.3), sensing delay (the age of the pose the law sees) and per-step jitter of both.
Arrays (2, *b) [m, m/s, world frame]."""

from __future__ import annotations

import math

import numpy as np


class Dynamics:
    """pos <- pos + v dt, with v the command delayed by ``delay_s`` (a ring buffer of whole
    steps, zero velocity before the first command arrives) and filtered by a first-order lag of
    time constant ``lag_s`` (exact discretisation; 0 = none).

    ``sensing_delay_s``: what the agents observe (``observe``) is their position and velocity
    that many seconds ago. ``jitter_s``: each step, each agent's command delay and sensing delay
    grow by an independent uniform draw of whole steps in [0, jitter_s] (a late packet, a busy
    scheduler), never out of order beyond what a whole-step ring can hold.
    """

    def __init__(self, dt: float, shape: tuple[int, ...], lag_s: float = 0.0, delay_s: float = 0.0,
                 *, sensing_delay_s: float = 0.0, jitter_s: float = 0.0,
                 rng: np.random.Generator | None = None):
        if dt <= 0 or lag_s < 0 or delay_s < 0 or sensing_delay_s < 0 or jitter_s < 0:
            raise ValueError("dynamics: dt > 0, lag_s, delay_s, sensing_delay_s, jitter_s >= 0")
        self.dt = float(dt)
        self.shape = tuple(shape)
        self.delay_steps = int(round(delay_s / dt))
        self.sensing_steps = int(round(sensing_delay_s / dt))
        self.jitter_steps = int(round(jitter_s / dt))
        self.lag_alpha = 1.0 if lag_s == 0 else 1.0 - math.exp(-dt / lag_s)
        self.velocity = np.zeros(shape)  # actual velocity [m/s]
        self._rng = rng if rng is not None else np.random.default_rng(0)
        depth = self.delay_steps + self.jitter_steps + 1  # the command of now and the late ones
        self._ring = np.zeros((depth,) + self.shape) if depth > 1 else None
        sdepth = self.sensing_steps + self.jitter_steps + 1
        self._seen_pos = np.zeros((sdepth,) + self.shape) if sdepth > 1 else None
        self._seen_vel = np.zeros((sdepth,) + self.shape) if sdepth > 1 else None
        self._k = 0

    def _jitter(self) -> np.ndarray | int:
        if not self.jitter_steps:
            return 0
        # one draw per agent (the x and y of one agent are late together)
        return self._rng.integers(0, self.jitter_steps + 1, self.shape[1:])

    def observe(self, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """What the agents see now of their current state ``pos``: (position, velocity) of
        ``sensing_delay_s`` (+ jitter) ago. The velocity is the one the vehicle was flying at
        that moment, as an autopilot's estimate reports it."""
        if self._seen_pos is None:
            return pos, self.velocity
        depth = self._seen_pos.shape[0]
        slot = self._k % depth
        self._seen_pos[slot] = pos
        self._seen_vel[slot] = self.velocity
        lag = self.sensing_steps + self._jitter()
        lag = np.minimum(lag, self._k)  # before the start: the start
        idx = (self._k - lag) % depth
        if np.ndim(idx) == 0:
            return self._seen_pos[idx].copy(), self._seen_vel[idx].copy()
        take = np.broadcast_to(idx, self.shape[1:])[None, None]
        return (np.take_along_axis(self._seen_pos, take, axis=0)[0],
                np.take_along_axis(self._seen_vel, take, axis=0)[0])

    def step(self, pos: np.ndarray, command: np.ndarray) -> np.ndarray:
        """Advance one step with the command issued now; returns the new position."""
        if self._ring is not None:
            depth = self._ring.shape[0]
            self._ring[self._k % depth] = command
            late = self.delay_steps + self._jitter()
            if np.ndim(late) == 0:
                applied = (self._ring[(self._k - late) % depth].copy() if late <= self._k
                           else np.zeros(self.shape))
            else:
                take = np.broadcast_to((self._k - late) % depth, self.shape[1:])[None, None]
                applied = np.take_along_axis(self._ring, take, axis=0)[0]
                applied = np.where(late > self._k, 0.0, applied)
        else:
            applied = command
        self._k += 1
        if self.lag_alpha == 1.0:
            self.velocity = applied
        else:
            self.velocity = self.velocity + self.lag_alpha * (applied - self.velocity)
        return pos + self.velocity * self.dt
