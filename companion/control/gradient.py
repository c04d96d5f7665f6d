"""Distributed least-squares gradient estimate (2.2, [5]-[8]) with own-sample memory (2.2.1),
the degeneracy indicator of [13] and the normalisation strategies of 2.2.2.

Layout: ``companion.control.layout`` (items before batch, batch trailing).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.control.layout import stack_pair, sum_items


#: The order of the least-squares moments in S (5, *b): R^T R = [[Sxx, Sxy], [Sxy, Syy]] and
#: R^T b = [Sxb, Syb], with R's rows (dx, dy) = r_j - r_i and b's values db = J_j - J_i ([7]).
MOMENTS = ("Sxx", "Sxy", "Syy", "Sxb", "Syb")


def ls_moments(rows: np.ndarray, weight: np.ndarray, nbatch: int) -> np.ndarray:
    """The sums R^T R and R^T b of [8] over the least-squares rows, as S (5, *b) in the order
    of ``MOMENTS``. rows: (3, K, *b) = (dx, dy [m], db), one row of [7] each; weight: (K, *b)
    (or broadcastable) 1 for a row that exists, 0 for padding. The moments of two sets of rows
    add up (neighbours + own memory)."""
    dx, dy, db = rows[0], rows[1], rows[2]
    wx = dx * weight
    wy = dy * weight
    # each moment's products written straight into its slot: the rows are the largest arrays
    # of a batched tick, so they are not copied again
    products = np.empty((5,) + wx.shape)
    xx, xy, yy, xb, yb = products  # per row: the terms that Sxx, ..., Syb sum
    np.multiply(wx, dx, out=xx)
    np.multiply(wx, dy, out=xy)
    np.multiply(wy, dy, out=yy)
    np.multiply(wx, db, out=xb)
    np.multiply(wy, db, out=yb)
    return sum_items(products, nbatch)


def smallest_eigenvalue(Sxx, Sxy, Syy):
    """Smallest eigenvalue of the symmetric 2x2 R^T R = [[Sxx, Sxy], [Sxy, Syy]] [m^2]."""
    half_diff = 0.5 * (Sxx - Syy)
    return 0.5 * (Sxx + Syy) - np.sqrt(half_diff * half_diff + Sxy * Sxy)


def solve_moments(S: np.ndarray, degeneracy_tol: float):
    """[8] g = (R^T R)^-1 R^T b from the moments S (``MOMENTS``), with the indicator I of [13]:
    valid where the smallest eigenvalue of R^T R exceeds ``degeneracy_tol`` [m^2] (fewer than
    d + 1 = 3 independent points, or collinear ones, are degenerate; the test is on the
    eigenvalue, not on an exact zero determinant). Invalid elements give g = 0.
    Returns (g (2, *b), valid (*b))."""
    Sxx, Sxy, Syy, Sxb, Syb = S[0], S[1], S[2], S[3], S[4]
    valid = smallest_eigenvalue(Sxx, Sxy, Syy) > degeneracy_tol
    # the explicit inverse of the 2x2: (R^T R)^-1 = [[Syy, -Sxy], [-Sxy, Sxx]] / det
    det = Sxx * Syy - Sxy * Sxy
    inv_det = valid / np.where(valid, det, 1.0)  # 1/det where valid, else 0: g = 0 (I = 0)
    gx = (Syy * Sxb - Sxy * Syb) * inv_det
    gy = (Sxx * Syb - Sxy * Sxb) * inv_det
    g = stack_pair(gx, gy)
    # A finite but absurd signal (|J| ~ 1e300) could still overflow: never hand on a non-finite.
    # (The sum is finite whenever every element is: one reduction instead of two; a sum that
    # overflows only sends finite g through the exact check below, which keeps it.)
    if not math.isfinite(g.sum()):
        ok = np.isfinite(g).all(axis=0)
        g = np.where(ok, g, 0.0)
        valid = valid & ok
    return g, valid


def least_squares_gradient(rows, weight, degeneracy_tol: float):
    """[5]-[8] for rows (3, K, *b) and weights (K, *b): (g (2, *b), valid (*b))."""
    rows = np.asarray(rows, dtype=float)
    return solve_moments(ls_moments(rows, np.asarray(weight, float), rows.ndim - 2), degeneracy_tol)


def normalise_gradient(g: np.ndarray, strategy: str, threshold: float) -> np.ndarray:
    """2.2.2 on g (2, *b). "never": g; "always": g/|g|; "selective": g/|g| if |g| >= threshold
    else g (the thesis; discontinuous at the threshold); "saturate": g / max(|g|, threshold)
    (continuous: unit far away, tapering to 0 at the target)."""
    if strategy == "never":
        return g
    n = np.hypot(g[0], g[1])
    if strategy == "always":
        s = 1.0 / np.where(n > 0.0, n, 1.0)
    elif strategy == "selective":
        s = 1.0 / np.where(n >= threshold, n, 1.0)
    elif strategy == "saturate":
        s = 1.0 / np.maximum(n, threshold)
    else:
        raise ValueError(f"unknown normalisation {strategy!r}")
    return g * s


@dataclass
class SampleMemory:
    """An agent's own last ``size`` samples (2.2.1), a ring buffer per batch element.

    data: (3, size, *b): x [m], y [m], value (J, or J_q for algorithm 1); used: (size, *b)
    whether the slot holds a sample; head: next slot to write (*b); last: (2, *b) position of the
    newest sample; has_last (*b).
    """

    data: np.ndarray
    used: np.ndarray
    head: np.ndarray
    last: np.ndarray
    has_last: np.ndarray

    @classmethod
    def empty(cls, size: int, batch: tuple[int, ...]) -> "SampleMemory":
        return cls(np.zeros((3, size, *batch)), np.zeros((size, *batch)), np.zeros(batch, np.int64),
                   np.zeros((2, *batch)), np.zeros(batch, bool))

    @property
    def size(self) -> int:
        return self.data.shape[1]

    def push(self, own: np.ndarray, min_spacing: float) -> np.ndarray:
        """Store own = (x, y, value) (3, *b) where the agent moved at least ``min_spacing`` [m]
        since its newest sample (or has none yet). Returns the mask of elements that stored."""
        d = own[:2] - self.last
        dd = d * d
        store = ~self.has_last | (dd[0] + dd[1] >= min_spacing * min_spacing)
        if self.size == 0 or not np.count_nonzero(store):
            return store
        if store.size == 1:  # one agent (flight's batch of one): plain indexing, same writes
            at = (0,) * store.ndim
            h = int(self.head[at])
            self.data[(slice(None), h) + at] = own[(slice(None),) + at]
            self.used[(h,) + at] = 1.0
            self.last[(slice(None),) + at] = own[(slice(0, 2),) + at]
            self.has_last[at] = True
            self.head[at] = (h + 1) % self.size
            return store
        sel = np.flatnonzero(store)
        slot = self.head.reshape(-1)[sel]
        self.data.reshape(3, self.size, -1)[:, slot, sel] = own.reshape(3, -1)[:, sel]
        self.used.reshape(self.size, -1)[slot, sel] = 1.0
        self.last.reshape(2, -1)[:, sel] = own[:2].reshape(2, -1)[:, sel]
        self.has_last |= store
        self.head.reshape(-1)[sel] = (slot + 1) % self.size
        return store
