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

from companion.control.layout import sum_rows


def segment_end(kappa: float, h: float, rho: float) -> float:
    """x' where the mode's edge segment ends (<= -h), trap (b): every point of the segment is at
    least sqrt(rho) inside the detection circle, so B = 0 on that circle. Equal to -h (no
    extension) when the circle is too small for one."""
    reach = kappa - math.sqrt(rho)
    if reach <= h * math.sqrt(2.0):
        return -h
    return -math.sqrt(reach * reach - h * h)


def sensed(px, py, kappa: float) -> np.ndarray:
    """Within the detection radius: |r - c| <= kappa. px, py = r - c [m]. The simulator's
    sensing calls this same function, so the controller and the world agree exactly."""
    return px * px + py * py <= kappa * kappa


def detection_frame(px, py, gx, gy, gvalid):
    """2.3.4: box frame (cos, sin) of x' at detection: the gradient direction when the estimate
    is valid and non-zero, else the direction from the agent to the obstacle (-p), else +x."""
    gn = np.hypot(gx, gy)
    use_g = gvalid & (gn > 0.0)
    pn = np.hypot(px, py)
    ox = np.where(pn > 0.0, -px / np.where(pn > 0.0, pn, 1.0), 1.0)
    oy = np.where(pn > 0.0, -py / np.where(pn > 0.0, pn, 1.0), 0.0)
    gns = np.where(use_g, gn, 1.0)
    return np.where(use_g, gx / gns, ox), np.where(use_g, gy / gns, oy)


@dataclass
class ObstacleGeometry:
    """Per obstacle and batch element, in the box frame: squared distances to the two modes'
    barrier sets, their validity, and the unit vectors (box frame) from the nearest barrier
    point to the agent."""

    u: np.ndarray
    w: np.ndarray
    z1: np.ndarray
    z2: np.ndarray
    valid1: np.ndarray
    valid2: np.ndarray
    in_box: np.ndarray
    n1u: np.ndarray
    n1w: np.ndarray
    n2u: np.ndarray
    n2w: np.ndarray


def box_geometry(px, py, cs, sn, h: float, x_end: float) -> ObstacleGeometry:
    """Distances from the agent (r - c = (px, py)) to each mode's barrier set, frame (cs, sn)."""
    u = cs * px + sn * py
    w = -sn * px + cs * py
    au = np.abs(u)
    aw = np.abs(w)
    su = np.where(u >= 0.0, 1.0, -1.0)
    sw = np.where(w >= 0.0, 1.0, -1.0)
    du = np.maximum(au - h, 0.0)
    dw = np.maximum(aw - h, 0.0)
    z_box = du * du + dw * dw
    in_box = (au <= h) & (aw <= h)
    # outward vector from the box: to the nearest point outside; inside: the nearest face's normal
    face_u = (h - au) <= (h - aw)
    bu = np.where(in_box, np.where(face_u, su, 0.0), su * du)
    bw = np.where(in_box, np.where(face_u, 0.0, sw), sw * dw)
    # the two edge segments y' = +h (mode 1) and y' = -h (mode 2), x' in [x_end, -h]
    eu = u - np.minimum(np.maximum(u, x_end), -h)
    e1w = w - h
    e2w = w + h
    eu2 = eu * eu
    z_s1 = eu2 + e1w * e1w
    z_s2 = eu2 + e2w * e2w
    seg1 = z_s1 < z_box
    seg2 = z_s2 < z_box
    z1 = np.where(seg1, z_s1, z_box)
    z2 = np.where(seg2, z_s2, z_box)
    v1u = np.where(seg1, eu, bu)
    v1w = np.where(seg1, e1w, bw)
    v2u = np.where(seg2, eu, bu)
    v2w = np.where(seg2, e2w, bw)
    n1 = np.hypot(v1u, v1w)
    n2 = np.hypot(v2u, v2w)
    n1 = np.where(n1 > 0.0, n1, 1.0)
    n2 = np.where(n2 > 0.0, n2, 1.0)
    behind = u < -h
    return ObstacleGeometry(
        u=u, w=w, z1=z1, z2=z2,
        valid1=~(behind & (w > h)), valid2=~(behind & (w < -h)), in_box=in_box,
        n1u=v1u / n1, n1w=v1w / n1, n2u=v2u / n2, n2w=v2w / n2,
    )


