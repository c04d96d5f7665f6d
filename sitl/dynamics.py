"""Vehicle dynamics: what a velocity command does to a virtual vehicle's position.

Each model is a tiny class with one method, ``step(dt, command) -> None``, that advances its
``position`` and ``velocity`` (world frame: x, y horizontal, z up; metres, m/s) by ``dt``
seconds under a commanded velocity (world frame, m/s). Models are chosen by name
(:data:`MODELS`) and configured per vehicle, so a swarm can be heterogeneous (thesis 3.3: a
hexarotor that answers slower than a quadrotor).

- ``single_integrator``: velocity = command at once (the thesis' virtual drones).
- ``first_order``: velocity follows the command with time constant ``lag_s``
  (dv/dt = (u - v) / lag_s), the simplest model of a real multicopter's velocity loop.

Every model also takes, from :class:`DynamicsSpec`:
- ``delay_s``: command delay: a velocity command takes effect this late (the thesis measured
  about 0.7 s from mocap to actuated velocity end to end);
- ``sense_delay_s``: sensing delay: the *reported* position and velocity (telemetry, the
  virtual OptiTrack, the autopilot's own estimate) are this old, as an estimator's or a
  camera's pipeline makes them;
- ``accel_limit``: |dv/dt| bound, horizontal and vertical separately [m/s^2] (None: none);
- ``noise_std``: standard deviation of white noise added to the *reported* position [m]
  (the truth stays clean, so the noise does not random-walk the vehicle).
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["DynamicsSpec", "Dynamics", "SingleIntegrator", "FirstOrderLag", "MODELS", "make_dynamics"]


@dataclass(frozen=True)
class DynamicsSpec:
    """How one vehicle responds to velocity commands (see module docstring)."""

    model: str = "first_order"
    lag_s: float = 0.15
    delay_s: float = 0.0
    sense_delay_s: float = 0.0
    accel_limit: float | None = None
    noise_std: float = 0.0
    seed: int | None = None

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ValueError(f"dynamics model {self.model!r} unknown; choose one of {sorted(MODELS)}")
        for name in ("lag_s", "delay_s", "sense_delay_s", "noise_std"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"dynamics {name} must be a finite number >= 0, got {v!r}")
        if self.model == "first_order" and self.lag_s <= 0:
            raise ValueError("dynamics lag_s must be > 0 for the first_order model")
        if self.accel_limit is not None and not (math.isfinite(self.accel_limit) and self.accel_limit > 0):
            raise ValueError(f"dynamics accel_limit must be > 0 or null, got {self.accel_limit!r}")

    @staticmethod
    def from_dict(d: dict) -> "DynamicsSpec":
        """Build from a mapping with the field names above (unknown keys are an error)."""
        known = {"model", "lag_s", "delay_s", "sense_delay_s", "accel_limit", "noise_std", "seed"}
        extra = set(d) - known
        if extra:
            raise ValueError(f"unknown dynamics keys {sorted(extra)}; known: {sorted(known)}")
        return DynamicsSpec(**d)


class Dynamics:
    """Shared part of every model: state, transport delay, acceleration limit, noise."""

    def __init__(self, spec: DynamicsSpec, position) -> None:
        self.spec = spec
        self.position = np.asarray(position, dtype=float).reshape(3).copy()
        self.velocity = np.zeros(3)
        self._t = 0.0
        self._queue: collections.deque[tuple[float, np.ndarray]] = collections.deque()
        self._delayed = np.zeros(3)
        self._sensed: collections.deque[tuple[float, np.ndarray, np.ndarray]] = collections.deque()
        self._rng = np.random.default_rng(spec.seed)

    def _delayed_command(self, command: np.ndarray) -> np.ndarray:
        """The command as it arrives ``delay_s`` late (zero before the first one arrives)."""
        if self.spec.delay_s <= 0:
            return command
        self._queue.append((self._t + self.spec.delay_s, command))
        while self._queue and self._queue[0][0] <= self._t + 1e-9:
            self._delayed = self._queue.popleft()[1]
        return self._delayed

    def _limit_accel(self, v_new: np.ndarray, dt: float) -> np.ndarray:
        a_max = self.spec.accel_limit
        if a_max is None:
            return v_new
        dv = v_new - self.velocity
        dv_h = dv[:2]
        n = float(np.hypot(dv_h[0], dv_h[1]))
        if n > a_max * dt:
            dv[:2] = dv_h * (a_max * dt / n)
        dv[2] = max(-a_max * dt, min(a_max * dt, dv[2]))
        return self.velocity + dv

    def step(self, dt: float, command) -> None:
        """Advance by dt [s] under a commanded world velocity [m/s] (finite, shape (3,))."""
        u = np.asarray(command, dtype=float).reshape(3)
        if not np.all(np.isfinite(u)):
            raise ValueError(f"velocity command must be finite, got {u.tolist()}")
        u = self._delayed_command(u.copy())
        v_new = self._limit_accel(self._response(dt, u), dt)
        self.position = self.position + 0.5 * (self.velocity + v_new) * dt
        self.velocity = v_new
        self._t += dt
        self._remember()

    def _remember(self) -> None:
        """Keep the states the sensing delay still has to report."""
        if self.spec.sense_delay_s <= 0:
            return
        q = self._sensed
        q.append((self._t, self.position.copy(), self.velocity.copy()))
        while len(q) > 1 and q[1][0] <= self._t - self.spec.sense_delay_s + 1e-9:
            q.popleft()

    def _sensed_state(self) -> tuple[np.ndarray, np.ndarray]:
        """(position, velocity) as sensed: ``sense_delay_s`` old (the oldest kept before that)."""
        if self.spec.sense_delay_s <= 0 or not self._sensed:
            return self.position, self.velocity
        _, p, v = self._sensed[0]
        return p, v

    def measured_velocity(self) -> np.ndarray:
        """Velocity as a sensor reports it: ``sense_delay_s`` old [m/s]."""
        return self._sensed_state()[1].copy()

    def _response(self, dt: float, u: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def measured_position(self) -> np.ndarray:
        """Position as a sensor reports it: truth ``sense_delay_s`` ago plus ``noise_std`` white noise [m]."""
        p = self._sensed_state()[0]
        if self.spec.noise_std <= 0:
            return p.copy()
        return p + self._rng.normal(0.0, self.spec.noise_std, 3)

    def set_state(self, position, velocity=(0.0, 0.0, 0.0)) -> None:
        """Teleport (used on the ground: a landed vehicle sits still)."""
        self.position = np.asarray(position, dtype=float).reshape(3).copy()
        self.velocity = np.asarray(velocity, dtype=float).reshape(3).copy()
        self._sensed.clear()   # a teleport is sensed at once (it only happens on the ground)


class SingleIntegrator(Dynamics):
    """x' = u (thesis virtual drones), with the shared delay/limit/noise options."""

    def _response(self, dt: float, u: np.ndarray) -> np.ndarray:
        return u


class FirstOrderLag(Dynamics):
    """v' = (u - v) / lag_s, integrated exactly over dt (stable for any dt)."""

    def _response(self, dt: float, u: np.ndarray) -> np.ndarray:
        k = 1.0 - math.exp(-dt / self.spec.lag_s)
        return self.velocity + k * (u - self.velocity)


MODELS: dict[str, type[Dynamics]] = {
    "single_integrator": SingleIntegrator,
    "first_order": FirstOrderLag,
}


def make_dynamics(spec: DynamicsSpec, position) -> Dynamics:
    """The model named by ``spec.model``, starting at rest at ``position`` (world, m)."""
    return MODELS[spec.model](spec, position)
