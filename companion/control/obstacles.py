"""Hybrid obstacle avoidance (2.3, 2.3.4, 2.4): the rotated virtual box, the two modes and
their barrier sets, the jump map [12] with hysteresis, the barrier values (Table 1, [17]), the
augmented signal J_q of algorithm 1 and the local repulsion of algorithm 2.

Geometry, in the box frame of one obstacle (x' toward the target as estimated at detection,
y' to its left; origin at the obstacle point c):
- the keep-out box is [-h, h]^2;
- mode 1 passes on the -y' side: barrier set = box + segment {y' = +h, x_end <= x' <= -h};
  mode 2 mirrors it (y' = -h, passes on +y');
- mode 1 is valid except in {x' < -h, y' > h}; mode 2 except in {x' < -h, y' < -h};
- x_end is where the segment must stop so that B is still 0 everywhere on the detection
  circle (DESIGN trap (b)): |(x_end, h)| = kappa - sqrt(rho).

Layout: obstacles axis leading (M, *b), batch trailing (``companion.control.layout``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.control.layout import sum_items


def segment_end(kappa: float, h: float, rho: float) -> float:
    """x' where the mode's edge segment ends (<= -h), trap (b): every point of the segment is at
    least sqrt(rho) inside the detection circle, so B = 0 on that circle. Equal to -h (no
    extension) when the circle is too small for one."""
    reach = kappa - math.sqrt(rho)
    if reach <= h * math.sqrt(2.0):
        return -h
    return -math.sqrt(reach * reach - h * h)


def sensed(rel, kappa: float) -> np.ndarray:
    """Within the detection radius: |r - c| <= kappa; rel = r - c (2, ...) [m]. The simulator's
    sensing calls this same function, so the controller and the world agree exactly."""
    rr = rel * rel
    return rr[0] + rr[1] <= kappa * kappa


def detection_frame(rel, g, gvalid):
    """2.3.4: box frame (cos, sin) (2, M, *b) of x' at detection: the direction of the gradient
    estimate g (2, *b) when valid and non-zero, else the direction from the agent to the
    obstacle (-rel), else +x."""
    gn = np.hypot(g[0], g[1])
    use_g = gvalid & (gn > 0.0)
    pn = np.hypot(rel[0], rel[1])
    to_obs = -rel / np.where(pn > 0.0, pn, 1.0)
    to_obs[0] = np.where(pn > 0.0, to_obs[0], 1.0)
    g_unit = g / np.where(use_g, gn, 1.0)
    return np.where(use_g, g_unit[:, None], to_obs)


@dataclass
class BoxGeometry:
    """Per obstacle (M, *b), in the box frame: u, w = agent's coordinates (x', y'); z (2, M, *b)
    squared distance to the barrier set of mode 1 and mode 2; valid (2, M, *b) r in O_1, O_2;
    in_box; seg (2, M, *b): the nearest barrier point is on the mode's edge segment."""

    u: np.ndarray
    w: np.ndarray
    z: np.ndarray
    valid: np.ndarray
    in_box: np.ndarray
    seg: np.ndarray
    eu: np.ndarray  # u minus its projection on the segments' span
    ew: np.ndarray  # (2, M, *b): w - h, w + h
    # (u, w) stacked (2, M, *b), their absolute values, and (|u| - h, |w| - h) clipped at 0:
    # the box's distance components (kept for algorithm 2's repulsion)
    uw: np.ndarray = None
    auw: np.ndarray = None
    d: np.ndarray = None


def box_geometry(rel, frame, h: float, x_end: float) -> BoxGeometry:
    """Distances from the agent (rel = r - c) to both modes' barrier sets in box frame ``frame``.
    (u and w share their products, and x, y pairs are stacked: fewer numpy calls, same numbers.)"""
    p = frame * rel[0]  # (cs r0, sn r0)
    q = frame * rel[1]  # (cs r1, sn r1)
    uw = np.empty(p.shape)
    u, w = uw[0], uw[1]
    np.add(p[0], q[1], out=u)  # u = cs r0 + sn r1
    np.subtract(q[0], p[1], out=w)  # w = cs r1 - sn r0
    auw = np.abs(uw)
    d = np.maximum(auw - h, 0.0)
    dd = d * d
    z_box = dd[0] + dd[1]
    inside = auw <= h
    in_box = inside[0] & inside[1]
    # the edge segments y' = +h (mode 1) and y' = -h (mode 2), x' in [x_end, -h]
    eu = u - np.minimum(np.maximum(u, x_end), -h)
    ew = w - _plus_minus(h, w.ndim)  # w - h, w - (-h) = w + h exactly
    z_seg = eu * eu + ew * ew
    seg = z_seg < z_box
    z = np.where(seg, z_seg, z_box)
    behind = u < -h
    valid = np.empty((2,) + u.shape, bool)
    np.greater(w, h, out=valid[0])
    np.less(w, -h, out=valid[1])
    valid &= behind
    np.logical_not(valid, out=valid)
    return BoxGeometry(u=u, w=w, z=z, valid=valid, in_box=in_box, seg=seg, eu=eu, ew=ew, uw=uw,
                       auw=auw, d=d)


