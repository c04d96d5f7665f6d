"""One tick of the whole control law, for any batch of agents (DESIGN section 2):

    avoidance modes and barriers (jump map [12], Table 1, [17])
    -> shared value (J_q = J + sum B for algorithm 1 [10], J for algorithm 2)
    -> least-squares gradient over neighbours' shared values + own memory ([5]-[8], 2.2.1)
    -> u = u_f (switched, [9]/[15]/[16]/[24]) + alpha I g_hat (2.2.2, [13] ascent)
           (+ go-to-point 3.3) (+ eta of algorithm 2 [18]/[19] with traps (a), (b) handled)
    -> clamp to max_speed -> safety suite (3.2) -> clamp again.

The simulator calls ``Law.step`` with batch = (agents, trials); ``AgentController`` with
batch = (1,). Same function, same numbers. Layout: ``companion.control.layout``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from companion.control.barriers import make_barrier
from companion.control.delay import Predictor, gradient_taper
from companion.control.formation import formation_velocity, goto_velocity, switched_gain
from companion.control.gradient import SampleMemory, ls_moments, normalise_gradient, solve_moments
from companion.control.obstacles import avoid, segment_end
from companion.control.params import ControlParams
from companion.control.safety import apply_safety, braking_factor, clamp_speed


@dataclass
class LawState:
    """What an agent remembers between ticks (all but the obstacle table, which the caller keeps:
    a growing/shrinking dict in flight, a fixed array in the simulator).
    memory: own samples; g (2, *b), gvalid (*b): latest raw gradient estimate."""

    memory: SampleMemory
    g: np.ndarray
    gvalid: np.ndarray
    predictor: Predictor | None = None  # delay compensation (None: the law as printed)

    @classmethod
    def initial(cls, params: ControlParams, batch: tuple[int, ...],
                min_period_s: float = 0.01) -> "LawState":
        """min_period_s: the shortest time between two ticks [s] (sizes the command history)."""
        comp = params.compensation
        predictor = Predictor.initial(comp, batch, min_period_s) if comp.enabled else None
        return cls(SampleMemory.empty(params.memory, batch), np.zeros((2, *batch)),
                   np.zeros(batch, bool), predictor)


@dataclass
class StepResult:
    """Outputs of one tick, world frame, SI units; (*b) unless noted."""

    v: np.ndarray  # (2, *b) commanded velocity [m/s], finite, |v| <= max_speed
    shared: np.ndarray  # what to publish: J_q (algorithm 1) or J (algorithm 2)
    J: np.ndarray
    J_q: np.ndarray  # J + sum of active barrier values
    g: np.ndarray  # (2, *b) raw least-squares estimate (before normalisation)
    gvalid: np.ndarray
    avoiding: np.ndarray
    mode: np.ndarray  # (M, *b) obstacle entries after the jump map (0 = deleted)
    frame: np.ndarray  # (2, M, *b) box frames (cos, sin)
    barrier: np.ndarray  # (M, *b)
    in_box: np.ndarray  # (M, *b)
    terms: dict = field(default_factory=dict)  # name -> (2, *b) velocity term [m/s]
    predicted: np.ndarray | None = None  # (2, *b) where the command acts [m] (compensation)
    delay_s: np.ndarray | None = None  # (*b) dead time in use [s] (compensation)
    # what ``Law.remember`` stores once the command is out: the own sample (x, y, shared value)
    # (3, *b), the position it was taken at (2, *b), and the tick's time [s]
    sample: np.ndarray | None = None
    position: np.ndarray | None = None
    now: float = 0.0


class Law:
    """The configured law: ``ControlParams`` plus what is derived from them once."""

    def __init__(self, params: ControlParams):
        self.params = params
        self.barrier = make_barrier(params.barrier, params.rho, params.barrier_min_distance ** 2,
                                    params.barrier_cap)
        self.x_end = segment_end(params.kappa, params.h, params.rho)
        self.scale_by_signal = params.algorithm == 1 and params.signal_scaling

    def step(self, state: LawState, pos, J, F, nb, nb_mask, nb_F, ob_rel, ob_mode, ob_frame,
             boundary_on=True, u_extra=None, *, now: float = 0.0, v_meas=None,
             nb_pred=None, nb_v=None) -> StepResult:
        """One tick for a batch ``b``: ``command`` then ``remember`` (arguments: ``command``).
        Mutates ``state``."""
        r = self.command(state, pos, J, F, nb, nb_mask, nb_F, ob_rel, ob_mode, ob_frame,
                         boundary_on, u_extra, now=now, v_meas=v_meas, nb_pred=nb_pred, nb_v=nb_v)
        self.remember(state, r)
        return r

    def command(self, state: LawState, pos, J, F, nb, nb_mask, nb_F, ob_rel, ob_mode, ob_frame,
                boundary_on=True, u_extra=None, *, now: float = 0.0, v_meas=None,
                nb_pred=None, nb_v=None) -> StepResult:
        """The velocity of one tick for a batch ``b``, and everything the tick computed; what
        the next tick needs from this one is stored by ``remember`` (flight calls it once the
        velocity is sent: nothing of it changes this tick's command). Feeds the delay
        estimator (``state`` changes there).

        pos (2, *b) own position [m]; J (*b) own measured signal; F (2, *b) own formation offset
        now (F_i(t)); nb (3, K, *b) neighbour slots: x, y [m], shared value; nb_mask (K, *b) 1 if
        heard; nb_F (2, K, *b) their offsets; ob_rel (2, M, *b) r - c per obstacle [m];
        ob_mode (M, *b), ob_frame (2, M, *b) the entries from the previous tick (mode 0: none);
        boundary_on: bool or (*b) mask of agents applying boundary avoidance.
        u_extra: optional (2, *b) velocity [m/s] added before the clamp (a reference path to
        follow, as in the boundary tests of 3.2.1.3).
        With delay compensation (``state.predictor``): now [s] the tick's time; v_meas (2, *b)
        the velocity measured with this pose [m/s] (None: no new measurement); nb_pred
        (2, K, *b) the neighbours' predicted positions at the time the command acts [m]
        (``extrapolate_neighbours``; None: their positions in ``nb``); nb_v (2, K, *b) their
        commanded velocities [m/s] (None: at rest). Formation, avoidance
        and safety then act at the predicted position; the gradient stays with the samples,
        which were measured where the agents were.
        """
        p = self.params
        nbatch = J.ndim
        comp = state.predictor
        at, nb_at, ob_at = pos, nb[:2], ob_rel
        if comp is not None:
            comp.observe(now, v_meas)
            at = comp.predict(now, pos, v_meas)
            ob_at = ob_rel + (at - pos)[:, None]
            if nb_pred is not None:
                nb_at = nb_pred
        av = avoid(ob_at, ob_mode, ob_frame, J, state.g, state.gvalid, kappa=p.kappa, h=p.h,
                   mu=p.mu, x_end=self.x_end, barrier=self.barrier,
                   scale_by_signal=self.scale_by_signal, repulsion_limit=p.repulsion_limit,
                   tangential_gain=p.tangential_gain, want_repulsion=p.algorithm == 2,
                   sensed_rel=None if comp is None else ob_rel)
        J_q = J + av.barrier_sum
        shared = J_q if p.algorithm == 1 else J
        own = np.empty((3,) + J.shape)  # (x, y, shared value)
        own[:2] = pos
        own[2] = shared
        # least squares over neighbours' latest shared samples and own memory ([5]-[8], 2.2.1)
        mem = state.memory
        S = ls_moments(nb - own[:, None], nb_mask, nbatch)
        if mem.size:
            S = S + ls_moments(mem.data - own[:, None], mem.used, nbatch)
        g, gvalid = solve_moments(S, p.degeneracy_tol)
        u_g = p.alpha * normalise_gradient(g, p.normalisation, p.norm_threshold)  # [13], ascent
        if comp is not None:
            u_g = u_g * gradient_taper(g, p.alpha, comp.curvature.value, comp.delay_s, comp.lag_s)
        # formation over the actual neighbours, switched off while avoiding (2.3.2)
        beta = switched_gain(p.beta, av.avoiding, p.formation_switching)
        if comp is not None:
            beta = beta * comp.formation_scale(now, p.beta, nb_mask, nbatch)
        u_f = formation_velocity(beta, at - F, nb_at - nb_F, nb_mask, nbatch)
        u = u_f + u_g
        terms = {"formation": u_f, "gradient": u_g, "avoidance": av.eta}
        if p.goal is not None:
            u_goto = goto_velocity(p.goal_gain, at, p.goal)
            u = u + u_goto
            terms["goto"] = u_goto
        if p.algorithm == 2:
            u = u + av.eta  # [19] v = u_T + eta
        if u_extra is not None:
            u = u + u_extra
            terms["reference"] = u_extra
        u = clamp_speed(u, p.max_speed)
        nb_rel = at[:, None] - nb_at if p.safety.version else None  # version 0 needs none
        v = clamp_speed(apply_safety(p.safety, at, u, nb_rel, nb_mask, nbatch, boundary_on),
                        p.max_speed)
        terms["safety"] = v - u
        if comp is not None:
            v_safe = v
            # an obstacle's repulsion is never slowed: it is what keeps the agent off the box
            keep = av.eta if p.algorithm == 2 else 0.0
            f = self._brake(v, at, nb_at, nb_v, nb_mask, comp.delay_s, nbatch, boundary_on)
            v = clamp_speed(keep + f * (v - keep), p.max_speed)
            terms["braking"] = v - v_safe
        return StepResult(v=v, shared=shared, J=J, J_q=J_q, g=g, gvalid=gvalid,
                          avoiding=av.avoiding, mode=av.mode, frame=av.frame, barrier=av.barrier,
                          in_box=av.in_box, terms=terms,
                          predicted=None if comp is None else at,
                          delay_s=None if comp is None else comp.delay_s,
                          sample=own, position=pos, now=now)

    def remember(self, state: LawState, result: StepResult, sent=None) -> None:
        """What the next tick needs from this one (2.2.1's own-sample memory, the latest
        gradient estimate, and with delay compensation the command history (P1) and the
        curvature): call once per ``command``. sent (2, *b): the velocity that really went out
        when it is not the law's (a hold's zero) [m/s]; None: the law's."""
        p = self.params
        stored = state.memory.push(result.sample, p.min_sample_spacing)
        state.g, state.gvalid = result.g, result.gvalid
        comp = state.predictor
        if comp is not None:
            comp.history.push(result.now, result.v if sent is None else sent)
            comp.curvature.update(stored, result.position, result.g, result.gvalid)

    def _brake(self, v, at, nb_at, nb_v, nb_mask, delay_s, nbatch: int, boundary_on):
        """Delay compensation's margins, as a factor (*b) on the velocity: the closing speed
        toward every neighbour and every wall may not exceed what the agent can stop from
        within the dead time plus braking (``braking_factor``), measured from the predicted
        position. A neighbour's keep-out is half the gap down to the non-collision safety
        radius (both may close in); a wall's is the bound itself. Obstacles need no such limit: their barrier already acts at the
        predicted position, sqrt(rho) before the box, and sliding along a face must stay free."""
        p = self.params
        decel = p.compensation.braking_decel
        f = np.ones(v.shape[1:])
        if p.safety.version and nb_at.shape[1]:
            to_nb = nb_at - at[:, None]
            gap = 0.5 * (np.hypot(to_nb[0], to_nb[1]) - p.safety.safety_radius)
            f = braking_factor(v, to_nb, gap, nb_mask, delay_s, decel, nbatch, nb_v)
        b = p.safety.boundary
        if p.safety.version and b is not None and boundary_on is not False:
            walls = np.zeros((2, 4) + at.shape[1:])
            gaps = np.empty((4,) + at.shape[1:])
            for i, (axis, side) in enumerate(((0, 0), (0, 1), (1, 0), (1, 1))):
                walls[axis, i] = 1.0 if side else -1.0
                gaps[i] = (b[axis][1] - at[axis]) if side else (at[axis] - b[axis][0])
            on = np.ones((4,) + at.shape[1:]) * (1.0 if boundary_on is True else np.asarray(boundary_on))
            f = np.minimum(f, braking_factor(v, walls, gaps, on, delay_s, decel, nbatch))
        return f
