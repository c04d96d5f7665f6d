"""The launcher's own view of the mesh: who is alive, what each agent last said, commands out.

The launcher is not a member of the swarm: it opens an observer session (H4's mesh in
observer mode: subscribe to every state, never publish one), listening on its own loopback
port and connected to every agent's listen endpoint. States are judged by local receive
time, as the agents judge each other's.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Protocol


@dataclass(frozen=True)
class ObservedState:
    """One agent's latest state as the launcher received it.

    position: (x, y) [m, world frame]; received_at: launcher's time.monotonic() [s];
    loop_hz: the agent's control rate as observed from consecutive state messages.
    """

    agent_id: int
    received_at: float
    seq: int
    position: tuple[float, float]
    phase: str
    modes: str
    neighbours: int | None
    avoiding: bool
    loop_hz: float | None


class SwarmObserver(Protocol):
    def open(self) -> None: ...
    def close(self) -> None: ...
    def alive_ids(self) -> set[int]: ...
    def latest(self) -> dict[int, ObservedState]: ...
    def send_command(self, kind: str) -> None: ...  # "start" | "stop" | "land"


class RateEstimator:
    """Messages per second from one sender, over a sliding window of sequence numbers.

    Using the sender's sequence (not our receive count) keeps the estimate right when a
    few messages are lost on the way."""

    def __init__(self, window_s: float = 2.0) -> None:
        self.window_s = window_s
        self._samples: list[tuple[float, int]] = []

    def add(self, now: float, seq: int) -> None:
        self._samples.append((now, seq))
        while self._samples and now - self._samples[0][0] > self.window_s:
            self._samples.pop(0)

    def rate(self) -> float | None:
        if len(self._samples) < 2:
            return None
        (t0, s0), (t1, s1) = self._samples[0], self._samples[-1]
        if t1 <= t0 or s1 <= s0:
            return None
        return (s1 - s0) / (t1 - t0)


def _finite_pair(value: Any) -> tuple[float, float] | None:
    try:
        x, y = float(value[0]), float(value[1])
    except (TypeError, ValueError, IndexError):
        return None
    return (x, y) if math.isfinite(x) and math.isfinite(y) else None


def monotonic() -> float:
    return time.monotonic()
