"""Safety suite of 3.2: boundary avoidance and non-collision, version 1 (3.2.1, scale toward
zero) and version 2 (3.2.2, repulsive, [20]-[23]), from the thesis' pseudocode; and the speed
clamp. The algorithm is 2-D (x, y): each drone holds its own altitude, so z is not handled here.

Layout: neighbours leading (K, *b), batch trailing (``companion.control.layout``).
Velocities in m/s, positions in m, world frame.
"""

from __future__ import annotations

import numpy as np

from companion.control.layout import sum_rows


def clamp_speed(vx, vy, max_speed: float):
    """Scale (vx, vy) down to at most ``max_speed`` [m/s]; non-finite components become 0."""
    ok = np.isfinite(vx) & np.isfinite(vy)
    if not ok.all():
        vx = np.where(ok, vx, 0.0)
        vy = np.where(ok, vy, 0.0)
    n = np.hypot(vx, vy)
    s = np.minimum(1.0, max_speed / np.maximum(n, 1e-300))
    return vx * s, vy * s


# ---------------------------------------------------------------------------------------------
# Version 1: projection, scale toward zero (3.2.1)


def boundary_scale_v1(p, v, lo: float, hi: float, d: float):
    """BOUNDARY AVOIDANCE VERSION 1 for one axis: the factor applied to that velocity component.

    (hi - p)/d if p > hi - d and v > 0; (p - lo)/d if p < lo + d and v < 0; else 1.
    Beyond the boundary and still moving out the factor is negative: the agent is sent back.
    """
    near_hi = (p > hi - d) & (v > 0)
    near_lo = (p < lo + d) & (v < 0)
    return np.where(near_hi, (hi - p) / d, np.where(near_lo, (p - lo) / d, 1.0))


def noncollision_scale_v1(dist, danger_zone: float, safety_radius: float):
    """NON-COLLISION VERSION 1 for each neighbour: (|r_ij| - s)/(dz - s) inside the danger zone,
    else 1. Clipped at 0 (inside s the pseudocode would go negative, a reversal in whatever
    direction the agent was going: we stop instead; with Table 7's s = 0 it never happens)."""
    f = (dist - safety_radius) / (danger_zone - safety_radius)
    return np.where(dist < danger_zone, np.maximum(f, 0.0), 1.0)


# ---------------------------------------------------------------------------------------------
# Version 2: repulsion (3.2.2)


def boundary_term_v2(p, v, bound: float, minmax: int, danger_zone: float, safety_radius: float,
                     gain: float):
    """BOUNDARY AVOIDANCE VERSION 2 for one bound of one axis ([20]-[22]); minmax = +1 for a
    maximum, -1 for a minimum. r = p - bound (from the bound to the agent), v_n = |v| of that
    axis. Inside: delta = -minmax * r is the distance to the bound on the allowed side.
    - delta <= s (at or beyond the safety radius, or outside): -2 v_n minmax (full push inward);
    - s < delta < danger_zone: min(a v_n / (delta - s), 2 v_n) * sign(r)   ([20], [21], [22]);
    - else 0. Returns the term to ADD to that velocity component [m/s].
    """
    r = p - bound
    vn = np.abs(v)
    delta = -minmax * r
    full = -2.0 * vn * minmax
    gap = np.maximum(delta - safety_radius, 1e-300)
    k = np.minimum(gain * vn / gap, 2.0 * vn) * (-minmax)  # sign(r) = -minmax on the allowed side
    return np.where(delta <= safety_radius, full, np.where(delta < danger_zone, k, 0.0))


def noncollision_terms_v2(rx, ry, vx, vy, danger_zone: float, safety_radius: float, gain: float):
    """NON-COLLISION VERSION 2 per neighbour, [23]: r_ij = r_i - r_j (rx, ry) (K, *b), d = |r_ij|.
    - d <= s (d = 0 included): -2 v (the pseudocode's maximum value);
    - s < d < danger_zone: min(a |v| / (d (d - s)), 2 |v|) * r_ij / d;
    - else 0.
    The magnitude is [23] with the normalised direction k_v of the text; the pseudocode's line
    14 multiplies by the unnormalised r_ij, which we read as the same normalisation (line 11
    divides by |r_ij| for it). Returns per-neighbour terms (K, *b) [m/s].
    """
    d = np.hypot(rx, ry)
    speed = np.hypot(vx, vy)
    gap = np.maximum(d - safety_radius, 1e-300)
    ds = np.maximum(d, 1e-300)
    k = np.minimum(gain * speed / (ds * gap), 2.0 * speed)
    inside = d <= safety_radius
    near = d < danger_zone
    tx = np.where(inside, -2.0 * vx, np.where(near, k * rx / ds, 0.0))
    ty = np.where(inside, -2.0 * vy, np.where(near, k * ry / ds, 0.0))
    return tx, ty


def apply_safety(params, x, y, vx, vy, nb_rx, nb_ry, nb_mask, boundary_on=True):
    """The safety suite after the main law (3.2.1.3 / 3.2.2.3).

    params: SafetyParams. x, y: own position (*b); vx, vy: commanded velocity (*b);
    nb_rx, nb_ry: r_i - r_j per neighbour slot (K, *b); nb_mask: 1 for a neighbour heard.
    boundary_on: bool or (*b) mask of agents that apply boundary avoidance.
    Version 1: boundary scale per axis, then each neighbour's scale multiplies the velocity.
    Version 2: v + sum of boundary terms (min and max, per axis) + sum of non-collision terms,
    all computed from the same incoming velocity.
    """
    if params.version == 0:
        return vx, vy
    b = params.boundary
    has_b = b is not None and boundary_on is not False
    if params.version == 1:
        if has_b:
            (xlo, xhi), (ylo, yhi) = b
            mx, my = params.boundary_margin
            sx = boundary_scale_v1(x, vx, xlo, xhi, mx)
            sy = boundary_scale_v1(y, vy, ylo, yhi, my)
            if boundary_on is not True:
                sx = np.where(boundary_on, sx, 1.0)
                sy = np.where(boundary_on, sy, 1.0)
            vx = sx * vx
            vy = sy * vy
        if params.noncollision and nb_rx.shape[0]:
            d = np.hypot(nb_rx, nb_ry)
            f = noncollision_scale_v1(d, params.danger_zone, params.safety_radius)
            f = np.where(nb_mask > 0, f, 1.0)
            s = np.multiply.accumulate(f, axis=0)[-1]
            vx = s * vx
            vy = s * vy
        return vx, vy
    # version 2
    ax = np.zeros(np.shape(vx))
    ay = np.zeros(np.shape(vy))
    if params.noncollision and nb_rx.shape[0]:
        tx, ty = noncollision_terms_v2(nb_rx, nb_ry, vx, vy, params.danger_zone,
                                       params.safety_radius, params.noncollision_gain)
        ax = sum_rows(tx * nb_mask)
        ay = sum_rows(ty * nb_mask)
    if has_b:
        (xlo, xhi), (ylo, yhi) = b
        mx, my = params.boundary_margin
        a, s = params.boundary_gain, params.boundary_safety_radius
        bx = boundary_term_v2(x, vx, xlo, -1, mx, s, a) + boundary_term_v2(x, vx, xhi, +1, mx, s, a)
        by = boundary_term_v2(y, vy, ylo, -1, my, s, a) + boundary_term_v2(y, vy, yhi, +1, my, s, a)
        if boundary_on is not True:
            bx = bx * boundary_on
            by = by * boundary_on
        ax = ax + bx
        ay = ay + by
    return vx + ax, vy + ay
