"""Distributed least-squares gradient estimate (2.2, [5]-[8]) with own-sample memory (2.2.1),
the degeneracy indicator of [13] and the normalisation strategies of 2.2.2.

Layout: see ``companion.control.layout`` (rows leading, batch trailing).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.control.layout import safe_norm, sum_rows


def ls_moments(dx, dy, db, weight):
    """Sums of one block of least-squares rows: (a, b, c, p, q) with R^T R = [[a, b], [b, c]]
    and R^T b = [p, q]. dx, dy: rows of R, ``r_j - r_i`` [m], shape (K, *b); db: ``J_j - J_i``
    (K, *b); weight: 1 for a row that exists, 0 for padding."""
    wdx = weight * dx
    wdy = weight * dy
    return (sum_rows(wdx * dx), sum_rows(wdx * dy), sum_rows(wdy * dy),
            sum_rows(wdx * db), sum_rows(wdy * db))


def solve_moments(a, b, c, p, q, degeneracy_tol: float):
    """[8] g = (R^T R)^-1 R^T b from the moments, with the indicator I of [13]: valid where the
    smallest eigenvalue of R^T R exceeds ``degeneracy_tol`` [m^2] (fewer than d + 1 = 3
    independent points, or collinear ones, are degenerate). Invalid elements give g = 0.
    Returns (gx, gy, valid) [signal units / m]."""
    half_tr = 0.5 * (a + c)
    half_diff = 0.5 * (a - c)
    lam_min = half_tr - np.sqrt(half_diff * half_diff + b * b)
    valid = lam_min > degeneracy_tol
    det = a * c - b * b
    inv = valid / np.where(valid, det, 1.0)
    gx = (c * p - b * q) * inv
    gy = (a * q - b * p) * inv
    # A finite but absurd signal (|J| ~ 1e300) could still overflow: never hand on a non-finite.
    ok = np.isfinite(gx) & np.isfinite(gy)
    if not ok.all():
        gx = np.where(ok, gx, 0.0)
        gy = np.where(ok, gy, 0.0)
        valid = valid & ok
    return gx, gy, valid


def least_squares_gradient(dx, dy, db, weight, degeneracy_tol: float):
    """[5]-[8] for one block of rows (see ``ls_moments`` and ``solve_moments``)."""
    return solve_moments(*ls_moments(dx, dy, db, weight), degeneracy_tol)


def normalise_gradient(gx, gy, strategy: str, threshold: float):
    """2.2.2. "never": g; "always": g/|g|; "selective": g/|g| if |g| >= threshold else g
    (the thesis; discontinuous at the threshold); "saturate": g / max(|g|, threshold)
    (continuous: unit far away, tapering to 0 at the target)."""
    if strategy == "never":
        return gx, gy
    n = safe_norm(gx, gy)
    if strategy == "always":
        s = 1.0 / np.where(n > 0.0, n, 1.0)
    elif strategy == "selective":
        s = 1.0 / np.where(n >= threshold, n, 1.0)
    elif strategy == "saturate":
        s = 1.0 / np.maximum(n, threshold)
    else:
        raise ValueError(f"unknown normalisation {strategy!r}")
    return gx * s, gy * s


@dataclass
class SampleMemory:
    """An agent's own last ``size`` samples (2.2.1), a ring buffer per batch element.

    x, y: positions [m, world], value: the signal stored with them (J, or J_q for algorithm 1),
    used: whether the slot holds a sample; shapes (size, *b). head: next slot to write (*b).
    last_x, last_y: position of the newest sample (*b); has_last: any sample yet.
    """

    x: np.ndarray
    y: np.ndarray
    value: np.ndarray
    used: np.ndarray
    head: np.ndarray
    last_x: np.ndarray
    last_y: np.ndarray
    has_last: np.ndarray

    @classmethod
    def empty(cls, size: int, batch: tuple[int, ...]) -> "SampleMemory":
        z = np.zeros((size, *batch))
        return cls(z.copy(), z.copy(), z.copy(), np.zeros((size, *batch), bool),
                   np.zeros(batch, np.int64), np.zeros(batch), np.zeros(batch), np.zeros(batch, bool))

    @property
    def size(self) -> int:
        return self.x.shape[0]

    def push(self, x, y, value, min_spacing: float) -> np.ndarray:
        """Store (x, y, value) where the agent moved at least ``min_spacing`` [m] since its
        newest sample (or has none). Returns the mask of batch elements that stored."""
        dx = x - self.last_x
        dy = y - self.last_y
        store = ~self.has_last | (dx * dx + dy * dy >= min_spacing * min_spacing)
        if self.size == 0:
            return store
        for s in range(self.size):
            here = store & (self.head == s)
            np.copyto(self.x[s], x, where=here)
            np.copyto(self.y[s], y, where=here)
            np.copyto(self.value[s], value, where=here)
            self.used[s] |= here
        np.copyto(self.last_x, x, where=store)
        np.copyto(self.last_y, y, where=store)
        self.has_last |= store
        self.head = np.where(store, (self.head + 1) % self.size, self.head)
        return store
