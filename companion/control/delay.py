"""Delay compensation: predictor feedback with a dead time and a lag measured online.

The thesis' drones crashed from latency (3.2.1, Figures 30 and 47): the velocity an agent
commands acts only a dead time H later (mocap, radio, autopilot) and through the airframe's
velocity response, here a first-order lag of time constant tau, while the law reacts to where
the agent *was*. Predictor feedback (Smith; Krstic for input delay) removes the delay from the
loop: with u the commanded velocity, y_tau the command filtered by the lag
(tau dy/dt = u - y), X the integral of u, and v the velocity measured with the pose,

    r(t + H) = r(t) + tau (1 - e^(-H/tau)) v(t)
               + X(t) - X(t - H) - tau (y_tau(t) - e^(-H/tau) y_tau(t - H))               (P1)

exactly, because every command that moves the vehicle before t + H has already been sent
(tau = 0: r(t) + X(t) - X(t - H)). H counts from the moment the pose was taken, so it holds
the pose's age as well. The law evaluates formation, avoidance and safety at this predicted
position, so the closed loop sees no delay when H and tau are right.

H and tau are measured, not configured (the configured prior only starts the estimate): the
velocity measured now is the lagged command of H ago, so (H, tau) minimise

    E(h, tau) = sum_k w^(t_now - t_k) |v(t_k) - y_tau(t_k - h)|^2                           (P2)

over a grid of candidates, with forgetting time constant ``memory_s``. While the command is
constant every candidate fits equally well and the argmin does not move: the estimate only
learns from manoeuvres. A neighbour's predicted position is moved on with its commanded
velocity over the age of its message, with a bounded horizon (P3).

No airframe is exactly a dead time and a lag, and the grid only holds candidates. What the best
one leaves unexplained is measured as a timing error: a horizon off by delta leaves
v - y_tau(t - H) = delta dy_tau/dt, so

    delta^2 = E(H, tau) / sum_k w^(t_now - t_k) |dy_tau/dt (t_k - H)|^2                      (P5)

and the formation gain is capped so that its loop stays stable through that much dead time
(P4, ``Predictor.formation_scale``).

Layout: ``companion.control.layout``; times are seconds on one monotonic clock.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

LAG_CANDIDATES_S = (0.0, 0.1, 0.2, 0.3, 0.45)  # the lags (P2) chooses among [s]
# how much motion (P5) counts the prior model error as, in (m/s^2)^2 summed over measurements:
# about one manoeuvre of 1 m/s^2 for half a second at the default measurement period
PRIOR_MOTION = 5.0


@dataclass(frozen=True)
class CompensationParams:
    """Predictor feedback (P1)-(P3) and the delay-aware speed limit.

    enabled: False flies the thesis' law as printed (no prediction).
    prior_delay_s, prior_lag_s: the dead time and lag assumed until they are measured [s].
    max_delay_s: the largest dead time the estimator considers and the history keeps [s].
    estimate: measure H and tau online (P2); False keeps the priors.
    resolution_s: spacing of the candidate dead times of (P2) [s].
    memory_s: time constant of the forgetting in (P2) [s].
    update_period_s: (P2) takes a measurement at most this often [s].
    neighbour_horizon_s: the longest a neighbour's position is extrapolated (P3) [s].
    braking_decel: deceleration the airframe can brake with [m/s^2]; with the dead time it
        bounds the speed toward a hazard so that the agent can stop inside the margin.
    model_error_s: how far off the predicted horizon is assumed to be until (P5) measures it
        [s] (all along with ``estimate`` off): what the predictor gets wrong stays in the
        loop as dead time, so the formation gain is capped to keep its loop stable through it.
    """

    enabled: bool = True
    prior_delay_s: float = 0.1
    prior_lag_s: float = 0.2
    max_delay_s: float = 1.5
    estimate: bool = True
    resolution_s: float = 0.02
    memory_s: float = 10.0
    update_period_s: float = 0.1
    neighbour_horizon_s: float = 0.5
    braking_decel: float = 2.0
    model_error_s: float = 0.05

    def __post_init__(self) -> None:
        for name in ("prior_delay_s", "prior_lag_s", "neighbour_horizon_s", "model_error_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        for name in ("max_delay_s", "resolution_s", "memory_s", "update_period_s", "braking_decel"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if self.prior_delay_s > self.max_delay_s:
            raise ValueError(f"prior_delay_s ({self.prior_delay_s}) must be <= max_delay_s "
                             f"({self.max_delay_s})")
        if self.max_delay_s / self.resolution_s > 1000:
            raise ValueError("max_delay_s / resolution_s must be <= 1000 candidate dead times")

    @property
    def lags(self) -> np.ndarray:
        """The candidate lags of (P2), the prior among them [s]."""
        return np.array(sorted(set(LAG_CANDIDATES_S) | {float(self.prior_lag_s)}))


def _decay(dt, tau: np.ndarray) -> np.ndarray:
    """e^(-dt/tau) for each lag (L,) (tau = 0: no memory, 0)."""
    tau = np.asarray(tau, dtype=float)
    return np.where(tau > 0.0, np.exp(-np.asarray(dt) / np.where(tau > 0.0, tau, 1.0)), 0.0)


class CommandHistory:
    """The velocities commanded over the last ``span_s`` seconds, as a ring of entries (time,
    u, X, y_tau for every candidate lag), so that (P1) and (P2) cost a lookup each.

    Each command holds from its time until the next one (what the autopilot does with a
    setpoint). Before the first command the vehicle is at rest: u = 0.
    """

    def __init__(self, span_s: float, min_period_s: float, batch: tuple[int, ...],
                 lags: np.ndarray):
        self.size = int(math.ceil(span_s / min_period_s)) + 2
        self.lags = np.asarray(lags, dtype=float)
        self.batch = tuple(batch)
        nl = len(self.lags)
        self.times = np.full(self.size, -np.inf)
        self.u = np.zeros((2, self.size, *batch))
        self.x = np.zeros((2, self.size, *batch))  # X: integral of u up to the entry [m]
        self.y = np.zeros((nl, 2, self.size, *batch))  # y_tau at the entry [m/s]
        self.head = 0  # next entry to write
        self.count = 0
        self._order = self._order_times = self._order_list = None
        self._cached = None  # (t, state_at(t)) of the last scalar lookup until the next push
        self._batch_index = np.arange(math.prod(batch))
        # e^(-dt/tau) of the one-entry lookup, with _decay's arithmetic: which lags have memory,
        # and the divisor (1 where tau = 0), computed once instead of every lookup
        self._lag_on = self.lags > 0.0
        self._lag_div = np.where(self._lag_on, self.lags, 1.0)

    def _ordered_times(self) -> tuple[np.ndarray, np.ndarray]:
        """Ring indices from the oldest entry to the newest, and their times (kept until the
        next push: every lookup of a tick reads the same ring)."""
        if self._order is None:
            self._order = (self.head + np.arange(self.size)) % self.size
            self._order_times = self.times[self._order]
            self._order_list = self._order_times.tolist()
        return self._order, self._order_times

    def _decay_of(self, dt: float) -> np.ndarray:
        """e^(-dt/tau) for every lag of the history at one dt (L,), by the same arithmetic as
        the batched lookup (one agent alone and in a batch stay bit-identical)."""
        return np.where(self._lag_on, np.exp(-dt / self._lag_div), 0.0)

    def _entry(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Ring index of the entry in force at each time t (any shape), and t minus its time
        (0 before the oldest entry)."""
        order, times = self._ordered_times()
        k = np.minimum(np.maximum(np.searchsorted(times, t, side="right") - 1, 0), self.size - 1)
        idx = order[k]
        t_k = self.times[idx]
        dt = np.where(np.isfinite(t_k) & (t >= t_k), t - np.where(np.isfinite(t_k), t_k, 0.0), 0.0)
        return idx, dt

    def _gather(self, arr: np.ndarray, idx: np.ndarray, axis: int) -> np.ndarray:
        """arr's entries idx (*b) along its entry axis ``axis`` (one entry per batch element),
        as one fancy index over the flattened batch."""
        lead = arr.shape[:axis]
        flat = arr.reshape(lead + (arr.shape[axis], -1))
        out = flat[(slice(None),) * axis + (idx.reshape(-1), self._batch_index)]
        return out.reshape(lead + self.batch)

    def state_at(self, t):
        """(X, y_tau for every lag) at time t, a scalar or one per batch element (*b):
        (2, *b) [m], (L, 2, *b) [m/s]."""
        nl = len(self.lags)
        if self.count == 0:
            return np.zeros((2, *self.batch)), np.zeros((nl, 2, *self.batch))
        if not isinstance(t, float) and np.ndim(t) and np.size(t) == 1:
            t = np.asarray(t).reshape(-1)[0]  # one agent: the one-entry lookup below
        if isinstance(t, float) or np.ndim(t) == 0:  # one time for the whole batch: one entry
            t = float(t)
            if self._cached is not None and self._cached[0] == t:
                return self._cached[1]
            order, times = self._ordered_times()
            k = min(max(bisect.bisect_right(self._order_list, t) - 1, 0), self.size - 1)
            idx = int(order[k])
            t_k = float(self.times[idx])
            dt = t - t_k if (math.isfinite(t_k) and t >= t_k) else 0.0
            u = self.u[:, idx]
            x = self.x[:, idx] + u * dt
            e = self._decay_of(dt).reshape((nl, 1) + (1,) * len(self.batch))
            out = (x, u + (self.y[:, :, idx] - u) * e)
            self._cached = (t, out)
            return out
        t = np.broadcast_to(np.asarray(t, dtype=float), self.batch)
        idx, dt = self._entry(t)
        u = self._gather(self.u, idx, 1)
        x = self._gather(self.x, idx, 1) + u * dt
        y0 = self._gather(self.y, idx, 2)
        e = _decay(dt[None], self.lags.reshape((-1,) + (1,) * dt.ndim))[:, None]
        return x, u + (y0 - u) * e

    def lagged_at(self, t_query: np.ndarray) -> np.ndarray:
        """y_tau at each of the times t_query (G,), for every lag: (L, 2, G, *b) [m/s]."""
        idx, dt = self._entry(t_query)
        u = self.u[:, idx]  # (2, G, *b)
        y0 = self.y[:, :, idx]  # (L, 2, G, *b)
        e = _decay(dt[None], self.lags[:, None]).reshape(
            (len(self.lags), 1, len(t_query)) + (1,) * len(self.batch))
        return u + (y0 - u) * e

    def push(self, now: float, u: np.ndarray) -> None:
        """Record the velocity commanded at time ``now`` (2, *b) [m/s]; at the time of the
        newest entry, it replaces that entry's command (what was really sent)."""
        last = (self.head - 1) % self.size
        if self.count and now < self.times[last]:
            raise ValueError(f"command time {now} is before the previous one")
        if self.count and now == self.times[last]:
            self.u[:, last] = u
            self._cached = None
            return
        x, y = self.state_at(now)
        self.times[self.head] = now
        self.u[:, self.head] = u
        self.x[:, self.head] = x
        self.y[:, :, self.head] = y
        self.head = (self.head + 1) % self.size
        self._order = None
        self._cached = None
        self.count = min(self.count + 1, self.size)


