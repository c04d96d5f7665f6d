"""Hybrid obstacle avoidance (2.3, 2.3.4, 2.4): the rotated virtual box, the two modes and
their barrier sets, the jump map [12] with hysteresis, the barrier values (Table 1, [17]), the
augmented signal J_q of algorithm 1 and the local repulsion of algorithm 2 ([18], [19]).

Geometry, in the box frame of one obstacle (x' toward the target as estimated at detection,
y' to its left; origin at the obstacle point c):
- the keep-out box is [-h, h]^2;
- mode 1 passes on the -y' side: barrier set = box + segment {y' = +h, x_end <= x' <= -h};
  mode 2 mirrors it (y' = -h, passes on +y');
- mode 1 is valid except in {x' < -h, y' > h}; mode 2 except in {x' < -h, y' < -h};
- x_end is where the segment must stop so that B is still 0 everywhere on the detection
  circle (DESIGN trap (b)): |(x_end, h)| = kappa - sqrt(rho).

Layout: obstacles axis leading (M, *b), batch trailing (``companion.control.layout``). Where a
quantity exists once per mode it is stacked (2, M, *b): index 0 is mode 1, index 1 is mode 2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.control.layout import stack_pair, sum_items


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
    obstacle (-rel), else +x (the agent sits on the obstacle point)."""
    g_norm = np.hypot(g[0], g[1])
    use_gradient = gvalid & (g_norm > 0.0)
    g_unit = g / np.where(use_gradient, g_norm, 1.0)
    dist = np.hypot(rel[0], rel[1])
    away = dist > 0.0
    to_obstacle = -rel / np.where(away, dist, 1.0)
    to_obstacle[0] = np.where(away, to_obstacle[0], 1.0)
    return np.where(use_gradient, g_unit[:, None], to_obstacle)


def unit_frames(shape) -> np.ndarray:
    """Box frames (cos, sin) = (1, 0) of the given shape (2, M, *b): what an empty entry holds."""
    frames = np.zeros(shape)
    frames[0] = 1.0
    return frames


@dataclass
class BoxGeometry:
    """The agent against one obstacle's box (M, *b), in the box frame (2.3.4).

    u, w: the agent's coordinates (x', y'); du, dw: its distance components to the box,
    max(|u| - h, 0) and max(|w| - h, 0); in_box: inside the keep-out box.
    su (M, *b): u minus its nearest point on the segments' span [x_end, -h];
    sw (2, M, *b): w minus the segment's y' (mode 1: w - h, mode 2: w + h).
    z (2, M, *b): squared distance to the barrier set of mode 1, mode 2 (the z of Table 1);
    seg (2, M, *b): that nearest barrier point lies on the mode's edge segment;
    valid (2, M, *b): r in O_1, r in O_2.
    """

    u: np.ndarray
    w: np.ndarray
    du: np.ndarray
    dw: np.ndarray
    in_box: np.ndarray
    su: np.ndarray
    sw: np.ndarray
    z: np.ndarray
    seg: np.ndarray
    valid: np.ndarray


def box_geometry(rel, frame, h: float, x_end: float) -> BoxGeometry:
    """Distances from the agent (rel = r - c, world) to both modes' barrier sets, in the box
    frame ``frame`` (cos, sin) of each obstacle (2.3.4)."""
    cos, sin = frame[0], frame[1]
    u = cos * rel[0] + sin * rel[1]
    w = cos * rel[1] - sin * rel[0]
    # the box [-h, h]^2
    du = np.maximum(np.abs(u) - h, 0.0)
    dw = np.maximum(np.abs(w) - h, 0.0)
    z_box = du * du + dw * dw
    in_box = (np.abs(u) <= h) & (np.abs(w) <= h)
    # the edge segments: y' = +h (mode 1) and y' = -h (mode 2), both x' in [x_end, -h]
    su = u - np.minimum(np.maximum(u, x_end), -h)
    sw = stack_pair(w - h, w + h)
    z_seg = su * su + sw * sw
    seg = z_seg < z_box
    z = np.where(seg, z_seg, z_box)
    # where each mode may be active
    behind = u < -h
    valid = stack_pair(~(behind & (w > h)), ~(behind & (w < -h)))
    return BoxGeometry(u=u, w=w, du=du, dw=dw, in_box=in_box, su=su, sw=sw, z=z, seg=seg,
                       valid=valid)


