"""Communication graphs of the simulator: who hears whom each step.

all_to_all (default, the thesis' tests), range (only agents within ``range_m`` at send time),
and a per-message drop rate. A receiver keeps each sender's latest message and trusts it for
``ttl_s`` (as the mesh does with its TTL). Arrays: messages (R, N, T) = (x, y, shared value, ...)
per sender and trial; views (R, K=N senders, N receivers, T) and mask (K, N, T or 1).
"""

from __future__ import annotations

import numpy as np


class Comms:
    def __init__(self, n: int, trials: int, *, graph: str = "all_to_all", range_m: float | None = None,
                 drop_rate: float = 0.0, ttl_s: float = 0.5, rng: np.random.Generator | None = None,
                 rows: int = 3):
        if graph not in ("all_to_all", "range"):
            raise ValueError(f"comms graph {graph!r} unknown (all_to_all | range)")
        if graph == "range" and not (range_m and range_m > 0):
            raise ValueError("comms graph range needs range_m > 0")
        if not 0.0 <= drop_rate < 1.0:
            raise ValueError("comms drop_rate must be in [0, 1)")
        self.n, self.trials = n, trials
        self.graph, self.range_m, self.drop_rate, self.ttl_s = graph, range_m, drop_rate, ttl_s
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.ideal = graph == "all_to_all" and drop_rate == 0.0
        self._not_self = (1.0 - np.eye(n))[:, :, None]  # (K, N, 1)
        if not self.ideal:
            self._last = np.zeros((rows, n, n, trials))
            self._time = np.full((n, n, trials), -np.inf)

    def deliver(self, t: float, messages: np.ndarray):
        """Messages sent now (3, N, T) -> (views, mask) for every receiver."""
        if self.ideal:
            return messages[:, :, None, :], self._not_self
        heard = np.broadcast_to(self._not_self > 0, (self.n, self.n, self.trials)).copy()
        if self.graph == "range":
            d = messages[:2, :, None, :] - messages[:2, None, :, :]
            heard &= d[0] * d[0] + d[1] * d[1] <= self.range_m * self.range_m
        if self.drop_rate > 0:
            heard &= self.rng.random((self.n, self.n, self.trials)) >= self.drop_rate
        np.copyto(self._last, messages[:, :, None, :], where=heard[None])
        self._time[heard] = t
        mask = (t - self._time <= self.ttl_s + 1e-9).astype(float)
        return self._last, mask

    def age(self, t: float):
        """How long ago each receiver heard each sender's latest message [s]: (K, N, T), or 0
        when every message arrives (a dropped message leaves the previous one in use)."""
        if self.ideal:
            return 0.0
        return np.where(np.isfinite(self._time), t - self._time, 0.0)