class DelayEstimator:
    """(P2): the dead time and the lag from command to measured velocity, per agent, on a grid
    of candidates (dead times 0, resolution, ..., max_delay_s; lags ``LAG_CANDIDATES_S``), the
    dead time refined between grid points by a parabola."""

    def __init__(self, params: CompensationParams, batch: tuple[int, ...], lags: np.ndarray):
        self.params = params
        self.grid = np.arange(0.0, params.max_delay_s + 0.5 * params.resolution_s, params.resolution_s)
        self.lags = lags
        nb = len(batch)
        # the prior: a shallow bowl around the priors that the first manoeuvres outweigh
        bowl = (((self.grid[None, :] - params.prior_delay_s) / params.max_delay_s) ** 2
                + ((lags[:, None] - params.prior_lag_s) / 0.5) ** 2) * 1e-4
        self.cost = np.broadcast_to(bowl.reshape(bowl.shape + (1,) * nb),
                                    bowl.shape + tuple(batch)).copy()  # (L, G, *b)
        # (P5): the forgotten sum of |d/dt y_tau(t - h)|^2 per candidate, the motion that the
        # residual of (P2) is measured against
        self.motion = np.zeros_like(self.cost)
        self._t_last: float | None = None
        self.delay = np.full(batch, float(params.prior_delay_s))
        self.lag = np.full(batch, float(params.prior_lag_s))
        self.model_error = np.full(batch, float(params.model_error_s))

    def update(self, now: float, v_meas: np.ndarray, history: CommandHistory) -> None:
        """Add the velocity v_meas (2, *b) [m/s] measured with the pose used at ``now``."""
        if history.count == 0:
            return
        if self._t_last is not None and now - self._t_last < self.params.update_period_s:
            return  # a manoeuvre spans many ticks: learning from some of them is enough
        if self._t_last is not None:
            forget = math.exp(-max(now - self._t_last, 0.0) / self.params.memory_s)
            self.cost *= forget
            self.motion *= forget
        self._t_last = now
        e = history.lagged_at(now - self.grid) - v_meas[None, :, None]  # (L, 2, G, *b)
        self.cost += e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1]
        # y_tau(t - g) - y_tau(t - g - resolution) = e[g] - e[g + 1]: the measurement cancels,
        # so the motion is the commands' own (noise-free); the last dead time repeats its neighbour
        d = np.empty_like(e)
        d[:, :, :-1] = (e[:, :, :-1] - e[:, :, 1:]) / self.params.resolution_s
        d[:, :, -1] = d[:, :, -2]
        self.motion += d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]
        self._argmin()

    def _argmin(self) -> None:
        c = self.cost
        nl, g = c.shape[:2]
        flat = c.reshape((nl * g,) + c.shape[2:])
        best = np.argmin(flat, axis=0)
        li, k = np.divmod(best, g)
        self.lag = self.lags[li]
        row = np.take_along_axis(c, li[None, None], axis=0)[0]  # (G, *b): the best lag's row
        km = np.clip(k, 1, g - 2)
        lo = np.take_along_axis(row, (km - 1)[None], axis=0)[0]
        mid = np.take_along_axis(row, km[None], axis=0)[0]
        hi = np.take_along_axis(row, (km + 1)[None], axis=0)[0]
        curv = lo - 2.0 * mid + hi
        shift = np.where(curv > 0.0, 0.5 * (lo - hi) / np.where(curv > 0.0, curv, 1.0), 0.0)
        shift = np.where(k == km, np.clip(shift, -0.5, 0.5), 0.0)
        self.delay = np.clip(self.grid[km] + (k - km + shift) * self.params.resolution_s, 0.0,
                             self.params.max_delay_s)
        # (P5): what the best candidate leaves unexplained, as a timing error: a horizon off by
        # delta leaves v - y_tau(t - h) = delta dy_tau/dt, so delta^2 = E / motion; the prior
        # model_error_s weighs as PRIOR_MOTION of motion until manoeuvres outweigh it
        e_best = np.take_along_axis(row, k[None], axis=0)[0]
        m_best = np.take_along_axis(np.take_along_axis(self.motion, li[None, None], axis=0)[0],
                                    k[None], axis=0)[0]
        prior = self.params.model_error_s
        self.model_error = np.sqrt((e_best + prior * prior * PRIOR_MOTION) / (m_best + PRIOR_MOTION))