def jump_map(mode, is_sensed, valid, Jq, mu: float):
    """[12] as DESIGN reads it, for each obstacle entry (mode 0 = no entry):
    - not sensed (|r - c| > kappa): 0 (the entry is deleted);
    - newly sensed (mode 0): 1 if r in O_1 else 2;
    - q in {1, 2}: 3 - q if r in O_{3-q} and |J_{3-q}| < mu |J_q| (hysteresis: the other mode
      must be clearly cheaper; strict, so that J = 0 with no barrier never toggles);
    - otherwise q.
    mode (M, *b) int8; valid (2, M, *b): r in O_1, r in O_2; Jq (2, M, *b): J augmented with
    this obstacle's barrier in mode 1, mode 2. Returns the new modes (M, *b) int8.
    """
    in_o1, in_o2 = valid[0], valid[1]
    cost1, cost2 = np.abs(Jq[0]), np.abs(Jq[1])
    one_to_two = (mode == 1) & in_o2 & (cost2 < mu * cost1)
    two_to_one = (mode == 2) & in_o1 & (cost1 < mu * cost2)
    new = np.where(one_to_two, 2, np.where(two_to_one, 1, mode))
    new = np.where(mode == 0, np.where(in_o1, 1, 2), new)
    return np.where(is_sensed, new, 0).astype(np.int8, copy=False)


def active_barrier(B_modes, mode):
    """B_k of each entry's active mode (M, *b), 0 for no entry; B_modes (2, M, *b)."""
    return B_modes[0] * (mode == 1) + B_modes[1] * (mode == 2)


def smooth_saturation(b, limit: float):
    """b / sqrt(1 + (b/limit)^2): ~b for small b, -> limit smoothly (no corner for the airframe
    to lag behind, Figure 48)."""
    r = b / limit
    return b / np.sqrt(1.0 + r * r)


def barrier_normal(geo: BoxGeometry, mode):
    """[18]'s direction n (2, M, *b), box frame: the unit vector from the nearest point of the
    active mode's barrier set to the agent (away from the set). Inside the box the agent
    leaves by the nearest face."""
    mode1 = mode == 1
    # v = the agent minus its nearest barrier point, on the box: (sign(u) du, sign(w) dw);
    # inside the box, the outward normal of the nearest face instead
    sign_u = np.where(geo.u >= 0.0, 1.0, -1.0)
    sign_w = np.where(geo.w >= 0.0, 1.0, -1.0)
    u_face = np.abs(geo.u) >= np.abs(geo.w)
    box_u = sign_u * np.where(geo.in_box, u_face, geo.du)
    box_w = sign_w * np.where(geo.in_box, ~u_face, geo.dw)
    # on the active mode's edge segment: (su, sw)
    on_segment = np.where(mode1, geo.seg[0], geo.seg[1])
    seg_w = np.where(mode1, geo.sw[0], geo.sw[1])
    vu = np.where(on_segment, geo.su, box_u)
    vw = np.where(on_segment, seg_w, box_w)
    length = np.hypot(vu, vw)
    length = length + (length == 0.0)  # on the set itself: v = 0, keep it finite
    return stack_pair(vu / length, vw / length)


