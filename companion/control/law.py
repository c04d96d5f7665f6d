"""One tick of the whole control law, for any batch of agents (DESIGN section 2):

    avoidance modes and barriers (jump map [12], Table 1, [17])
    -> shared value (J_q = J + sum B for algorithm 1 [10], J for algorithm 2)
    -> least-squares gradient over neighbours' shared values + own memory ([5]-[8], 2.2.1)
    -> u = u_f (switched, [9]/[15]/[16]/[24]) + alpha I g_hat (2.2.2, [13] ascent)
           (+ go-to-point 3.3) (+ eta of algorithm 2 [18]/[19] with traps (a), (b) handled)
    -> clamp to max_speed -> safety suite (3.2) -> clamp again.

The simulator calls ``control_step`` with batch = (agents, trials); ``AgentController`` with
batch = (1,). Same function, same numbers. Layout: ``companion.control.layout``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from companion.control.barriers import make_barrier
from companion.control.formation import formation_velocity, goto_velocity, switched_gain
from companion.control.gradient import SampleMemory, ls_moments, normalise_gradient, solve_moments
from companion.control.obstacles import avoid, segment_end
from companion.control.params import ControlParams
from companion.control.safety import apply_safety, clamp_speed


@dataclass
class LawState:
    """What an agent remembers between ticks (everything but the obstacle table, which the
    caller keeps: a growing/shrinking dict in flight, a fixed array in the simulator).
    memory: own samples; gx, gy, gvalid: latest raw gradient estimate (*b)."""

    memory: SampleMemory
    gx: np.ndarray
    gy: np.ndarray
    gvalid: np.ndarray

    @classmethod
    def initial(cls, params: ControlParams, batch: tuple[int, ...]) -> "LawState":
        return cls(SampleMemory.empty(params.memory, batch), np.zeros(batch), np.zeros(batch),
                   np.zeros(batch, bool))


@dataclass
class StepResult:
    """Outputs of one tick (*b unless noted), world frame, SI units."""

    vx: np.ndarray  # commanded velocity [m/s], finite, |v| <= max_speed
    vy: np.ndarray
    shared: np.ndarray  # what to publish: J_q (algorithm 1) or J (algorithm 2)
    J: np.ndarray
    J_q: np.ndarray  # J + sum of active barrier values
    gx: np.ndarray  # raw least-squares estimate (before normalisation)
    gy: np.ndarray
    gvalid: np.ndarray
    avoiding: np.ndarray
    mode: np.ndarray  # (M, *b) obstacle entries after the jump map (0 = deleted)
    cos: np.ndarray  # (M, *b) box frames
    sin: np.ndarray
    barrier: np.ndarray  # (M, *b)
    in_box: np.ndarray  # (M, *b)
    terms: dict = field(default_factory=dict)  # name -> (x, y) velocity terms [m/s]


class Law:
    """The configured law: ``ControlParams`` plus what is derived from them once."""

    def __init__(self, params: ControlParams):
        self.params = params
        self.barrier = make_barrier(params.barrier, params.rho, params.barrier_min_distance ** 2,
                                    params.barrier_cap)
        self.x_end = segment_end(params.kappa, params.h, params.rho)
        self.scale_by_signal = params.algorithm == 1 and params.signal_scaling

    def step(self, state: LawState, x, y, J, fx, fy, nb_x, nb_y, nb_val, nb_mask, nb_fx, nb_fy,
             ob_px, ob_py, ob_mode, ob_cos, ob_sin, boundary_on=True) -> StepResult:
        """One tick. Own: x, y [m], J, formation offset fx, fy (F_i at this time) (*b).
        Neighbour slots (K, *b): positions nb_x, nb_y, shared values nb_val, mask nb_mask (1 if
        heard), their offsets nb_fx, nb_fy. Obstacles (M, *b): ob_px, ob_py = r - c [m], and the
        entries' mode / box frame from the previous tick (mode 0: none). Mutates ``state``."""
        p = self.params
        av = avoid(ob_px, ob_py, ob_mode, ob_cos, ob_sin, J, state.gx, state.gy, state.gvalid,
                   kappa=p.kappa, h=p.h, mu=p.mu, x_end=self.x_end, barrier=self.barrier,
                   scale_by_signal=self.scale_by_signal, repulsion_limit=p.repulsion_limit,
                   tangential_gain=p.tangential_gain, want_repulsion=p.algorithm == 2)
        J_q = J + av.barrier_sum
        own = J_q if p.algorithm == 1 else J
        # least squares over neighbours' latest shared samples and own memory ([5]-[8], 2.2.1)
        m = ls_moments(nb_x - x, nb_y - y, nb_val - own, nb_mask)
        mem = state.memory
        if mem.size:
            mm = ls_moments(mem.x - x, mem.y - y, mem.value - own, mem.used)
            m = tuple(a + b for a, b in zip(m, mm))
        gx, gy, gvalid = solve_moments(*m, p.degeneracy_tol)
        nx, ny = normalise_gradient(gx, gy, p.normalisation, p.norm_threshold)
        ugx = p.alpha * nx  # [13] with ascent (J has its maximum at the target); I via gvalid
        ugy = p.alpha * ny
        # formation over the actual neighbours, switched off while avoiding (2.3.2)
        beta = switched_gain(p.beta, av.avoiding, p.formation_switching)
        ufx, ufy = formation_velocity(beta, x - fx, y - fy, nb_x - nb_fx, nb_y - nb_fy, nb_mask)
        ux = ufx + ugx
        uy = ufy + ugy
        terms = {"formation": (ufx, ufy), "gradient": (ugx, ugy)}
        if p.goal is not None:
            gox, goy = goto_velocity(p.goal_gain, x, y, p.goal)
            ux = ux + gox
            uy = uy + goy
            terms["goto"] = (gox, goy)
        if p.algorithm == 2:
            ux = ux + av.eta_x
            uy = uy + av.eta_y
        terms["avoidance"] = (av.eta_x, av.eta_y)
        ux, uy = clamp_speed(ux, uy, p.max_speed)
        sx, sy = apply_safety(p.safety, x, y, ux, uy, x - nb_x, y - nb_y, nb_mask, boundary_on)
        vx, vy = clamp_speed(sx, sy, p.max_speed)
        terms["safety"] = (vx - ux, vy - uy)
        mem.push(x, y, own, p.min_sample_spacing)
        state.gx, state.gy, state.gvalid = gx, gy, gvalid
        return StepResult(vx=vx, vy=vy, shared=own, J=J, J_q=J_q, gx=gx, gy=gy, gvalid=gvalid,
                          avoiding=av.avoiding, mode=av.mode, cos=av.cos, sin=av.sin,
                          barrier=av.barrier, in_box=av.in_box, terms=terms)