class CurvatureEstimate:
    """How fast the gradient estimate's magnitude changes as the agent moves: the secant
    | |g(r_k)| - |g(r_{k-1})| | / |r_k - r_{k-1}| between successive own samples, smoothed (for
    the quadratic field [4] it is 2 lambda of P along the way, for the circle of [15] 2). It
    sets the gradient loop's gain near the target, which the dead time must not destabilise
    (``gradient_taper``). The magnitude, not the vector: while the formation forms, the estimate
    turns quickly without the field being any steeper."""

    def __init__(self, batch: tuple[int, ...]):
        self.value = np.zeros(batch)
        self._g = np.zeros((2, *batch))
        self._r = np.zeros((2, *batch))
        self._has = np.zeros(batch, bool)

    def update(self, stored: np.ndarray, r: np.ndarray, g: np.ndarray, gvalid: np.ndarray) -> None:
        """At the elements that stored a new own sample at r (2, *b) with estimate g."""
        use = stored & gvalid
        if not np.count_nonzero(use):
            return
        dr = np.hypot(*(r - self._r))
        dg = np.abs(np.hypot(g[0], g[1]) - np.hypot(self._g[0], self._g[1]))
        ok = use & self._has & (dr > 0.0)
        ratio = dg / np.where(dr > 0.0, dr, 1.0)
        self.value = np.where(ok, np.where(self.value > 0.0, 0.7 * self.value + 0.3 * ratio, ratio),
                              self.value)
        self._g = np.where(use, g, self._g)
        self._r = np.where(use, r, self._r)
        self._has |= use


