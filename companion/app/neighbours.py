"""Neighbours as the control law sees them: aged on our clock, predicted to the tick, the too
old ones left out and counted.

A neighbour's state says where it was when it sampled its position; by the time our tick uses
it, it has moved on. We carry it forward along its published velocity to the tick's time, so
the formation and avoidance terms see where it is now rather than where it was. The carry is
bounded: never more than ``max_horizon_s`` (a velocity held for longer is a guess), and never
from a non-finite number (the position as sent is used instead). A neighbour older than
``max_age_s`` is not used at all, and counted under ``stale``.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np

from companion.app.ports import Peer

MAX_HORIZON_S = 0.5   # the longest we carry a neighbour forward along its velocity [s]

# Why a neighbour was left out of the law (the counters in the status line and the record).
STALE = "stale"                    # its position sample is older than the configured age
NOT_MEMBER = "not_member"          # not in swarm.members
BAD_SLOT = "bad_slot"              # outside the formation, or our own slot
DUPLICATE_SLOT = "duplicate_slot"  # another agent claims the same slot (the older is dropped)
DROP_REASONS = (STALE, NOT_MEMBER, BAD_SLOT, DUPLICATE_SLOT)


def predict_position(position, velocity, age_s: float,
                     max_horizon_s: float = MAX_HORIZON_S) -> tuple[np.ndarray, float]:
    """(position carried ``age_s`` ahead along ``velocity``, the horizon used [s]).

    The horizon is ``age_s`` clipped to [0, max_horizon_s]; with no velocity, or any non-finite
    input, the position is returned as it was (horizon 0). Scalar arithmetic: it runs for every
    neighbour before the setpoint goes out."""
    px, py = float(position[0]), float(position[1])
    if velocity is None or not math.isfinite(age_s):
        return np.array((px, py)), 0.0
    vx, vy = float(velocity[0]), float(velocity[1])
    if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(vx) and math.isfinite(vy)):
        return np.array((px, py)), 0.0
    h = min(max(float(age_s), 0.0), float(max_horizon_s))
    return np.array((px + vx * h, py + vy * h)), h


def fresh_and_predicted(peers: list[Peer], max_age_s: float, max_horizon_s: float = MAX_HORIZON_S,
                        drops: Counter | None = None) -> list[Peer]:
    """The peers younger than ``max_age_s``, each with ``position`` predicted to now (``age_s``
    is its sample's age at the tick) and ``sampled_position`` as sent; the others are counted
    in ``drops[STALE]``."""
    out = []
    for p in peers:
        if not (p.age_s <= max_age_s):   # NaN ages are stale too
            if drops is not None:
                drops[STALE] += 1
            continue
        pos, h = predict_position(p.position, p.velocity, p.age_s, max_horizon_s)
        out.append(Peer(agent_id=p.agent_id, slot=p.slot, position=pos, signal=p.signal, age_s=p.age_s,
                        phase=p.phase, velocity=p.velocity, v_cmd=p.v_cmd, predicted=p.predicted,
                        sampled_position=p.position, horizon_s=h, rx_age_s=p.rx_age_s))
    return out


class AgeWindow:
    """Ages seen over a status window: p50 and max, for the journal line."""

    def __init__(self) -> None:
        self._ages: list[float] = []

    def add(self, age_s: float | None) -> None:
        if age_s is not None and math.isfinite(age_s):
            self._ages.append(float(age_s))

    def extend(self, ages) -> None:
        for a in ages:
            self.add(a)

    def summary(self) -> tuple[float, float] | None:
        """(p50, max) [s], None if nothing was seen."""
        if not self._ages:
            return None
        a = np.asarray(self._ages)
        return float(np.median(a)), float(a.max())

    def clear(self) -> None:
        self._ages.clear()
