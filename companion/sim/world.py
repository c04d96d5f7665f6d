"""The world of the simulation: the target's signal (eq [4] and optional other unimodal
fields, optional additive noise) and point obstacles. Sensing of obstacles within kappa is
``companion.control.obstacles.sensed`` (the controller applies the same test)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SIGNAL_KINDS = ("quadratic", "gaussian", "inverse_square")


def _get(spec, name, default=None):
    if isinstance(spec, dict):
        return spec.get(name, default)
    return getattr(spec, name, default)


@dataclass(frozen=True)
class Signal:
    """A scalar field with its maximum at ``target`` [m, world].

    quadratic [4]: J = -(r - r*)^T P (r - r*); gaussian: amplitude exp(-|r - r*|^2 / (2 w^2));
    inverse_square: amplitude / (|r - r*|^2 + w^2). noise_std: additive Gaussian measurement
    noise (applied by the simulator per sample; the thesis assumes none).
    """

    kind: str = "quadratic"
    target: tuple[float, float] = (0.0, 0.0)
    P: tuple[tuple[float, float], tuple[float, float]] = ((1.0, 0.0), (0.0, 1.0))
    amplitude: float = 1.0
    width_m: float = 1.0
    noise_std: float = 0.0

    def __post_init__(self):
        if self.kind not in SIGNAL_KINDS:
            raise ValueError(f"signal kind {self.kind!r} unknown; known: {', '.join(SIGNAL_KINDS)}")
        P = np.asarray(self.P, dtype=float)
        if P.shape != (2, 2) or not np.all(np.isfinite(P)):
            raise ValueError(f"signal P must be a finite 2x2 matrix, got {self.P!r}")
        if self.kind == "quadratic" and np.min(np.linalg.eigvalsh(0.5 * (P + P.T))) <= 0:
            raise ValueError("signal P must be positive definite ([4])")
        if not (self.width_m > 0 and math.isfinite(self.amplitude) and self.noise_std >= 0):
            raise ValueError("signal width_m must be > 0, amplitude finite, noise_std >= 0")

    @classmethod
    def from_spec(cls, spec) -> "Signal":
        """From a scenario's ``signal`` (``companion.scenario.SignalSpec``) or a dict."""
        P = _get(spec, "P", ((1.0, 0.0), (0.0, 1.0)))
        return cls(kind=_get(spec, "kind", "quadratic"), target=tuple(map(float, _get(spec, "target"))),
                   P=tuple(tuple(map(float, row)) for row in P),
                   amplitude=float(_get(spec, "amplitude", 1.0)), width_m=float(_get(spec, "width_m", 1.0)),
                   noise_std=float(_get(spec, "noise_std", 0.0)))

    def value(self, positions) -> np.ndarray:
        """J at positions (..., 2) [m, world] -> (...), noise-free."""
        p = np.asarray(positions, dtype=float)
        return self.value_xy(np.moveaxis(p, -1, 0))

    def value_xy(self, pos, target=None) -> np.ndarray:
        """J at pos (2, ...) [m]; target (2, ...) broadcastable (per-trial targets), default r*."""
        if target is None:
            target = np.asarray(self.target, dtype=float).reshape((2,) + (1,) * (np.ndim(pos) - 1))
        dx = pos[0] - target[0]
        dy = pos[1] - target[1]
        if self.kind == "quadratic":
            (a, b), (c, d) = self.P
            return -(a * dx * dx + (b + c) * dx * dy + d * dy * dy)
        r2 = dx * dx + dy * dy
        w2 = self.width_m * self.width_m
        if self.kind == "gaussian":
            return self.amplitude * np.exp(-r2 / (2.0 * w2))
        return self.amplitude / (r2 + w2)
