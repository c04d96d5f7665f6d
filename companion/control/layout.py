"""Array layout shared by every equation function of the control core.

Batch axes TRAIL. A scalar per agent has shape ``batch``; a set of K items (neighbour rows,
memory rows, obstacles) has shape ``(K, *batch)``; x and y components are separate arrays.
The simulator steps ``batch = (agents, trials)`` at once; ``AgentController`` calls the same
functions with ``batch = (1,)``. (Trailing batch axes keep the long axis contiguous: numpy's
broadcasting and reductions are 4-10x faster that way than with a short innermost axis.)

``sum_rows`` adds the K items in order, k = 0, 1, ..., with the same rounding whatever the batch
shape, so that one agent stepped alone and the same agent in a batch of trials give bit-identical
numbers (numpy's own ``sum`` switches to pairwise summation when the batch is one element).
"""

from __future__ import annotations

import numpy as np


def sum_rows(x: np.ndarray) -> np.ndarray:
    """Sum over the leading (item) axis, sequentially in item order: shape (K, *b) -> b."""
    if x.shape[0] == 0:
        return np.zeros(x.shape[1:])
    if x.ndim == 1 or x[0].size < 8:
        return np.add.accumulate(x, axis=0)[-1]
    return np.add.reduce(x, axis=0)


def safe_norm(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """sqrt(x^2 + y^2), finite for finite input (hypot does not overflow)."""
    return np.hypot(x, y)
