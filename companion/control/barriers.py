"""Barrier value functions of Table 1 (2.3.3), chosen by name, and the scaling [17].

z is the SQUARED Euclidean distance from the agent to its mode's barrier set [m^2]; rho is the
depth of the repulsion region in the same units. Every function is 0 for z >= rho and
negative inside. As z -> 0 the thesis' functions go to -infinity; we evaluate them at
z >= z_min (a finite cap) and clip |B| at ``cap``, so that nothing is ever infinite or NaN.
Works on arrays of any shape.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

BarrierFunction = Callable[[np.ndarray, float], np.ndarray]


def _scaled_log(z, rho):  # -(z - rho)^2 log(1/z)
    return -((z - rho) ** 2) * np.log(1.0 / z)


def _weakly_scaled_log(z, rho):  # -|z - rho| log(1/z)
    return -np.abs(z - rho) * np.log(1.0 / z)


def _unscaled_log(z, rho):  # -log(1/z)   (not zero at z = rho: the table's own discontinuity)
    return -np.log(1.0 / z)


def _scaled_inverse(z, rho):  # -(z - rho)^2 / z
    return -((z - rho) ** 2) / z


def _weakly_scaled_inverse(z, rho):  # -|z - rho| / z
    return -np.abs(z - rho) / z


def _unscaled_inverse(z, rho):  # -1/z   (not zero at z = rho either)
    return -1.0 / z


def _strongly_scaled_inverse(z, rho):  # -(rho - z)^3 / z
    return -((rho - z) ** 3) / z


def _strongly_scaled_inverse_squared(z, rho):  # -(rho - z)^4 / z^2, the thesis' choice
    d = rho - z
    d2 = d * d
    return -(d2 * d2) / (z * z)


#: Table 1, in the thesis' order, by the names scenario files use.
BARRIER_FUNCTIONS: dict[str, BarrierFunction] = {
    "scaled_log": _scaled_log,
    "weakly_scaled_log": _weakly_scaled_log,
    "unscaled_log": _unscaled_log,
    "scaled_inverse": _scaled_inverse,
    "weakly_scaled_inverse": _weakly_scaled_inverse,
    "unscaled_inverse": _unscaled_inverse,
    "strongly_scaled_inverse": _strongly_scaled_inverse,
    "strongly_scaled_inverse_squared": _strongly_scaled_inverse_squared,
}


def barrier_function(name: str) -> BarrierFunction:
    """The raw Table 1 function ``f(z, rho)`` for ``name`` (ValueError naming the known ones)."""
    try:
        return BARRIER_FUNCTIONS[name]
    except KeyError:
        raise ValueError(f"unknown barrier {name!r}; known: {', '.join(BARRIER_FUNCTIONS)}") from None


def make_barrier(name: str, rho: float, z_min: float, cap: float) -> Callable[..., np.ndarray]:
    """A configured barrier ``B(z, J=None)``: Table 1 function ``name``, 0 for z >= rho,
    evaluated at max(z, z_min), times (|J|+1)^2 of [17] when J is given, clipped to [-cap, 0].
    """
    f = barrier_function(name)
    rho = float(rho)
    z_min = float(z_min)
    cap = float(cap)

    def barrier(z: np.ndarray, J: np.ndarray | None = None) -> np.ndarray:
        z = np.asarray(z, dtype=float)
        zc = np.minimum(np.maximum(z, z_min), rho)  # inside [z_min, rho]: f is finite there
        inside = z < rho
        b = f(zc, rho)
        if J is not None:
            # [17]: B(z, J) = -(|J|+1)^2 (rho - z)^4 / z^2 ; |J| is bounded so the product stays finite
            j = np.minimum(np.abs(J), 1e6) + 1.0
            b = b * (j * j)
        b = np.minimum(b, 0.0)
        b = np.maximum(b, -cap)
        return b * inside

    barrier.__name__ = f"barrier_{name}"
    return barrier