def repulsion(B, geo: BoxGeometry, mode, frame, limit: float, tangential_gain: float, nbatch: int):
    """Algorithm 2's eta (2, *b) [m/s, world] ([18], [19]), summed over the obstacles:
    S(|B_k|) (n_k + tangential_gain t_k) per entry, with

    - n the unit vector from the nearest barrier point to the agent ([18] with the sign the
      right way round);
    - t = n turned +90 deg for mode 1 (round the box counter-clockwise, by -y') and -90 deg
      for mode 2 (clockwise, by +y'): the mode decides the side (DESIGN trap (a)). Behind the
      box t points to the mode's side, beside it forward, and the terms of two obstacles
      flanking a gap add up along the gap;
    - S a smooth saturation at ``limit`` [m/s] (Figure 48: not bang-bang).
    """
    n = barrier_normal(geo, mode)
    turn = np.where(mode == 1, 1.0, -1.0)
    tu, tw = -turn * n[1], turn * n[0]
    magnitude = smooth_saturation(-B, limit)
    lu = magnitude * (n[0] + tangential_gain * tu)  # box frame
    lw = magnitude * (n[1] + tangential_gain * tw)
    cos, sin = frame[0], frame[1]
    world = stack_pair(cos * lu - sin * lw, sin * lu + cos * lw)
    return sum_items(world, nbatch)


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


def avoid(rel, mode, frame, J, g_prev, gvalid_prev, *, kappa, h, mu, x_end, barrier,
          scale_by_signal: bool, repulsion_limit: float, tangential_gain: float,
          want_repulsion: bool, sensed_rel=None) -> AvoidanceResult:
    """Update every obstacle entry, compute its barrier value and algorithm 2's repulsion.

    rel: r - c per obstacle (2, M, *b) [m, world]; mode (M, *b), frame (2, M, *b): the entries
    from the previous tick (mode 0: no entry yet); J: raw measured signal (*b); g_prev (2, *b),
    gvalid_prev (*b): the agent's latest gradient estimate (frame at detection, 2.3.4).
    barrier: ``make_barrier(...)``; scale_by_signal: apply [17] (algorithm 1);
    want_repulsion: compute eta (algorithm 2), see ``repulsion``.
    sensed_rel: r - c where the agent senses from, when the law acts at another position than
    the measured one (delay compensation: sensing happens where the agent is, the barrier acts
    where it will be); None: rel.
    """
    nbatch = J.ndim
    is_sensed = sensed(rel if sensed_rel is None else sensed_rel, kappa)
    if not np.count_nonzero(is_sensed):  # nothing in view anywhere: every entry is deleted
        return AvoidanceResult(mode=np.zeros(mode.shape, np.int8), frame=unit_frames(frame.shape),
                               barrier=np.zeros(mode.shape), in_box=np.zeros(mode.shape, bool),
                               barrier_sum=np.zeros(J.shape), avoiding=np.zeros(J.shape, bool),
                               eta=np.zeros((2,) + J.shape))
    is_new = is_sensed & (mode == 0)
    if np.count_nonzero(is_new):
        frame = np.where(is_new, detection_frame(rel, g_prev, gvalid_prev), frame)
    geo = box_geometry(rel, frame, h, x_end)
    B_modes = barrier(geo.z, J if scale_by_signal else None)  # Table 1 / [17], both modes
    new_mode = jump_map(mode, is_sensed, geo.valid, J + B_modes, mu)
    B = active_barrier(B_modes, new_mode)
    barrier_sum = sum_items(B, nbatch)
    # any B_k != 0: every B_k is in [-cap, 0], so their sum is < 0 exactly when one of them is
    avoiding = barrier_sum < 0.0
    if want_repulsion and np.count_nonzero(avoiding):
        eta = repulsion(B, geo, new_mode, frame, repulsion_limit, tangential_gain, nbatch)
    else:
        eta = np.zeros((2,) + J.shape)
    kept = new_mode != 0
    if np.count_nonzero(kept) != kept.size:  # deleted entries get the unit frame back
        frame = np.where(kept, frame, unit_frames(frame.shape))
    return AvoidanceResult(mode=new_mode, frame=frame, barrier=B, in_box=geo.in_box & kept,
                           barrier_sum=barrier_sum, avoiding=avoiding, eta=eta)
