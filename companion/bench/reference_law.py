"""A plain batched numpy implementation of the control law: the benchmark's baseline.

Issue 5 measures the simulator against "a straightforward batched numpy implementation of the
same law, written in an afternoon". This is that implementation, written the plain way on
purpose: arrays with a batch axis for the trials, and ordinary Python loops over agents and
obstacles, one small numpy call per quantity, no fusing, no preallocation tricks, no caching.
It follows DESIGN.md section 2 (algorithm 2, the variant the thesis flies): least-squares
gradient [5]-[8] over neighbours' current samples plus own memory with min spacing, the
degeneracy indicator, selective (or saturating) normalisation 2.2.2, formation [9] with the
switching gain 2.3.2, per-obstacle virtual box in the gradient frame (2.3.4) with modes and the
jump map [12] with hysteresis mu, a barrier of Table 1 (strongly scaled inverse squared), the
repulsion eta of algorithm 2 with a sideways push toward the mode's side, speed clamp; single
integrator agents.

It is never flown and never used by the simulator: it exists only so that "3x faster than the
plain way" is a ratio measured side by side in one run, not a number quoted from memory. The
benchmark also reports how far its trajectories are from the simulator's (details of our
reading differ, e.g. how the box edge segment ends and how eta is smoothed, so they need not
agree to 1e-9; they should tell the same story).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PlainParams:
    alpha: float = 1.8
    beta: float = 5.0
    memory: int = 5
    min_sample_spacing: float = 0.05
    normalisation: str = "selective"
    norm_threshold: float = 0.1
    kappa: float = 1.5
    h: float = 0.4
    rho: float = 0.4
    mu: float = 0.8
    max_speed: float = 1.5
    formation_switching: bool = True
    z_min: float = 1e-4  # cap of the barrier near z = 0 (never an infinity)
    degenerate_eig: float = 1e-6  # smallest eigenvalue of R^T R below which g = 0 [m^2]


def barrier(z: np.ndarray, rho: float, z_min: float) -> np.ndarray:
    """Strongly scaled inverse squared barrier of Table 1: -(rho - z)^4 / z^2 for z < rho."""
    zc = np.maximum(z, z_min)
    return np.where(z < rho, -((rho - zc) ** 4) / zc**2, 0.0)


def nearest_on_barrier(px: np.ndarray, py: np.ndarray, mode: np.ndarray, h: float, seg_len: float):
    """Nearest point (qx, qy) of mode's barrier set (box [-h,h]^2 plus the edge segment).

    Obstacle frame: x' toward the target. Mode 1's segment is y' = +h, x' in [-h-seg_len, -h];
    mode 2's is y' = -h. Inside the box the nearest point is the agent itself (z = 0).
    """
    bx = np.clip(px, -h, h)
    by = np.clip(py, -h, h)
    d_box = (px - bx) ** 2 + (py - by) ** 2
    sy = np.where(mode == 1, h, -h)
    sx = np.clip(px, -h - seg_len, -h)
    d_seg = (px - sx) ** 2 + (py - sy) ** 2
    use_seg = d_seg < d_box
    return np.where(use_seg, sx, bx), np.where(use_seg, sy, by), np.minimum(d_box, d_seg)


def mode_valid(px: np.ndarray, py: np.ndarray, mode: int, h: float) -> np.ndarray:
    """Mode 1 is valid except in {x' < -h, y' > h}; mode 2 except in {x' < -h, y' < -h}."""
    if mode == 1:
        return ~((px < -h) & (py > h))
    return ~((px < -h) & (py < -h))


def simulate_plain(
    start: np.ndarray,  # (B, N, 2) [m, world]
    offsets: np.ndarray,  # (N, 2) formation offsets F [m]
    target: np.ndarray,  # (B, 2) r* [m]
    obstacles: np.ndarray,  # (B, M, 2) [m]
    params: PlainParams,
    dt: float,
    steps: int,
    record_every: int = 1,
) -> np.ndarray:
    """Integrate the swarm; returns recorded positions (T, B, N, 2) incl. t = 0."""
    p = params
    B, N, _ = start.shape
    M = obstacles.shape[1]
    r = start.copy()
    seg_len = math.sqrt(max((p.kappa - math.sqrt(p.rho)) ** 2 - p.h**2, 0.0))  # trap (b)
    mem_pos = np.zeros((B, N, p.memory, 2))
    mem_J = np.zeros((B, N, p.memory))
    mem_count = np.zeros((B, N), dtype=int)
    last_stored = np.full((B, N, 2), np.inf)
    mode = np.zeros((B, N, M), dtype=int)
    frame = np.zeros((B, N, M))
    last_g = np.zeros((B, N, 2))
    last_valid = np.zeros((B, N), dtype=bool)
    out = [r.copy()]
    for step in range(steps):
        d = r - target[:, None, :]
        J = -np.sum(d * d, axis=-1)  # [4], P = I
        u = np.zeros_like(r)
        for i in range(N):
            ri = r[:, i, :]
            # own memory: store a sample after moving min_sample_spacing (2.2.1)
            moved = np.linalg.norm(ri - last_stored[:, i, :], axis=-1) >= p.min_sample_spacing
            if p.memory > 0:
                idx = mem_count[:, i] % p.memory
                b_idx = np.nonzero(moved)[0]
                mem_pos[b_idx, i, idx[b_idx], :] = ri[b_idx]
                mem_J[b_idx, i, idx[b_idx]] = J[b_idx, i]
                mem_count[b_idx, i] += 1
            last_stored[moved, i, :] = ri[moved]
            # obstacles: detection, mode table, jump map [12]
            Bsum = np.zeros(B)
            eta = np.zeros((B, 2))
            for k in range(M):
                c = obstacles[:, k, :]
                rel = ri - c
                dist = np.linalg.norm(rel, axis=-1)
                in_view = dist <= p.kappa
                new = in_view & (mode[:, i, k] == 0)
                if np.any(new):
                    g_ang = np.arctan2(last_g[:, i, 1], last_g[:, i, 0])
                    to_obs = np.arctan2(-rel[:, 1], -rel[:, 0])
                    ang = np.where(last_valid[:, i], g_ang, to_obs)
                    frame[new, i, k] = ang[new]
                cs, sn = np.cos(frame[:, i, k]), np.sin(frame[:, i, k])
                px = cs * rel[:, 0] + sn * rel[:, 1]
                py = -sn * rel[:, 0] + cs * rel[:, 1]
                valid1 = mode_valid(px, py, 1, p.h)
                valid2 = mode_valid(px, py, 2, p.h)
                mode[new, i, k] = np.where(valid1[new], 1, 2)
                mode[~in_view, i, k] = 0
                active = mode[:, i, k] != 0
                _, _, z1 = nearest_on_barrier(px, py, np.full(B, 1), p.h, seg_len)
                _, _, z2 = nearest_on_barrier(px, py, np.full(B, 2), p.h, seg_len)
                B1 = barrier(z1, p.rho, p.z_min)
                B2 = barrier(z2, p.rho, p.z_min)
                Jq1 = np.abs(J[:, i] + B1)
                Jq2 = np.abs(J[:, i] + B2)
                to2 = active & (mode[:, i, k] == 1) & valid2 & (Jq2 <= p.mu * Jq1)
                to1 = active & (mode[:, i, k] == 2) & valid1 & (Jq1 <= p.mu * Jq2)
                mode[to2, i, k] = 2
                mode[to1, i, k] = 1
                q = mode[:, i, k]
                qx, qy, z = nearest_on_barrier(px, py, q, p.h, seg_len)
                Bk = np.where(active, barrier(z, p.rho, p.z_min), 0.0)
                Bsum = Bsum + np.abs(Bk)
                # eta: away from the nearest barrier point, plus a push toward the mode's side
                nx, ny = px - qx, py - qy
                nn = np.sqrt(nx * nx + ny * ny)
                nn_safe = np.where(nn > 1e-9, nn, 1.0)
                nx = np.where(nn > 1e-9, nx / nn_safe, -1.0)
                ny = np.where(nn > 1e-9, ny / nn_safe, 0.0)
                side = np.where(q == 1, -1.0, 1.0)
                ex = np.abs(Bk) * nx
                ey = np.abs(Bk) * (ny + side * np.where(px < p.h, 1.0, 0.0))
                eta[:, 0] += cs * ex - sn * ey
                eta[:, 1] += sn * ex + cs * ey
            # gradient [5]-[8]: rows from neighbours (all-to-all) and own memory
            rows = [r[:, j, :] - ri for j in range(N) if j != i]
            vals = [J[:, j] - J[:, i] for j in range(N) if j != i]
            for m in range(p.memory):
                have = mem_count[:, i] > m
                rows.append(np.where(have[:, None], mem_pos[:, i, m, :] - ri, 0.0))
                vals.append(np.where(have, mem_J[:, i, m] - J[:, i], 0.0))
            R = np.stack(rows, axis=1)  # (B, K, 2)
            b = np.stack(vals, axis=1)  # (B, K)
            A = np.einsum("bki,bkj->bij", R, R)
            rhs = np.einsum("bki,bk->bi", R, b)
            eig_min = np.linalg.eigvalsh(A)[:, 0]
            valid = eig_min > p.degenerate_eig
            A_safe = np.where(valid[:, None, None], A, np.eye(2))
            g = np.linalg.solve(A_safe, rhs[..., None])[..., 0]
            g = np.where(valid[:, None], g, 0.0)
            gn = np.linalg.norm(g, axis=-1)
            if p.normalisation == "selective":
                scale = np.where(gn >= p.norm_threshold, 1.0 / np.maximum(gn, 1e-12), 1.0)
            elif p.normalisation == "saturate":
                scale = 1.0 / np.maximum(gn, p.norm_threshold)
            elif p.normalisation == "always":
                scale = 1.0 / np.maximum(gn, 1e-12)
            else:
                scale = np.ones(B)
            g = g * scale[:, None]
            last_g[:, i, :] = g
            last_valid[:, i] = valid
            # formation [9] with switching 2.3.2
            err_i = ri - offsets[i]
            uf = np.zeros((B, 2))
            for j in range(N):
                if j != i:
                    uf = uf + (err_i - (r[:, j, :] - offsets[j]))
            beta = np.where((Bsum > 0) & p.formation_switching, 0.0, p.beta)
            ui = -beta[:, None] * uf + p.alpha * g + eta
            speed = np.linalg.norm(ui, axis=-1)
            ui = ui * np.minimum(1.0, p.max_speed / np.maximum(speed, 1e-12))[:, None]
            u[:, i, :] = ui
        r = r + u * dt  # single integrator
        if (step + 1) % record_every == 0:
            out.append(r.copy())
    return np.stack(out)