def gradient_taper(g: np.ndarray, alpha: float, curvature, delay_s, lag_s):
    """Factor (*b) in [0, 1] on the gradient term near the target: the term's loop gain there
    is alpha c / |g|-scale, and with a dead time H and lag tau a delayed integrator loop is well
    damped while gain * (H + tau) <= 1/2. So the term tapers linearly within
    |g| < 2 alpha c (H + tau) (continuous, no bang-bang reversal at the target)."""
    n = np.hypot(g[0], g[1])
    width = 2.0 * alpha * curvature * (delay_s + lag_s)
    return np.where(n < width, n / np.where(width > 0.0, width, 1.0), 1.0)


@dataclass
class Predictor:
    """What one agent (or a batch) keeps between ticks for predictor feedback."""

    params: CompensationParams
    history: CommandHistory
    estimator: DelayEstimator | None
    curvature: CurvatureEstimate | None = None

    @classmethod
    def initial(cls, params: CompensationParams, batch: tuple[int, ...], min_period_s: float):
        lags = params.lags if params.estimate else np.array([float(params.prior_lag_s)])
        est = DelayEstimator(params, batch, lags) if params.estimate else None
        return cls(params, CommandHistory(params.max_delay_s, min_period_s, batch, lags), est,
                   CurvatureEstimate(batch))

    @property
    def delay_s(self) -> np.ndarray:
        """The dead time in use, from pose to effect [s] (*b)."""
        if self.estimator is None:
            return np.full(self.history.batch, float(self.params.prior_delay_s))
        return self.estimator.delay

    @property
    def lag_s(self) -> np.ndarray:
        """The velocity lag in use [s] (*b)."""
        if self.estimator is None:
            return np.full(self.history.batch, float(self.params.prior_lag_s))
        return self.estimator.lag

    @property
    def model_error_s(self) -> np.ndarray:
        """How far off the predicted horizon is taken to be [s] (*b): (P5) when measuring."""
        if self.estimator is None:
            return np.full(self.history.batch, float(self.params.model_error_s))
        return self.estimator.model_error

    def tick_period(self, now: float) -> float:
        """Time since the previous command [s] (0 before the first)."""
        h = self.history
        if h.count == 0:
            return 0.0
        return max(now - float(h.times[(h.head - 1) % h.size]), 0.0)

    def formation_scale(self, now: float, beta: float, nb_mask: np.ndarray, nbatch: int):
        """Factor (*b) in (0, 1] on the formation gain k = beta (deg + 1) (on a complete graph
        of N agents lambda_max(L) = N = deg + 1) so that

            k <= 1 / max(dt, 2 e)                                                         (P4)

        with dt the tick period and e the model error (P5, or ``model_error_s`` while not
        measuring). A sampled integrator loop of gain k rings once k dt passes 1 (and diverges
        at 2), so a large swarm must not simply sum more neighbours into the same step. And the
        dead time the predictor misjudges acts on the loop as a plain delay: k e <= 1/2 keeps it
        well inside (M1)'s pi/2."""
        dt = self.tick_period(now)
        deg = nb_mask.sum(axis=nb_mask.ndim - nbatch - 1)  # 0/1 counts: exact in any order
        k_span = beta * (deg + 1.0) * np.maximum(dt, 2.0 * self.model_error_s)
        return 1.0 / np.maximum(k_span, 1.0)

    def observe(self, now: float, v_meas) -> None:
        """Feed the estimator with the velocity measured with this pose (2, *b) [m/s] (None:
        no new measurement)."""
        if self.estimator is not None and v_meas is not None:
            self.estimator.update(now, np.asarray(v_meas, dtype=float), self.history)

    def predict(self, now: float, pos: np.ndarray, v_meas) -> np.ndarray:
        """(P1): where the agent will be when the command issued now acts, (2, *b) [m].
        v_meas: the velocity measured with the pose (None: assume the lagged command's)."""
        H, tau = self.delay_s, self.lag_s
        h = self.history
        x_now, y_now = h.state_at(now)
        x_then, y_then = h.state_at(now - H)
        # tau is one of the lags: its index (np.clip's arithmetic, without its overhead)
        li = np.minimum(np.maximum(np.searchsorted(h.lags, tau), 0), len(h.lags) - 1)
        if np.all(li == li.flat[0]):  # one lag for the whole batch (always for one agent)
            y_now, y_then = y_now[int(li.flat[0])], y_then[int(li.flat[0])]
        else:
            y_now = np.take_along_axis(y_now, li[None, None], axis=0)[0]
            y_then = np.take_along_axis(y_then, li[None, None], axis=0)[0]
        e = np.where(tau > 0.0, np.exp(-H / np.where(tau > 0.0, tau, 1.0)), 0.0)
        v0 = y_then if v_meas is None else np.asarray(v_meas, dtype=float)
        return pos + tau * (1.0 - e) * v0 + (x_now - x_then) - tau * (y_now - e * y_then)


def extrapolate_neighbours(predicted: np.ndarray, v_cmd: np.ndarray, age_s, horizon_s: float):
    """(P3): neighbours' predicted positions (2, K, *b) [m] moved on by their commanded
    velocities (2, K, *b) [m/s] over the age of their messages (K, *b) or scalar [s], at most
    ``horizon_s``: beyond it a neighbour's intent is too old to extrapolate further."""
    age = np.minimum(np.maximum(np.asarray(age_s, dtype=float), 0.0), horizon_s)  # np.clip's arithmetic
    return predicted + v_cmd * age


def stopping_distance(speed, delay_s, decel: float):
    """Distance an agent moving at ``speed`` [m/s] covers before it stands still: the dead time
    at full speed, then braking at ``decel`` [m/s^2]."""
    return speed * delay_s + speed * speed / (2.0 * decel)


def speed_for_distance(distance, delay_s, decel: float):
    """The largest speed whose stopping distance fits in ``distance`` [m] (inverse of
    ``stopping_distance``): v = a (sqrt(H^2 + 2 d / a) - H)."""
    d = np.maximum(np.asarray(distance, dtype=float), 0.0)
    return decel * (np.sqrt(delay_s * delay_s + 2.0 * d / decel) - delay_s)
