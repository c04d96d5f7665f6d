"""The per-agent controller that flight uses: one agent, one tick at a time.

``AgentController.step`` is ``Law.step`` (the simulator's batched path) with a batch of one:
no second implementation of any equation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from companion.control.formation import rotated_offsets
from companion.control.law import Law, LawState, StepResult
from companion.control.params import ControlParams


@dataclass(frozen=True)
class NeighbourObs:
    """What an agent knows of its neighbours this tick (from the mesh).

    positions: (K, 2) [m, world]; signal: (K,) what each shared (J_q for algorithm 1, J for 2);
    slots: (K,) int formation slot of each (0..N-1, not the agent's own, no duplicates).
    """

    positions: np.ndarray
    signal: np.ndarray
    slots: np.ndarray

    @classmethod
    def empty(cls) -> "NeighbourObs":
        return cls(np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=int))


@dataclass(frozen=True)
class AgentCommand:
    """Result of one tick.

    velocity: (2,) [m/s, world frame], always finite, |v| <= max_speed.
    shared_signal: what to publish to neighbours (J_q for algorithm 1, J for algorithm 2).
    J: own measured signal; J_q: J + sum of active barrier values.
    gradient: (2,) raw least-squares estimate; gradient_valid: the indicator I of [13].
    avoiding: any barrier value non-zero (formation gain switched off, 2.3.2).
    modes: per obstacle entry (obstacle_id, mode 1|2, box frame angle [rad, world]).
    terms: name -> (2,) velocity term [m/s]: formation, gradient, avoidance, safety (+ goto).
    """

    velocity: np.ndarray
    shared_signal: float
    J: float
    J_q: float
    gradient: np.ndarray
    gradient_valid: bool
    avoiding: bool
    modes: tuple[tuple[int, int, float], ...]
    terms: dict = field(default_factory=dict)
    in_keepout: bool = False


class AgentController:
    """Stateful controller of the agent in formation ``slot``.

    params: ControlParams; offsets: (N, 2) offsets F of the whole formation [m, world] (at t = 0;
    rotated by omega t for [24]); slot: this agent's row of ``offsets``. Keeps the agent's own
    sample memory and its obstacle mode table (one entry per obstacle id in view).
    """

    def __init__(self, params: ControlParams, offsets, slot: int):
        off = np.asarray(offsets, dtype=float)
        if off.ndim != 2 or off.shape[1] != 2 or off.shape[0] < 1 or not np.all(np.isfinite(off)):
            raise ValueError(f"offsets must be a finite (N, 2) array, got shape {off.shape}")
        if not (0 <= int(slot) < off.shape[0]):
            raise ValueError(f"slot {slot} outside 0..{off.shape[0] - 1}")
        self.params = params
        self.offsets = off
        self.slot = int(slot)
        self.n = off.shape[0]
        self._law = Law(params)
        self._state = LawState.initial(params, (1,))
        self._table: dict[int, tuple[int, float, float]] = {}  # id -> (mode, cos, sin)
        self.last: StepResult | None = None

    @property
    def mode_table(self) -> dict[int, tuple[int, float, float]]:
        """Copy of the obstacle table: id -> (mode, cos, sin of the box frame)."""
        return dict(self._table)

    def step(self, t: float, position, signal: float, neighbours: NeighbourObs,
             obstacle_positions=None, obstacle_ids=None, boundary_on: bool = True) -> AgentCommand:
        """One control tick.

        t: seconds since mission start (rotating formation [24]); position: (2,) [m, world];
        signal: own measured J; neighbours: NeighbourObs; obstacle_positions (M, 2) [m, world]
        and obstacle_ids (M,) int: obstacles sensed now (the caller senses within kappa; entries
        beyond kappa are deleted by [12] here too). Raises ValueError on non-finite or
        malformed input (never commands a NaN).
        """
        pos = np.asarray(position, dtype=float).reshape(-1)
        if pos.shape != (2,) or not np.all(np.isfinite(pos)):
            raise ValueError(f"position must be 2 finite numbers [m], got {position!r}")
        J = float(signal)
        if not np.isfinite(J):
            raise ValueError(f"signal must be finite, got {signal!r}")
        n = self.n
        nb_pos = np.asarray(neighbours.positions, dtype=float).reshape(-1, 2)
        nb_sig = np.asarray(neighbours.signal, dtype=float).reshape(-1)
        slots = np.asarray(neighbours.slots).reshape(-1)
        k = nb_pos.shape[0]
        if nb_sig.shape[0] != k or slots.shape[0] != k:
            raise ValueError(f"neighbours: {k} positions, {nb_sig.shape[0]} signals, {slots.shape[0]} slots")
        if k:
            if not (np.all(np.isfinite(nb_pos)) and np.all(np.isfinite(nb_sig))):
                raise ValueError("neighbours: non-finite position or signal")
            if slots.min() < 0 or slots.max() >= n or np.any(slots == self.slot) or len(set(slots.tolist())) != k:
                raise ValueError(f"neighbours: slots {slots.tolist()} must be distinct, in 0..{n - 1}, "
                                 f"and not the own slot {self.slot}")
        # neighbour rows padded to the whole formation, in slot order (same layout as the simulator)
        nb_x = np.zeros((n, 1))
        nb_y = np.zeros((n, 1))
        nb_v = np.zeros((n, 1))
        mask = np.zeros((n, 1))
        if k:
            nb_x[slots, 0] = nb_pos[:, 0]
            nb_y[slots, 0] = nb_pos[:, 1]
            nb_v[slots, 0] = nb_sig
            mask[slots, 0] = 1.0
        F = rotated_offsets(self.offsets, self.params.omega, float(t))
        fx = F[:, 0:1]
        fy = F[:, 1:2]
        x = pos[0:1]
        y = pos[1:2]
        # obstacle table aligned with what is sensed now
        if obstacle_positions is None:
            obs = np.zeros((0, 2))
        else:
            obs = np.asarray(obstacle_positions, dtype=float).reshape(-1, 2)
        ids = (np.arange(obs.shape[0]) if obstacle_ids is None
               else np.asarray(obstacle_ids).reshape(-1).astype(int))
        if ids.shape[0] != obs.shape[0]:
            raise ValueError(f"{obs.shape[0]} obstacle positions but {ids.shape[0]} ids")
        if not np.all(np.isfinite(obs)):
            raise ValueError("obstacle_positions must be finite")
        m = obs.shape[0]
        entries = [self._table.get(int(i), (0, 1.0, 0.0)) for i in ids]
        ob_mode = np.array([[e[0]] for e in entries], dtype=np.int8).reshape(m, 1)
        ob_cos = np.array([[e[1]] for e in entries], dtype=float).reshape(m, 1)
        ob_sin = np.array([[e[2]] for e in entries], dtype=float).reshape(m, 1)
        ob_px = x - obs[:, 0:1]
        ob_py = y - obs[:, 1:2]
        r = self._law.step(self._state, x, y, np.array([J]), F[self.slot, 0:1], F[self.slot, 1:2],
                           nb_x, nb_y, nb_v, mask, fx, fy, ob_px, ob_py, ob_mode, ob_cos, ob_sin,
                           boundary_on)
        self.last = r
        modes = r.mode[:, 0].tolist()
        cs = r.cos[:, 0].tolist()
        sn = r.sin[:, 0].tolist()
        self._table = {int(i): (q, c, s) for i, q, c, s in zip(ids.tolist(), modes, cs, sn) if q != 0}
        return AgentCommand(
            velocity=np.array([r.vx[0], r.vy[0]]),
            shared_signal=float(r.shared[0]),
            J=J,
            J_q=float(r.J_q[0]),
            gradient=np.array([r.gx[0], r.gy[0]]),
            gradient_valid=bool(r.gvalid[0]),
            avoiding=bool(r.avoiding[0]),
            modes=tuple((i, q, float(np.arctan2(s, c))) for i, (q, c, s) in self._table.items()),
            terms={name: np.array([v[0][0] if np.ndim(v[0]) else v[0], v[1][0] if np.ndim(v[1]) else v[1]])
                   for name, v in r.terms.items()},
            in_keepout=bool(np.any(r.in_box)),
        )