_PAIRS: dict = {}  # (a, b, dtype, ndim) -> read-only constant


def _pair(a, b, dtype, ndim: int) -> np.ndarray:
    """Read-only (a, b) shaped (2, 1, ..., 1) to broadcast against (2, *shape) of ``ndim``
    trailing axes; cached (they are built every tick otherwise)."""
    key = (a, b, dtype, ndim)
    c = _PAIRS.get(key)
    if c is None:
        if len(_PAIRS) > 64:
            _PAIRS.clear()
        c = np.array([a, b], dtype=dtype).reshape((2,) + (1,) * ndim)
        c.flags.writeable = False
        _PAIRS[key] = c
    return c


def _minus_plus(ndim: int) -> np.ndarray:
    """(-1, +1) shaped (2, 1, ..., 1)."""
    return _plus_minus(-1.0, ndim)


def _plus_minus(h: float, ndim: int) -> np.ndarray:
    """(h, -h) shaped (2, 1, ..., 1) to broadcast against (2, *shape) of ``ndim`` trailing axes."""
    return _pair(h, -h, float, ndim)


def jump_map(mode, is_sensed, valid, Jq, mu: float):
    """[12] as DESIGN reads it, for each obstacle entry (mode 0 = no entry):
    - not sensed (|r - c| > kappa): 0 (the entry is deleted);
    - newly sensed (mode 0): 1 if r in O_1 else 2;
    - q in {1, 2}: 3 - q if r in O_{3-q} and |J_{3-q}| < mu |J_q| (hysteresis: the other mode
      must be clearly cheaper; strict, so that J = 0 with no barrier never toggles);
    - otherwise q.
    valid (2, M, *b): r in O_1, r in O_2; Jq (2, M, *b): J augmented with this obstacle's barrier
    in mode 1, mode 2.
    """
    a = np.abs(Jq)
    # both directions at once, stacked: [0] is 1 -> 2, [1] is 2 -> 1
    # (a[1] < mu a[0] and r in O_2 ; a[0] < mu a[1] and r in O_1)
    switch = (a[::-1] < mu * a) & valid[::-1]
    switch = switch & (mode == _pair(1, 2, np.int8, mode.ndim))
    out = mode + switch[0].view(np.int8) - switch[1].view(np.int8)  # 1 -> 2 is +1, 2 -> 1 is -1
    new = mode == 0
    if np.count_nonzero(new):
        out = np.where(new, 2 - valid[0].view(np.int8), out)  # new: 1 if in O_1 else 2
    is_sensed = np.asarray(is_sensed)
    if is_sensed.dtype == bool:
        is_sensed = is_sensed.view(np.int8)  # int8 * int8: no casting loop, same values
    return (out * is_sensed).astype(np.int8, copy=False)


def smooth_saturation(b, limit: float):
    """b / sqrt(1 + (b/limit)^2): ~b for small b, -> limit smoothly (no corner for the airframe
    to lag behind, Figure 48)."""
    r = b / limit
    return b / np.sqrt(1.0 + r * r)


@dataclass
class AvoidanceResult:
    """One tick of avoidance for every obstacle entry (M, *b) and its sums (*b)."""

    mode: np.ndarray  # (M, *b) int8: 0 none (deleted), 1, 2
    frame: np.ndarray  # (2, M, *b) cos, sin of each entry's box frame
    barrier: np.ndarray  # B of the active mode (M, *b) (<= 0)
    in_box: np.ndarray  # (M, *b) inside the keep-out box
    barrier_sum: np.ndarray  # sum_k B_k (*b): J_q = J + barrier_sum
    avoiding: np.ndarray  # any B_k != 0 (*b)
    eta: np.ndarray  # algorithm 2's repulsion (2, *b) [m/s], world frame


def _unit_frames(shape):
    f = np.zeros(shape)
    f[0] = 1.0
    return f


