"""The small interfaces the agent talks to, so each edge can be swapped (real or loopback).

Frames: world (x, y horizontal, z up) [m], [m/s]; times [s, time.monotonic()] of this process.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np


@dataclass(frozen=True)
class Peer:
    """A neighbour's latest state, fresh (younger than the mesh TTL).

    From the mesh port, ``position`` is what the neighbour sent and ``age_s`` the age of that
    sample on our clock. The agent's neighbour phase then predicts ``position`` to the tick's
    time (``sampled_position`` keeps what was sent, ``horizon_s`` how far it was carried).
    """

    agent_id: int
    slot: int
    position: np.ndarray      # (2,) [m, world]
    signal: float             # what it shares: J_q (algorithm 1) or J (algorithm 2)
    age_s: float              # of its position sample, on our clock [s]
    phase: str = ""
    velocity: np.ndarray | None = None        # (2,) [m/s, world], its measured velocity
    v_cmd: np.ndarray | None = None           # (2,) [m/s, world], what it commanded (None: not sent)
    predicted: np.ndarray | None = None       # (2,) [m, world], where it predicts itself (None: not sent)
    sampled_position: np.ndarray | None = None  # (2,) as sent, before our prediction
    horizon_s: float = 0.0                    # how far ahead of its sample we predicted it [s]
    rx_age_s: float | None = None             # since we received it (local clock) [s]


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
    t_sample: float | None = None  # when the position was sampled [s, monotonic]
    v_cmd: np.ndarray | None = None       # (2,) commanded velocity [m/s, world]
    predicted: np.ndarray | None = None   # (2,) where it predicts itself [m, world]


class MeshPort(Protocol):
    def open(self) -> None: ...
    def close(self) -> None: ...
    def publish(self, state: OwnState) -> None: ...
    def peers(self, now: float | None = None) -> list[Peer]: ...   # ages at `now` [s, monotonic]
    def alive(self) -> set[int]: ...
    def poll_commands(self) -> list[str]: ...


@dataclass(frozen=True)
class PoseSample:
    """This drone's pose: position (3,) [m, world], yaw-bearing quaternion (world, FLU body),
    when it reached this process (``t_rx``) and when it was captured (``t_capture``: the
    camera exposure or the autopilot's estimate, mapped onto our clock; the receive time when
    the source gives nothing better). Both [s, monotonic]."""

    position: np.ndarray
    t_rx: float
    q_wxyz: tuple[float, float, float, float] | None = None
    t_capture: float | None = None
    velocity: np.ndarray | None = None    # (3,) [m/s, world] when the source measures it

    @property
    def captured_at(self) -> float:
        return self.t_rx if self.t_capture is None else self.t_capture

    def age_s(self, now: float) -> float:
        """Age of the pose at ``now`` [s]: from its capture, not its receipt."""
        return now - self.captured_at


class PoseSource(Protocol):
    """Where this drone's pose comes from.

    ``listen(callback)``: optional; the source calls ``callback()`` from any thread as soon as
    a new pose of this drone is stored, so the control step can run on it at once. A source
    without it is polled at the loop's deadline.
    """

    def open(self) -> None: ...
    def close(self) -> None: ...
    def latest(self) -> PoseSample | None: ...
    def obstacles(self) -> list[tuple[int, np.ndarray]]: ...   # (id, (2,) [m, world]) from mocap bodies


PoseListener = Callable[[], None]
