"""Safety suite of 3.2: boundary avoidance and non-collision, version 1 (3.2.1, scale toward
zero) and version 2 (3.2.2, repulsive, [20]-[23]), from the thesis' pseudocode; and the speed
clamp. The algorithm is 2-D (x, y): each drone holds its own altitude, so z is not handled here.

Layout: neighbours leading (K, *b), batch trailing (``companion.control.layout``).
Velocities in m/s, positions in m, world frame.
"""

from __future__ import annotations

import math

import numpy as np

from companion.control.delay import speed_for_distance
from companion.control.layout import sum_items


def clamp_speed(v: np.ndarray, max_speed: float) -> np.ndarray:
    """Scale v (2, *b) [m/s] down to at most ``max_speed``; a non-finite vector becomes 0."""
    if not math.isfinite(v.sum()):  # finite whenever every element is (see solve_moments)
        v = np.where(np.isfinite(v).all(axis=0), v, 0.0)
    n = np.hypot(v[0], v[1])
    return v * np.minimum(1.0, max_speed / np.maximum(n, 1e-300))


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
                     gain: float, taper: bool = False):
    """BOUNDARY AVOIDANCE VERSION 2 for one bound of one axis ([20]-[22]); minmax = +1 for a
    maximum, -1 for a minimum. r = p - bound (from the bound to the agent), v_n = |v| of that
    axis. Inside: delta = -minmax * r is the distance to the bound on the allowed side.
    - delta <= s (at or beyond the safety radius, or outside): -2 v_n minmax (full push inward);
    - s < delta < danger_zone: min(a v_n / (delta - s), 2 v_n) * sign(r)   ([20], [21], [22]);
    - else 0. Returns the term to ADD to that velocity component [m/s].
    taper: multiply the [20] magnitude by (dz - delta)/(dz - s) so that it starts from 0 at the
    edge of the danger zone (ours, not the thesis': the printed law jumps to a v_n/dz there, so
    an agent whose rest point lies just inside the zone chatters on its edge).
    """
    r = p - bound
    vn = np.abs(v)
    delta = -minmax * r
    full = -2.0 * vn * minmax
    gap = np.maximum(delta - safety_radius, 1e-9)  # only used where delta > s
    mag = gain * vn / gap
    if taper:
        mag = mag * np.maximum(danger_zone - delta, 0.0) / (danger_zone - safety_radius)
    k = np.minimum(mag, 2.0 * vn) * (-minmax)  # sign(r) = -minmax on the allowed side
    return np.where(delta <= safety_radius, full, np.where(delta < danger_zone, k, 0.0))


def noncollision_terms_v2(rel, v, danger_zone: float, safety_radius: float, gain: float,
                          taper: bool = False):
    """NON-COLLISION VERSION 2 per neighbour, [23]: rel = r_i - r_j (2, K, *b), d = |r_ij|,
    v (2, *b) the agent's velocity.
    - d <= s (d = 0 included): -2 v (the pseudocode's maximum value);
    - s < d < danger_zone: min(a |v| / (d (d - s)), 2 |v|) * r_ij / d;
    - else 0.
    The magnitude is [23] with the normalised direction k_v of the text; the pseudocode's line
    14 multiplies by the unnormalised r_ij, which we read as the same normalisation (its line 11
    divides by |r_ij| for it). taper: as for the boundary, start from 0 at the danger zone.
    Returns per-neighbour terms (2, K, *b) [m/s].
    """
    d = np.hypot(rel[0], rel[1])
    speed = np.hypot(v[0], v[1])
    gap = np.maximum(d - safety_radius, 1e-9)  # only used where d > s; keeps the ratio finite
    ds = np.maximum(d, 1e-9)
    mag = gain * speed / (ds * gap)
    if taper:
        mag = mag * np.maximum(danger_zone - d, 0.0) / (danger_zone - safety_radius)
    k = np.minimum(mag, 2.0 * speed)
    inside = d <= safety_radius
    near = d < danger_zone
    v_k = v[:, None]
    return np.where(inside, -2.0 * v_k, np.where(near, k * rel / ds, 0.0))


def product_items(x: np.ndarray, nbatch: int) -> np.ndarray:
    """Product over the item axis (the one before the last ``nbatch`` axes), k = 0, 1, ... in
    order, so that a batch of one and a batch of trials round alike (as ``sum_items``)."""
    axis = x.ndim - nbatch - 1
    return np.multiply.accumulate(x, axis=axis).take(-1, axis=axis)