def avoid(rel, mode, frame, J, g_prev, gvalid_prev, *, kappa, h, mu, x_end, barrier,
          scale_by_signal: bool, repulsion_limit: float, tangential_gain: float,
          want_repulsion: bool, sensed_rel=None) -> AvoidanceResult:
    """Update every obstacle entry, compute its barrier value and algorithm 2's repulsion.

    rel: r - c per obstacle (2, M, *b) [m, world]; mode (M, *b), frame (2, M, *b): the entries
    from the previous tick (mode 0: no entry yet); J: raw measured signal (*b); g_prev (2, *b),
    gvalid_prev (*b): the agent's latest gradient estimate (frame at detection, 2.3.4).
    barrier: ``make_barrier(...)``; scale_by_signal: apply [17] (algorithm 1).
    Algorithm 2's repulsion, per obstacle: S(|B|) (n + tangential_gain t), n the unit vector
    from the nearest barrier point to the agent ([18] with the sign the right way), t = n turned
    by +90 deg (mode 1) or -90 deg (mode 2), so that the mode decides the side (DESIGN trap (a))
    and the agent slides round the box the mode's way; S a smooth saturation at
    ``repulsion_limit`` [m/s] (Figure 48: not bang-bang).
    sensed_rel: r - c where the agent senses from, when the law acts at another position than
    the measured one (delay compensation: sensing happens where the agent is, the barrier acts
    where it will be); None: rel.
    """
    nbatch = J.ndim
    is_sensed = (sensed(rel if sensed_rel is None else sensed_rel, kappa)
                 if mode.shape[0] else None)  # no obstacle: nothing to sense
    if is_sensed is None or not np.count_nonzero(is_sensed):  # nothing in view anywhere: every entry is deleted, nothing to do
        z = np.zeros(mode.shape)
        return AvoidanceResult(mode=np.zeros(mode.shape, np.int8), frame=_unit_frames(frame.shape),
                               barrier=z, in_box=np.zeros(mode.shape, bool),
                               barrier_sum=np.zeros(J.shape), avoiding=np.zeros(J.shape, bool),
                               eta=np.zeros((2,) + J.shape))
    is_new = is_sensed & (mode == 0)
    if np.count_nonzero(is_new):
        frame = np.where(is_new, detection_frame(rel, g_prev, gvalid_prev), frame)
    geo = box_geometry(rel, frame, h, x_end)
    B12 = barrier(geo.z, J if scale_by_signal else None)  # (2, M, *b)
    new_mode = jump_map(mode, is_sensed, geo.valid, J + B12, mu)
    in_mode = new_mode == _pair(1, 2, np.int8, new_mode.ndim)  # (mode 1, mode 2)
    m1 = in_mode[0]
    B12m = B12 * in_mode
    B = B12m[0] + B12m[1]  # exact: one factor is 1, the other 0
    b_sum = sum_items(B, nbatch)
    # any B_k != 0: every B_k is in [-cap, 0], so their sum is < 0 exactly when one of them is
    avoiding = b_sum < 0.0
    if want_repulsion and B.shape[0] and np.count_nonzero(avoiding):
        m2 = ~m1
        seg = np.where(m1, geo.seg[0], geo.seg[1])
        # vector v = (vu, vw) from the nearest barrier point to the agent, box frame; x and y
        # stacked on the first axis, so that each line below is one numpy call for both
        uw, auw = geo.uw, geo.auw
        s = np.where(uw >= 0.0, 1.0, -1.0)  # sign of u, w
        face = np.empty(auw.shape, bool)  # inside the box: leave by the nearest face
        np.greater_equal(auw[0], auw[1], out=face[0])
        np.logical_not(face[0], out=face[1])
        b = s * np.where(geo.in_box, face, geo.d)  # nearest point of the box (su * face_u, ...)
        v = np.empty(b.shape)
        v[0] = geo.eu
        np.add(geo.ew[0], 2.0 * h * m2, out=v[1])  # w - h + 2 h m2: mode 1's segment at y' = +h, mode 2's at -h
        v = np.where(seg, v, b)
        vn = np.hypot(v[0], v[1])
        vn = vn + (vn == 0.0)
        n = v / vn  # (nu, nw)
        mag = smooth_saturation(-B, repulsion_limit)
        # tangential: n turned +90 deg for mode 1 (round the box counter-clockwise, by -y'),
        # -90 deg for mode 2 (clockwise, by +y'): behind the box it points to the mode's side,
        # beside it forward, and the terms of two obstacles flanking a gap add up along the gap.
        tg = tangential_gain * (1.0 - 2.0 * m2)
        # (lu, lw) = mag (nu - tg nw, nw + tg nu); a - b is a + (-b) exactly
        l = mag * (n + (tg * n[::-1]) * _minus_plus(n.ndim - 1))
        # world frame: (cs lu - sn lw, sn lu + cs lw), summed over the obstacles
        pl = frame * l[0]  # (cs lu, sn lu)
        ql = frame * l[1]  # (cs lw, sn lw)
        e = np.empty(pl.shape)
        np.subtract(pl[0], ql[1], out=e[0])
        np.add(pl[1], ql[0], out=e[1])
        eta = sum_items(e, nbatch)
    else:
        eta = np.zeros((2,) + J.shape)
    keep = new_mode != 0
    if np.count_nonzero(keep) != keep.size:  # deleted entries get the unit frame back
        frame = np.where(keep, frame, _pair(1.0, 0.0, float, frame.ndim - 1))
    return AvoidanceResult(mode=new_mode, frame=frame, barrier=B, in_box=geo.in_box & keep,
                           barrier_sum=b_sum, avoiding=avoiding, eta=eta)
