"""The small interfaces the agent talks to, so each edge can be swapped (real or loopback).

Frames: world (x, y horizontal, z up) [m], [m/s]; times [s, time.monotonic()] of this process.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class Peer:
    """A neighbour's latest state, fresh (younger than the mesh TTL)."""

    agent_id: int
    slot: int
    position: np.ndarray      # (2,) [m, world]
    signal: float             # what it shares: J_q (algorithm 1) or J (algorithm 2)
    age_s: float              # since we received it (local clock)
    phase: str = ""


@dataclass(frozen=True)
class OwnState:
    """What this agent publishes each tick."""

    agent_id: int
    slot: int
    position: np.ndarray      # (3,) [m, world]
    velocity: np.ndarray      # (3,) [m/s, world], measured
    J: float
    J_q: float
    shared_signal: float
    avoiding: bool
    phase: str
    loop_hz: float | None = None   # measured control rate (None until first measured)


class MeshPort(Protocol):
    def open(self) -> None: ...
    def close(self) -> None: ...
    def publish(self, state: OwnState) -> None: ...
    def peers(self) -> list[Peer]: ...
    def alive(self) -> set[int]: ...
    def poll_commands(self) -> list[str]: ...


@dataclass(frozen=True)
class PoseSample:
    """This drone's pose: position (3,) [m, world], yaw-bearing quaternion (world, FLU body),
    and when we received it [s, monotonic]."""

    position: np.ndarray
    t_rx: float
    q_wxyz: tuple[float, float, float, float] | None = None


class PoseSource(Protocol):
    def open(self) -> None: ...
    def close(self) -> None: ...
    def latest(self) -> PoseSample | None: ...
    def obstacles(self) -> list[tuple[int, np.ndarray]]: ...   # (id, (2,) [m, world]) from mocap bodies