def safety_suite_v1(params, pos, v, nb_rel, nb_mask, nbatch: int, boundary, on):
    """3.2.1.3, version 1: each axis' boundary factor scales that velocity component, then
    every heard neighbour's non-collision factor scales the whole velocity."""
    if boundary is not None:
        scale = np.stack([boundary_scale_v1(pos[axis], v[axis], boundary[axis][0],
                                            boundary[axis][1], params.boundary_margin[axis])
                          for axis in (0, 1)])
        if on is not None:
            scale = np.where(on, scale, 1.0)
        v = scale * v
    if params.noncollision and nb_rel.shape[1]:
        dist = np.hypot(nb_rel[0], nb_rel[1])
        f = noncollision_scale_v1(dist, params.danger_zone, params.safety_radius)
        f = np.where(nb_mask > 0, f, 1.0)  # a slot not heard does not scale
        v = v * product_items(f, nbatch)
    return v


def safety_suite_v2(params, pos, v, nb_rel, nb_mask, nbatch: int, boundary, on):
    """3.2.2.3, version 2: v + the non-collision terms of every heard neighbour ([23]) + the
    boundary terms of both bounds of each axis ([20]-[22]), all from the same incoming v."""
    add = np.zeros(v.shape)
    if params.noncollision and nb_rel.shape[1]:
        terms = noncollision_terms_v2(nb_rel, v, params.danger_zone, params.safety_radius,
                                      params.noncollision_gain, params.taper)
        add = sum_items(terms * nb_mask, nbatch)
    if boundary is not None:
        gain, s = params.boundary_gain, params.boundary_safety_radius
        per_axis = []
        for axis in (0, 1):
            lo, hi = boundary[axis]
            dz = params.boundary_margin[axis]
            from_min = boundary_term_v2(pos[axis], v[axis], lo, -1, dz, s, gain, params.taper)
            from_max = boundary_term_v2(pos[axis], v[axis], hi, +1, dz, s, gain, params.taper)
            per_axis.append(from_min + from_max)
        terms = np.stack(per_axis)
        if on is not None:
            terms = terms * on
        add = add + terms
    return v + add


def apply_safety(params, pos, v, nb_rel, nb_mask, nbatch: int, boundary_on=True):
    """The safety suite after the main law (3.2.1.3 / 3.2.2.3).

    params: SafetyParams. pos: own position (2, *b) [m]; v: commanded velocity (2, *b) [m/s];
    nb_rel: r_i - r_j per neighbour slot (2, K, *b); nb_mask (K, *b): 1 for a neighbour heard.
    boundary_on: True/False, or a (*b) mask of the agents that apply boundary avoidance.
    Version 0: none; 1: ``safety_suite_v1``; 2: ``safety_suite_v2``. Returns (2, *b) [m/s].
    """
    if params.version == 0:
        return v
    boundary = params.boundary if boundary_on is not False else None
    on = None if boundary_on is True else np.asarray(boundary_on)
    suite = safety_suite_v1 if params.version == 1 else safety_suite_v2
    return suite(params, pos, v, nb_rel, nb_mask, nbatch, boundary, on)


# ---------------------------------------------------------------------------------------------
# Braking within the margins (delay compensation)


def braking_factor(v, to_hazard, gap, mask, delay_s, decel: float, nbatch: int,
                   hazard_v=None):
    """The factor (*b) in [0, 1] that slows the velocity v (2, *b) [m/s] so that the agent
    can still stop before each hazard:
    the closing speed toward hazard k may not exceed the speed whose stopping distance, the
    dead time at full speed and then braking at ``decel`` [m/s^2]
    (``companion.control.delay.stopping_distance``), fits in its gap.

    to_hazard (2, K, *b): vectors from the agent toward each hazard [m]; gap (K, *b): the free
    distance left before the hazard's keep-out [m]; mask (K, *b): 1 for a hazard that counts;
    delay_s (*b) [s]; hazard_v (2, K, *b): the hazards' own velocities [m/s] (None: static), so
    that agents flying together do not brake for each other. Only a hazard this agent moves
    toward counts, and the whole velocity is scaled by the tightest ratio allowed / closing,
    as version 1 of the safety suite scales (3.2.1): it slows, never turns the agent round,
    and stays continuous in every input (no bang-bang reversal).
    """
    if to_hazard.shape[1] == 0:
        return np.ones(v.shape[1:])
    dist = np.hypot(to_hazard[0], to_hazard[1])
    n = to_hazard / np.where(dist > 0.0, dist, 1.0)
    own = n[0] * v[0][None] + n[1] * v[1][None]  # own speed toward each hazard (K, *b)
    if hazard_v is None:
        closing = own
    else:
        rel_v = v[:, None] - hazard_v
        closing = n[0] * rel_v[0] + n[1] * rel_v[1]
    allowed = speed_for_distance(gap, delay_s, decel)
    counts = (mask > 0) & (dist > 0.0) & (own > 0.0) & (closing > allowed)
    ratio = np.where(counts, allowed / np.where(counts, closing, 1.0), 1.0)
    axis = ratio.ndim - nbatch - 1
    return np.minimum.accumulate(ratio, axis=axis).take(-1, axis=axis)
