"""Formations ([15], [16], [24], explicit list) and the formation term of [9]/[13] with the
switching gain of 2.3.2 and the go-to-point term of 3.3.

Offsets F are relative positions [m, world frame], one row per formation slot.
"""

from __future__ import annotations

import math

import numpy as np

from companion.control.layout import sum_items

FORMATION_KINDS = ("circle", "asymmetric4", "rotating_circle", "list")


def formation_offsets(kind: str, count: int, radius: float, **kw) -> np.ndarray:
    """Offsets F, shape (count, 2) [m, world], slot i = row i (the thesis' agent i + 1).

    circle / rotating_circle (at t = 0): [15] F_i = A0 (cos(2 pi i/N), sin(2 pi i/N)), i = 1..N.
    asymmetric4: [16] (count must be 4). list: ``offsets=`` one [x, y] per agent.
    ``phase`` [rad] (keyword) rotates a circle.
    """
    if count < 1:
        raise ValueError(f"formation needs at least one agent, got {count}")
    if not (math.isfinite(radius) and radius >= 0):
        raise ValueError(f"formation radius must be >= 0, got {radius}")
    if kind in ("circle", "rotating_circle"):
        phase = float(kw.get("phase", 0.0))
        ang = 2.0 * np.pi * np.arange(1, count + 1) / count + phase
        return np.stack([radius * np.cos(ang), radius * np.sin(ang)], axis=1)
    if kind == "asymmetric4":
        if count != 4:
            raise ValueError(f"formation asymmetric4 ([16]) has 4 agents, got {count}")
        a = radius
        return np.array([[a, 2.0 / 3.0 * a], [0.5 * a, 1.1 * a], [0.0, 0.0], [-0.5 * a, 0.5 * a]])
    if kind == "list":
        off = np.asarray(kw.get("offsets"), dtype=float)
        if off.shape != (count, 2) or not np.all(np.isfinite(off)):
            raise ValueError(f"formation list needs {count} finite [x, y] rows, got shape {off.shape}")
        return off.copy()
    raise ValueError(f"unknown formation {kind!r}; known: {', '.join(FORMATION_KINDS)}")


def rotated_offsets(offsets: np.ndarray, omega: float, t: float) -> np.ndarray:
    """[24]: the formation at time t [s] rotated by omega * t [rad/s * s]; shape as offsets."""
    if omega == 0.0:
        return offsets
    c, s = math.cos(omega * t), math.sin(omega * t)
    x, y = offsets[..., 0], offsets[..., 1]
    return np.stack([c * x - s * y, s * x + c * y], axis=-1)


def formation_velocity(beta, e, nb_e, nb_mask, nbatch: int):
    """[9] u_f = -beta sum_{j in N_i} ((r_i - F_i) - (r_j - F_j)) over the ACTUAL neighbours.

    e: own r_i - F_i (2, *b) [m]; nb_e: neighbours' r_j - F_j (2, K, *b); nb_mask (K, *b) 1 for a
    neighbour heard, 0 otherwise; beta [1/s] scalar or (*b) (switching). Returns (2, *b) [m/s].
    """
    return -beta * sum_items(nb_mask * (e[:, None] - nb_e), nbatch)


def switched_gain(beta: float, avoiding: np.ndarray, mode: str) -> np.ndarray:
    """2.3.2: the formation gain is 0 while any of the agent's barrier values is non-zero
    (mode "hard"); "off" keeps beta always (Appendix C's failing alternative)."""
    if mode == "off":
        return np.full(np.shape(avoiding), float(beta))
    return beta * ~np.asarray(avoiding, bool)


def goto_velocity(gain: float, pos, goal: tuple[float, float]):
    """3.3: the term that holds the rotating formation's centre on a point: gain (goal - r_i),
    pos (2, *b) [m] -> (2, *b) [m/s]. (Literal reading: each agent is pulled toward the point
    itself, so the circle traced is smaller than A0, as Figure 24 shows.)"""
    g = np.asarray(goal, dtype=float).reshape((2,) + (1,) * (np.ndim(pos) - 1))
    return gain * (g - pos)
