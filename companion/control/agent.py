"""The per-agent controller that flight uses: one agent, one tick at a time.

``AgentController.step`` is ``Law.step`` (the simulator's batched path) with a batch of one:
no second implementation of any equation. Flight splits it where the setpoint goes out:
``command`` gives the velocity, ``finish`` (after the send) stores what the next tick needs and
returns the whole ``AgentCommand``; ``step`` is the two in a row.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.control.delay import extrapolate_neighbours
from companion.control.formation import rotated_offsets
from companion.control.law import Law, LawState, StepResult
from companion.control.params import ControlParams


@dataclass(frozen=True)
class NeighbourObs:
    """What an agent knows of its neighbours this tick (from the mesh).

    positions: (K, 2) [m, world]; signal: (K,) what each shared (J_q for algorithm 1, J for 2);
    slots: (K,) int formation slot of each (0..N-1, not the agent's own, no duplicates).
    For delay compensation (all three or none): predicted (K, 2) where each neighbour said it
    will be when its command acts [m, world]; v_cmd (K, 2) its commanded velocity [m/s];
    age_s (K,) how old its message is, on this agent's clock [s].
    """

    positions: np.ndarray
    signal: np.ndarray
    slots: np.ndarray
    predicted: np.ndarray | None = None
    v_cmd: np.ndarray | None = None
    age_s: np.ndarray | None = None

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
    predicted: np.ndarray | None = None  # (2,) where the command acts [m, world] (compensation)
    delay_s: float | None = None  # dead time in use, pose to effect [s] (compensation)
    lag_s: float | None = None  # velocity lag in use [s] (compensation)
    model_error_s: float | None = None  # how far off the prediction is measured to be [s] (P5)


_NO_OBSTACLES = np.zeros((0, 2))
_NO_OBSTACLES.flags.writeable = False


class AgentController:
    """Stateful controller of the agent in formation ``slot``.

    params: ControlParams; offsets: (N, 2) offsets F of the whole formation [m, world] (at t = 0;
    rotated by omega t for [24]); slot: this agent's row of ``offsets``. Keeps the agent's own
    sample memory and its obstacle mode table (one entry per obstacle id in view).
    min_period_s: the shortest time between two ticks [s] (sizes the command history of the
    delay compensation).
    """

    def __init__(self, params: ControlParams, offsets, slot: int, min_period_s: float = 0.01):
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
        self._state = LawState.initial(params, (1,), min_period_s)
        self._pred = np.zeros((2, self.n, 1))  # neighbours' predicted positions, slot order
        self._pred_v = np.zeros((2, self.n, 1))  # and their commanded velocities
        self._table: dict[int, tuple[int, float, float]] = {}  # id -> (mode, cos, sin)
        self._F = np.ascontiguousarray(off.T)  # (2, N), static formation
        self._F_nb = self._F[:, :, None]
        self._F_own = self._F[:, self.slot:self.slot + 1]
        # neighbour rows padded to the whole formation, in slot order (the simulator's layout),
        # reused tick after tick: only the rows of the neighbours heard are rewritten
        self._nb = np.zeros((3, self.n, 1))
        self._mask = np.zeros((self.n, 1))
        self._slots_key: bytes | None = None  # slots of the last tick (validated), as bytes
        self._slots_index = None  # their index into the slot axis: a slice when contiguous
        # the obstacle ids of the last tick and the entries the law returned for them
        self._ids: list[int] | None = None
        self._ids_distinct = False
        self._last_mode = self._last_frame = None
        self.last: StepResult | None = None
        self._pending = None  # (StepResult, J, obstacle ids, count) between command and finish

    def _set_slots(self, slots: np.ndarray) -> None:
        """Validate a new set of neighbour slots and lay the padded buffers out for it."""
        n, k = self.n, slots.shape[0]
        if k:
            if (not np.issubdtype(slots.dtype, np.integer) or slots.min() < 0 or slots.max() >= n
                    or (slots == self.slot).any() or len(set(slots.tolist())) != k):
                raise ValueError(f"neighbours: slots {slots.tolist()} must be distinct, in 0..{n - 1}, "
                                 f"and not the own slot {self.slot}")
        self._nb[:] = 0.0
        self._mask[:] = 0.0
        first = int(slots[0]) if k else 0
        if k and np.array_equal(slots, np.arange(first, first + k)):
            at = slice(first, first + k)  # the usual case: a plain view, cheaper than fancy indexing
        else:
            at = slots.astype(np.intp)
        self._mask[at, 0] = 1.0
        self._slots_index = at

    def record_command(self, t: float, velocity) -> None:
        """What the vehicle was really sent at time t [s, the clock of ``step``]: zero for a hold
        or the watchdog's stop, instead of the law's velocity, so that the delay compensation
        predicts from the commands that are on their way (t at or after the last tick)."""
        pred = self._state.predictor
        if pred is None:
            return
        v = np.asarray(velocity, dtype=float).reshape(2, 1)
        if not math.isfinite(float(v.sum())):
            raise ValueError(f"velocity must be 2 finite numbers [m/s], got {velocity!r}")
        h = pred.history
        last = float(h.times[(h.head - 1) % h.size]) if h.count else -math.inf
        pred.history.push(max(float(t), last), v)

    def delay_estimate(self) -> tuple[float, float, float] | None:
        """(dead time, velocity lag, model error) [s] the delay compensation uses now; None
        when it is off."""
        pred = self._state.predictor
        if pred is None:
            return None
        return float(pred.delay_s[0]), float(pred.lag_s[0]), float(pred.model_error_s[0])

    @property
    def mode_table(self) -> dict[int, tuple[int, float, float]]:
        """Copy of the obstacle table: id -> (mode, cos, sin of the box frame)."""
        return dict(self._table)

    def step(self, t: float, position, signal: float, neighbours: NeighbourObs,
             obstacle_positions=None, obstacle_ids=None, boundary_on: bool | None = None,
             u_extra=None, measured_velocity=None) -> AgentCommand:
        """One control tick: ``command`` then ``finish`` (arguments: ``command``)."""
        self.command(t, position, signal, neighbours, obstacle_positions, obstacle_ids,
                     boundary_on, u_extra, measured_velocity)
        return self.finish()

    def command(self, t: float, position, signal: float, neighbours: NeighbourObs,
                obstacle_positions=None, obstacle_ids=None, boundary_on: bool | None = None,
                u_extra=None, measured_velocity=None) -> np.ndarray:
        """The velocity of one control tick (2,) [m/s, world], finite, |v| <= max_speed. Call
        ``finish`` next, once the velocity is sent (or not): the tick's memory is stored there.

        t: seconds since mission start (rotating formation [24]); position: (2,) [m, world];
        signal: own measured J; neighbours: NeighbourObs; obstacle_positions (M, 2) [m, world]
        and obstacle_ids (M,) int: obstacles sensed now (the caller senses within kappa; entries
        beyond kappa are deleted by [12] here too). boundary_on: False exempts this agent from
        boundary avoidance (default: params.safety.boundary_enabled). u_extra: optional (2,) velocity [m/s] added before the clamp (a
        reference path, 3.2.1.3). measured_velocity: (2,) the velocity measured with this pose
        [m/s, world] (delay compensation learns the dead time from it; None: none new).
        ``t`` must not decrease. Raises ValueError on non-finite or malformed input (never
        commands a NaN).
        """
        if self._pending is not None:
            raise RuntimeError("AgentController.command called twice without finish")
        pos = np.asarray(position, dtype=float).reshape(-1)
        if pos.shape != (2,) or not (math.isfinite(pos[0]) and math.isfinite(pos[1])):
            raise ValueError(f"position must be 2 finite numbers [m], got {position!r}")
        J = float(signal)
        if not math.isfinite(J):
            raise ValueError(f"signal must be finite, got {signal!r}")
        if boundary_on is None:
            boundary_on = self.params.safety.boundary_enabled
        nb_pos = np.asarray(neighbours.positions, dtype=float).reshape(-1, 2)
        nb_sig = np.asarray(neighbours.signal, dtype=float).reshape(-1)
        slots = np.asarray(neighbours.slots).reshape(-1)
        k = nb_pos.shape[0]
        if nb_sig.shape[0] != k or slots.shape[0] != k:
            raise ValueError(f"neighbours: {k} positions, {nb_sig.shape[0]} signals, {slots.shape[0]} slots")
        nb, mask = self._nb, self._mask
        key = slots.tobytes() + slots.dtype.str.encode()
        if key != self._slots_key:
            self._set_slots(slots)
            self._slots_key = key
        if k:
            at = self._slots_index
            nb[:2, at, 0] = nb_pos.T
            nb[2, at, 0] = nb_sig
            if not math.isfinite(nb.sum()) and not np.isfinite(nb).all():  # sum: cheap, exact if finite
                nb[:, at, 0] = 0.0  # leave the buffer clean for the next tick
                raise ValueError("neighbours: non-finite position or signal")
        if self.params.omega == 0.0:
            F_own, F_nb = self._F_own, self._F_nb
        else:
            F = rotated_offsets(self.offsets, self.params.omega, float(t)).T  # (2, N) at t, [24]
            F_own, F_nb = F[:, self.slot:self.slot + 1], F[:, :, None]
        p1 = pos.reshape(2, 1)
        # obstacle table aligned with what is sensed now
        if obstacle_positions is None:
            obs = _NO_OBSTACLES
        else:
            obs = np.asarray(obstacle_positions, dtype=float).reshape(-1, 2)
        m = obs.shape[0]
        if obstacle_ids is None:
            ids = list(range(m))
        else:
            id_arr = np.asarray(obstacle_ids).reshape(-1)
            ids = id_arr.tolist() if id_arr.dtype.kind in "iu" else [int(i) for i in id_arr]
        if len(ids) != m:
            raise ValueError(f"{m} obstacle positions but {len(ids)} ids")
        if ids != self._ids and len(set(ids)) != m:
            raise ValueError(f"obstacle_ids must be distinct, got {ids}")
        if m and not all(map(math.isfinite, obs.ravel().tolist())):
            raise ValueError("obstacle_positions must be finite")
        if ids == self._ids and self._ids_distinct:
            # the same obstacles as last tick: last tick's entries are the table, row for row
            # (deleted ones are mode 0 with frame (1, 0), as the table gives for a missing id)
            ob_mode, ob_frame = self._last_mode, self._last_frame
        else:
            table = self._table
            ob_mode = np.zeros((m, 1), dtype=np.int8)
            ob_frame = np.zeros((2, m, 1))
            ob_frame[0] = 1.0
            for j, i in enumerate(ids):
                e = table.get(i)
                if e is not None:
                    ob_mode[j, 0] = e[0]
                    ob_frame[0, j, 0] = e[1]
                    ob_frame[1, j, 0] = e[2]
        ob_rel = p1[:, None] - obs.T[:, :, None]  # (2, M, 1)
        extra = None
        if u_extra is not None:
            extra = np.asarray(u_extra, dtype=float).reshape(2, 1)
            if not math.isfinite(float(extra.sum())):
                raise ValueError(f"u_extra must be 2 finite numbers [m/s], got {u_extra!r}")
        v_meas = nb_pred = nb_v = None
        if self._state.predictor is not None:
            if measured_velocity is not None:
                v_meas = np.asarray(measured_velocity, dtype=float).reshape(2, 1)
                if not math.isfinite(float(v_meas.sum())):
                    v_meas = None  # a broken velocity estimate teaches the estimator nothing
            nb_pred, nb_v = self._predicted_neighbours(neighbours, nb)
        r = self._law.command(self._state, p1, np.array([J]), F_own, nb, mask,
                           F_nb, ob_rel, ob_mode, ob_frame, boundary_on, extra,
                           now=float(t), v_meas=v_meas, nb_pred=nb_pred, nb_v=nb_v)
        # The final clamp turns a non-finite vector into zero so that nothing ever commands a
        # NaN; in flight that would hide a broken law as a silent hover. Say which term broke
        # (the agent then holds, lands and exits non-zero).
        if not math.isfinite(sum(float(t.sum()) for t in r.terms.values()) + float(r.shared[0])):
            bad = [name for name, t in r.terms.items() if not math.isfinite(float(t.sum()))]
            self._law.remember(self._state, r)  # the tick happened: the next one goes on from it
            raise ValueError(f"control law produced a non-finite {', '.join(bad) or 'shared signal'}"
                             " term (a parameter or input out of range)")
        self._pending = (r, J, ids, m)
        return r.v[:, 0]

    def finish(self, sent=None) -> AgentCommand:
        """After ``command``: store what the next tick needs (own sample memory, gradient
        estimate, obstacle table, and with delay compensation the command that really went out)
        and return the tick's ``AgentCommand``. sent: the velocity that was sent instead of the
        law's (2,) [m/s] (zero for a hold or a refused setpoint); None: the law's went out."""
        if self._pending is None:
            raise RuntimeError("AgentController.finish called without command")
        r, J, ids, m = self._pending
        self._pending = None
        sent_v = None
        if sent is not None and self._state.predictor is not None:
            sent_v = np.asarray(sent, dtype=float).reshape(2, 1)
            if not math.isfinite(float(sent_v.sum())):
                raise ValueError(f"sent velocity must be 2 finite numbers [m/s], got {sent!r}")
        self._law.remember(self._state, r, sent_v)
        self.last = r
        modes = r.mode[:, 0].tolist()
        cs, sn = r.frame[:, :, 0].tolist()
        self._table = {i: (q, c, s) for i, q, c, s in zip(ids, modes, cs, sn) if q != 0}
        if ids != self._ids:
            self._ids, self._ids_distinct = ids, len(set(ids)) == m
        self._last_mode, self._last_frame = r.mode, r.frame
        v = r.v[:, 0]
        return AgentCommand(
            velocity=v,
            shared_signal=float(r.shared[0]),
            J=J,
            J_q=float(r.J_q[0]),
            gradient=r.g[:, 0],
            gradient_valid=bool(r.gvalid[0]),
            avoiding=bool(r.avoiding[0]),
            modes=tuple((i, q, math.atan2(s, c)) for i, (q, c, s) in self._table.items()),
            terms={name: t[:, 0] for name, t in r.terms.items()},
            in_keepout=bool(np.count_nonzero(r.in_box)),
            predicted=None if r.predicted is None else r.predicted[:, 0],
            delay_s=None if r.delay_s is None else float(r.delay_s[0]),
            lag_s=None if self._state.predictor is None else float(self._state.predictor.lag_s[0]),
            model_error_s=(None if self._state.predictor is None
                           else float(self._state.predictor.model_error_s[0])),
        )

    def _predicted_neighbours(self, neighbours: NeighbourObs, nb: np.ndarray):
        """(P3) in the padded slot layout: each neighbour's predicted position moved on by its
        commanded velocity over its message's age, and that velocity; a neighbour that sent no
        prediction stands where it was seen, at rest."""
        out, vel = self._pred, self._pred_v
        out[:] = nb[:2]
        vel[:] = 0.0
        if neighbours.predicted is None or not len(neighbours.slots):
            return out, vel
        pred = np.asarray(neighbours.predicted, dtype=float).reshape(-1, 2)
        vc = np.asarray(neighbours.v_cmd, dtype=float).reshape(-1, 2)
        age = np.asarray(neighbours.age_s, dtype=float).reshape(-1)
        if not (np.isfinite(pred).all() and np.isfinite(vc).all() and np.isfinite(age).all()):
            raise ValueError("neighbours: non-finite predicted position, velocity or age")
        at = self._slots_index
        out[:, at, 0] = extrapolate_neighbours(pred.T, vc.T, age,
                                               self.params.compensation.neighbour_horizon_s)
        vel[:, at, 0] = vc.T
        return out, vel
