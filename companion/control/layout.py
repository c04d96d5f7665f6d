"""Array layout shared by every equation function of the control core.

Batch axes TRAIL. A scalar per agent has shape ``b`` (the batch shape); a vector
``(2, *b)`` (x, y) or ``(3, *b)`` (x, y, signal); a set of K items (neighbour slots, memory
rows, obstacles) puts its item axis right before the batch: ``(K, *b)``, ``(2, K, *b)``.
The simulator steps ``b = (agents, trials)`` at once; ``AgentController`` calls the same
functions with ``b = (1,)``. (Trailing batch axes keep the long axis contiguous: numpy's
broadcasting and reductions are 4-10x faster that way than with a short innermost axis.)

``sum_items`` adds the K items in order, k = 0, 1, ..., with the same rounding whatever the
batch shape, so that one agent stepped alone and the same agent in a batch of trials give the
same numbers bit for bit (numpy's ``sum`` switches to pairwise summation when the reduced axis
ends up innermost, as it does for a batch of one).
"""

from __future__ import annotations

import math

import numpy as np


def stack_pair(a, b) -> np.ndarray:
    """(2, *shape): a and b (equal shapes) as the two rows of one array, np.stack([a, b])'s
    result without its per-call checks (a tick makes dozens of these from arrays of one
    element, where the checks cost more than the copy)."""
    a = np.asarray(a)
    out = np.empty((2,) + a.shape, dtype=np.result_type(a, b))
    out[0] = a
    out[1] = b
    return out


def sum_items(x: np.ndarray, nbatch: int) -> np.ndarray:
    """Sum over the item axis, the one just before the last ``nbatch`` axes, sequentially."""
    axis = x.ndim - nbatch - 1
    if x.shape[axis] == 0:
        return np.zeros(x.shape[:axis] + x.shape[axis + 1:])
    if math.prod(x.shape[axis + 1:]) < 8:
        return np.add.accumulate(x, axis=axis)[(slice(None),) * axis + (-1,)]
    return np.add.reduce(x, axis=axis)
