"""Graph quantities of 1.2.1 and the convergence radius [14]."""

from __future__ import annotations

import math

import numpy as np


def laplacian(adjacency: np.ndarray) -> np.ndarray:
    """[1] L = Delta - A for a symmetric 0/1 (or weighted) adjacency (N, N); diagonal ignored."""
    a = np.asarray(adjacency, dtype=float)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"adjacency must be square (N, N), got shape {a.shape}")
    a = a.copy()
    np.fill_diagonal(a, 0.0)
    a = 0.5 * (a + a.T)  # the thesis' graphs are undirected
    return np.diag(a.sum(axis=1)) - a


def algebraic_connectivity(adjacency: np.ndarray) -> float:
    """lambda_2, the second smallest eigenvalue of the graph Laplacian (0 if disconnected,
    N for all-to-all). One agent alone: 0."""
    lap = laplacian(adjacency)
    if lap.shape[0] < 2:
        return 0.0
    ev = np.linalg.eigvalsh(lap)
    lam2 = float(ev[1])
    return 0.0 if lam2 < 1e-12 else lam2


def all_to_all(n: int) -> np.ndarray:
    """Adjacency of the complete graph on n agents (the thesis' tests)."""
    return np.ones((n, n)) - np.eye(n)


def range_graph(positions: np.ndarray, range_m: float) -> np.ndarray:
    """Adjacency of agents within ``range_m`` [m] of each other; positions (N, 2) [m]."""
    p = np.asarray(positions, dtype=float)
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
    a = (d <= range_m).astype(float)
    np.fill_diagonal(a, 0.0)
    return a


def convergence_radius(alpha: float, beta: float, n_agents: int, lambda_2: float,
                       gbar: float = 1.0) -> float:
    """[14] eps = 2 alpha sqrt(N) gbar / (beta lambda_2) [m]: the radius around the target the
    formation centroid converges to. gbar is the largest gradient magnitude the law uses (1 under
    normalisation). A disconnected graph (lambda_2 = 0) or beta = 0 gives infinity."""
    if beta <= 0 or lambda_2 <= 0:
        return math.inf
    return 2.0 * alpha * math.sqrt(n_agents) * gbar / (beta * lambda_2)