def jump_map(mode, is_sensed, valid1, valid2, Jq1, Jq2, mu: float):
    """[12] as DESIGN reads it, for each obstacle entry (mode 0 = no entry):
    - not sensed (|r - c| > kappa): 0 (the entry is deleted);
    - newly sensed (mode 0): 1 if r in O_1 else 2;
    - q in {1, 2}: 3 - q if r in O_{3-q} and |J_{3-q}| < mu |J_q| (hysteresis: the other mode
      must be clearly cheaper; strict so that J = 0 with no barrier never toggles);
    - otherwise q.
    Jq1, Jq2: the signal augmented with this obstacle's barrier in mode 1 / 2.
    """
    mode = np.asarray(mode)
    new_mode = np.where(valid1, 1, 2)
    cur1 = mode == 1
    a1 = np.abs(Jq1)
    a2 = np.abs(Jq2)
    to2 = cur1 & valid2 & (a2 < mu * a1)
    to1 = (mode == 2) & valid1 & (a1 < mu * a2)
    kept = np.where(to2, 2, np.where(to1, 1, mode))
    out = np.where(mode == 0, new_mode, kept)
    return np.where(is_sensed, out, 0).astype(np.int8)


def smooth_saturation(b, limit: float):
    """b / sqrt(1 + (b/limit)^2): ~b for small b, -> limit smoothly (no corner for the airframe
    to lag behind, Figure 48)."""
    r = b / limit
    return b / np.sqrt(1.0 + r * r)


@dataclass
class AvoidanceResult:
    """One tick of avoidance for every obstacle entry (M, *b) and its sums (*b)."""

    mode: np.ndarray  # (M, *b) int8: 0 none (deleted), 1, 2
    cos: np.ndarray  # box frame of each entry (M, *b)
    sin: np.ndarray
    barrier: np.ndarray  # B of the active mode (M, *b) (<= 0)
    in_box: np.ndarray  # (M, *b) inside the keep-out box
    barrier_sum: np.ndarray  # sum_k B_k (*b): J_q = J + barrier_sum
    avoiding: np.ndarray  # any B_k != 0 (*b)
    eta_x: np.ndarray  # algorithm 2's repulsion [m/s] (*b), world frame
    eta_y: np.ndarray


def avoid(px, py, mode, cs, sn, J, gx_prev, gy_prev, gvalid_prev, *, kappa, h, mu, x_end,
          barrier, scale_by_signal: bool, repulsion_limit: float, tangential_gain: float,
          want_repulsion: bool) -> AvoidanceResult:
    """Update every obstacle entry and compute its barrier value and repulsion.

    px, py: r - c for each obstacle (M, *b) [m, world]; mode, cs, sn: the entries' mode and box
    frame from the previous tick (mode 0: no entry yet); J: raw measured signal (*b);
    gx_prev, gy_prev, gvalid_prev: the agent's latest gradient estimate (frame at detection).
    barrier: ``make_barrier(...)`` callable; scale_by_signal: apply [17] (algorithm 1).
    Algorithm 2's repulsion (DESIGN section 2 and traps (a)): per obstacle
    S(|B|) (n + tangential_gain * t) with n the unit vector from the nearest barrier point to
    the agent and t the component, perpendicular to n, of the side the mode passes on.
    """
    is_sensed = sensed(px, py, kappa)
    is_new = is_sensed & (mode == 0)
    if np.any(is_new):
        fc, fs = detection_frame(px, py, gx_prev, gy_prev, gvalid_prev)
        cs = np.where(is_new, fc, cs)
        sn = np.where(is_new, fs, sn)
    geo = box_geometry(px, py, cs, sn, h, x_end)
    Js = J if scale_by_signal else None
    B1 = barrier(geo.z1, Js)
    B2 = barrier(geo.z2, Js)
    new_mode = jump_map(mode, is_sensed, geo.valid1, geo.valid2, J + B1, J + B2, mu)
    m1 = new_mode == 1
    m2 = new_mode == 2
    B = np.where(m1, B1, np.where(m2, B2, 0.0))
    active = B < 0.0
    b_sum = sum_rows(B)
    avoiding = np.any(active, axis=0) if B.shape[0] else np.zeros(np.shape(J), bool)
    if want_repulsion and B.shape[0]:
        nu = np.where(m1, geo.n1u, geo.n2u)
        nw = np.where(m1, geo.n1w, geo.n2w)
        side = np.where(m1, -1.0, 1.0)  # mode 1 passes on -y', mode 2 on +y'
        tu = -side * nw * nu  # side - (side . n) n, side = (0, side) in the box frame
        tw = side * (1.0 - nw * nw)
        mag = smooth_saturation(-B, repulsion_limit)
        lu = mag * (nu + tangential_gain * tu)
        lw = mag * (nw + tangential_gain * tw)
        ex = sum_rows(cs * lu - sn * lw)
        ey = sum_rows(sn * lu + cs * lw)
    else:
        ex = np.zeros(np.shape(J))
        ey = np.zeros(np.shape(J))
    keep = new_mode != 0
    return AvoidanceResult(mode=new_mode, cos=np.where(keep, cs, 1.0), sin=np.where(keep, sn, 0.0),
                           barrier=B, in_box=geo.in_box & keep, barrier_sum=b_sum, avoiding=avoiding,
                           eta_x=ex, eta_y=ey)
