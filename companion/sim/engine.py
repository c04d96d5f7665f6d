"""The Monte Carlo engine: every trial and every agent stepped at once through the control
core's own ``Law.step`` (batch = (agents, trials)), or, for comparison, one agent at a time
through ``AgentController`` (what flight runs): same inputs, same numbers.

Per step k (t = k dt), for all trials at once:
  measure J (+ noise) -> deliver last step's messages (comms graph) -> sense obstacles
  -> control law -> publish (position, shared value) -> dynamics (delay, lag, integrate).
Perturbations of 2.5 / 3.6: agents' start positions, the target and the obstacles, each moved
uniformly within +-perturbation [m] in x and y, independently per trial.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from companion.control import AgentController, ControlParams, NeighbourObs
from companion.control.delay import extrapolate_neighbours
from companion.control.formation import rotated_offsets
from companion.control.law import Law, LawState
from companion.scenario import SCHEMA, convergence_radius_m
from companion.control.obstacles import sensed
from companion.sim.comms import Comms
from companion.sim.dynamics import Dynamics
from companion.sim.metrics import TrialMetrics, evaluate_trajectory, summarize
from companion.sim.world import Signal

ENGINES = ("batched", "per_agent")
RECORD_BUDGET = 4_000_000  # recorded (trial, sample, agent) triples before decimating


@dataclass
class Reference:
    """A path to follow instead of (in addition to) the law's own terms: agent i tracks the
    ellipse centre + (a cos(w t + 2 pi i/N), b sin(...)), w = 2 pi / period, with feed-forward
    velocity plus ``gain`` times the position error (3.2.1.3 boundary tests)."""

    center: tuple[float, float]
    semi_axes: tuple[float, float]
    period_s: float
    gain: float

    def velocity(self, t: float, pos: np.ndarray) -> np.ndarray:
        """pos (2, N, T) -> (2, N, T) [m/s]."""
        n = pos.shape[1]
        w = 2.0 * math.pi / self.period_s
        ph = (w * t + 2.0 * math.pi * np.arange(n) / n)[:, None]
        a, b = self.semi_axes
        ref = np.stack([self.center[0] + a * np.cos(ph), self.center[1] + b * np.sin(ph)])
        ff = np.stack([-a * w * np.sin(ph), b * w * np.cos(ph)])
        return ff + self.gain * (ref - pos)


@dataclass
class SimSetup:
    """Everything a run needs, as arrays [m, s, world frame]. ``trials`` = T, N agents, M obstacles."""

    params: ControlParams
    offsets: np.ndarray  # (N, 2) formation offsets F at t = 0
    starts: np.ndarray  # (T, N, 2)
    targets: np.ndarray  # (T, 2)
    obstacles: np.ndarray  # (T, M, 2)
    obstacle_radii: np.ndarray  # (M,)
    signal: Signal
    # the scenario's declared defaults, for a setup built by hand
    dt: float = SCHEMA["sim.dt"].default
    steps: int = round(SCHEMA["sim.duration"].default / SCHEMA["sim.dt"].default)
    lag_s: float = SCHEMA["dynamics.lag_s"].default
    delay_s: float = SCHEMA["dynamics.delay_s"].default
    sensing_delay_s: float = SCHEMA["dynamics.sensing_delay_s"].default
    jitter_s: float = SCHEMA["dynamics.jitter_s"].default
    neighbour_delay_steps: int = SCHEMA["comms.delay_steps"].default
    graph: str = SCHEMA["comms.graph"].default
    range_m: float | None = None
    drop_rate: float = SCHEMA["comms.drop_rate"].default
    ttl_s: float = 0.5
    boundary_on: np.ndarray | None = None  # (N,) bool; None = all
    reference: Reference | None = None
    seed: int = SCHEMA["sim.seed"].default
    record_every: int | None = None  # None: every step unless over RECORD_BUDGET
    agent_radius: float = SCHEMA["agents.agent_radius"].default
    nominal_starts: np.ndarray | None = None  # (N, 2) unperturbed starts; None: trial 0's

    @property
    def trials(self) -> int:
        return self.starts.shape[0]

    @property
    def n(self) -> int:
        return self.starts.shape[1]


@dataclass
class SimResult:
    """A finished run. positions (trials, R, N, 2) at ``times`` (R,) (maybe decimated);
    centroid (trials, R, 2); box_frames (trials, N, M, 2) the (cos, sin) of the box frame each
    agent last used for each obstacle, box_seen (trials, N, M) whether it ever detected it;
    metrics one TrialMetrics per trial; summary: ``summarize(...)``; eps_m of [14]."""

    scenario: object
    algorithm: int
    params: ControlParams
    eps_m: float
    metrics: list[TrialMetrics]
    times: np.ndarray
    positions: np.ndarray
    centroid: np.ndarray
    targets: np.ndarray
    obstacles: np.ndarray
    obstacle_radii: np.ndarray
    box_frames: np.ndarray
    box_seen: np.ndarray
    summary: dict = field(default_factory=dict)
    wall_time_s: float = 0.0
    engine: str = "batched"

    @property
    def trials(self) -> list[TrialMetrics]:
        return self.metrics

    def trajectory(self, trial: int) -> tuple[np.ndarray, np.ndarray]:
        """(times (R,), positions (R, N, 2)) of one trial."""
        return self.times, self.positions[trial]


def setup_from_scenario(scenario, *, trials: int | None = None, seed: int | None = None,
                        algorithm: int | None = None) -> SimSetup:
    """Draw the Monte Carlo trials of a scenario (perturbations of 2.5 / 3.6)."""
    alg = scenario.algorithm if algorithm is None else int(algorithm)
    params = scenario.control_params(algorithm=alg)
    T = int(trials if trials is not None else scenario.sim.trials)
    if T < 1:
        raise ValueError(f"trials must be >= 1, got {T}")
    sd = int(scenario.sim.seed if seed is None else seed)
    rng = np.random.default_rng(sd)
    offsets = np.asarray(scenario.formation_offsets(), dtype=float)
    start = np.asarray(scenario.start_positions(), dtype=float)
    obstacles = np.asarray(scenario.obstacle_positions(), dtype=float).reshape(-1, 2)
    target = np.asarray(scenario.signal.target, dtype=float)
    n, m = start.shape[0], obstacles.shape[0]
    p = float(scenario.sim.perturbation)
    what = set(scenario.sim.perturb)
    d_agents = rng.uniform(-p, p, (T, n, 2)) if "agents" in what else np.zeros((T, n, 2))
    d_target = rng.uniform(-p, p, (T, 2)) if "target" in what else np.zeros((T, 2))
    d_obs = rng.uniform(-p, p, (T, m, 2)) if "obstacles" in what else np.zeros((T, m, 2))
    agents_on = scenario.safety.boundary.agents
    on = None
    if agents_on is not None:
        on = np.zeros(n, bool)
        on[list(agents_on)] = True
    ref = None
    if scenario.reference is not None:
        r = scenario.reference
        ref = Reference(tuple(r.center), tuple(r.semi_axes), r.period_s, r.gain)
    dt = float(scenario.sim.dt)
    return SimSetup(
        params=params, offsets=offsets, starts=start[None] + d_agents, targets=target[None] + d_target,
        obstacles=obstacles[None] + d_obs,
        obstacle_radii=np.array([o.radius for o in scenario.obstacles], dtype=float).reshape(m),
        signal=Signal.from_spec(scenario.signal), dt=dt,
        steps=int(round(float(scenario.sim.duration) / dt)),
        lag_s=scenario.dynamics.lag_s, delay_s=scenario.dynamics.delay_s,
        sensing_delay_s=scenario.dynamics.sensing_delay_s, jitter_s=scenario.dynamics.jitter_s,
        neighbour_delay_steps=scenario.comms.delay_steps,
        graph=scenario.comms.graph, range_m=scenario.comms.range_m, drop_rate=scenario.comms.drop_rate,
        boundary_on=on, reference=ref, seed=sd, agent_radius=scenario.agents.agent_radius,
        nominal_starts=start,
    )


def eps_for(setup: SimSetup) -> float:
    """[14] by the scenario's rule (companion.scenario.convergence_radius_m), on the setup's
    unperturbed starts (a setup built by hand without them: its first trial's)."""
    starts = setup.starts[0] if setup.nominal_starts is None else setup.nominal_starts
    return convergence_radius_m(setup.params.alpha, setup.params.beta, setup.graph,
                                setup.range_m, starts)


def simulate(scenario, *, trials: int | None = None, seed: int | None = None,
             algorithm: int | None = None, progress: Callable[[int, int], None] | None = None,
             engine: str = "batched", setup: SimSetup | None = None) -> SimResult:
    """Run a scenario's Monte Carlo trials (``companion.scenario.Scenario``). trials / seed /
    algorithm override the file's. engine: "batched" (all trials at once) or "per_agent" (every
    agent of every trial through its own ``AgentController``, as flight does; slow, for checks).
    progress(done_steps, total_steps) is called now and then. ``setup`` replaces the draw."""
    if setup is None:
        setup = setup_from_scenario(scenario, trials=trials, seed=seed, algorithm=algorithm)
    return run(setup, scenario=scenario, progress=progress, engine=engine)


def run(setup: SimSetup, *, scenario=None, progress=None, engine: str = "batched",
        observer: Callable | None = None) -> SimResult:
    """Run a prepared setup (see ``simulate``). observer(k, t, pos (2, N, T), out) is called
    after every control step of the batched engine (out: ``StepResult``), for diagnostics."""
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
    t0 = time.perf_counter()
    p = setup.params
    T, N = setup.trials, setup.n
    M = setup.obstacles.shape[1]
    b = (N, T)
    dt, steps = setup.dt, setup.steps
    rng = np.random.default_rng([setup.seed, 7])
    law = Law(p)
    state = LawState.initial(p, b, dt) if engine == "batched" else None
    ctrls = None
    if engine == "per_agent":
        ctrls = [[AgentController(p, setup.offsets, i, dt) for i in range(N)] for _ in range(T)]
    compensated = p.compensation.enabled
    rows = 7 if compensated else 3
    comms = Comms(N, T, graph=setup.graph, range_m=setup.range_m, drop_rate=setup.drop_rate,
                  ttl_s=setup.ttl_s, rng=rng, rows=rows)
    dyn = Dynamics(dt, (2, N, T), setup.lag_s, setup.delay_s, sensing_delay_s=setup.sensing_delay_s,
                   jitter_s=setup.jitter_s, rng=np.random.default_rng([setup.seed, 11]))
    in_transit_s = setup.neighbour_delay_steps * dt  # how old a message is when delivered [s]
    pos = np.ascontiguousarray(np.transpose(setup.starts, (2, 1, 0)))  # (2, N, T)
    target = np.ascontiguousarray(setup.targets.T)[:, None, :]  # (2, 1, T)
    obs = np.ascontiguousarray(np.transpose(setup.obstacles, (2, 1, 0)))[:, :, None, :]  # (2, M, 1, T)
    radii = (setup.obstacle_radii + setup.agent_radius)[:, None, None]
    on = True if setup.boundary_on is None else setup.boundary_on[:, None]
    mode = np.zeros((M, N, T), np.int8)
    frame = np.zeros((2, M, N, T))
    frame[0] = 1.0
    box_frames = np.zeros((2, M, N, T))
    box_frames[0] = 1.0
    box_seen = np.zeros((M, N, T), bool)
    noise = setup.signal.noise_std

    def measure(x):
        J = setup.signal.value_xy(x, target)
        if noise > 0:
            J = J + noise * rng.standard_normal(J.shape)
        return J

    # Messages (x, y, shared value, predicted x, y, commanded vx, vy) per sender. The first ones:
    # where everyone starts, with its raw signal, at rest.
    msg = np.zeros((rows, N, T))
    msg[:2] = pos
    msg[2] = measure(pos)
    if compensated:
        msg[3:5] = pos
    sent = [msg] * setup.neighbour_delay_steps  # messages on their way, oldest first
    last_barrier = np.zeros((N, T))
    every = setup.record_every or max(1, math.ceil(T * (steps + 1) * N / RECORD_BUDGET))
    rec_idx = list(range(0, steps + 1, every))
    if rec_idx[-1] != steps:
        rec_idx.append(steps)
    rec = np.empty((len(rec_idx), 2, N, T))
    r_i = 0
    min_obs2 = np.full(T, np.inf)
    collided = np.zeros(T, bool)
    keepout = np.zeros(T, bool)
    pair_i, pair_j = np.triu_indices(N, 1)
    min_sep2 = np.full(T, np.inf)
    report_every = max(1, steps // 100)
    for k in range(steps + 1):
        t = k * dt
        # metrics of the current positions (every step, so no brief collision is missed)
        if M:
            rel = pos[:, None] - obs  # (2, M, N, T)
            d2 = rel[0] * rel[0] + rel[1] * rel[1]
            np.minimum(min_obs2, d2.reshape(-1, T).min(axis=0), out=min_obs2)
            collided |= (d2 < radii * radii).reshape(-1, T).any(axis=0)
        if N > 1:
            dx = pos[0][pair_i] - pos[0][pair_j]
            dy = pos[1][pair_i] - pos[1][pair_j]
            np.minimum(min_sep2, (dx * dx + dy * dy).min(axis=0), out=min_sep2)
        if r_i < len(rec_idx) and rec_idx[r_i] == k:
            rec[r_i] = pos
            r_i += 1
        if k == steps:
            break
        seen, v_seen = dyn.observe(pos)  # the pose the law gets, sensing_delay_s old
        J = measure(seen)
        if setup.neighbour_delay_steps == 0:
            # the thesis' idealised neighbours: this very step's positions and signals (the
            # barrier part of algorithm 1's J_q is the previous step's)
            msg = np.zeros((rows, N, T))
            msg[:2] = seen
            msg[2] = J + last_barrier if p.algorithm == 1 else J
            if compensated:
                msg[3:5] = seen
        else:
            msg = sent.pop(0)
        views, mask = comms.deliver(t, msg)
        nb_pred = nb_age = None
        if compensated:
            nb_age = comms.age(t) + in_transit_s
            nb_pred = extrapolate_neighbours(views[3:5], views[5:7], nb_age,
                                             p.compensation.neighbour_horizon_s)
        F = rotated_offsets(setup.offsets, p.omega, t).T  # (2, N)
        u_ref = None if setup.reference is None else setup.reference.velocity(t, pos)
        if M:
            rel = seen[:, None] - obs  # what the agents sense: from the pose they see
        else:
            rel = np.zeros((2, 0, N, T))
        if engine == "batched":
            out = law.step(state, seen, J, F[:, :, None], views[:3], mask, F[:, :, None, None], rel,
                           mode, frame, on, u_ref, now=t, v_meas=v_seen, nb_pred=nb_pred,
                           nb_v=None if nb_pred is None else views[5:7])
            v, shared, in_box = out.v, out.shared, out.in_box.any(axis=0) if M else np.zeros(b, bool)
            mode, frame = out.mode, out.frame
            if observer is not None:
                observer(k, t, pos, out)
        else:
            v, shared, in_box, predicted = _step_per_agent(ctrls, t, seen, J, views, mask, rel, mode,
                                                           frame, setup, u_ref, p, v_seen, nb_age)
        keepout |= in_box.any(axis=0)
        if M:
            detected = mode > 0
            box_seen |= detected
            np.copyto(box_frames, frame, where=detected[None])
        if setup.neighbour_delay_steps:
            msg = np.empty((rows, N, T))
            msg[:2] = seen
            msg[2] = shared
            if compensated:
                msg[3:5] = out.predicted if engine == "batched" else predicted
                msg[5:7] = v
            sent.append(msg)
        if p.algorithm == 1:
            last_barrier = shared - J  # J_q - J: this step's barrier part
        pos = dyn.step(pos, v)
        if progress is not None and (k % report_every == 0):
            progress(k, steps)
    if progress is not None:
        progress(steps, steps)
    times = np.asarray(rec_idx, dtype=float) * dt
    positions = np.ascontiguousarray(np.transpose(rec, (3, 0, 2, 1)))  # (T, R, N, 2)
    eps = eps_for(setup)
    metrics = []
    agents_judged = None if setup.boundary_on is None else np.flatnonzero(setup.boundary_on)
    for i in range(T):
        metrics.append(evaluate_trajectory(
            scenario, times, positions[i], target=setup.targets[i], obstacles=setup.obstacles[i],
            obstacle_radii=setup.obstacle_radii, eps_m=eps, in_box=bool(keepout[i]),
            min_obstacle_distance=float(np.sqrt(min_obs2[i])) if M else None,
            min_agent_separation=float(np.sqrt(min_sep2[i])) if N > 1 else None,
            agents=agents_judged))
        if M and collided[i] and not metrics[-1].collision:
            metrics[-1] = dataclasses.replace(metrics[-1], collision=True)
    result = SimResult(
        scenario=scenario, algorithm=p.algorithm, params=p, eps_m=eps, metrics=metrics, times=times,
        positions=positions, centroid=positions.mean(axis=2), targets=setup.targets,
        obstacles=setup.obstacles, obstacle_radii=setup.obstacle_radii,
        box_frames=np.transpose(box_frames, (3, 2, 1, 0)), box_seen=np.transpose(box_seen, (2, 1, 0)),
        engine=engine)
    result.summary = summarize(scenario, p.algorithm, metrics, eps)
    result.wall_time_s = time.perf_counter() - t0
    return result


def _step_per_agent(ctrls, t, pos, J, views, mask, rel, mode, frame, setup, u_ref, p, v_meas,
                    nb_age):
    """One step of every agent of every trial through its own AgentController (flight's path).
    Fills mode / frame in place (for the plots) and returns (v, shared, in_box, predicted)."""
    _, N, T = pos.shape
    M = rel.shape[1]
    views = np.broadcast_to(views, (views.shape[0], N, N, T))
    compensated = views.shape[0] > 3
    predicted = np.zeros((2, N, T))
    mask = np.broadcast_to(mask, (N, N, T))
    v = np.zeros((2, N, T))
    shared = np.zeros((N, T))
    in_box = np.zeros((N, T), bool)
    seen = sensed(rel, p.kappa) if M else np.zeros((0, N, T), bool)
    for b in range(T):
        obs_b = setup.obstacles[b]
        for i in range(N):
            slots = np.flatnonzero(mask[:, i, b] > 0)
            if compensated:
                nbo = NeighbourObs(views[:2, slots, i, b].T, views[2, slots, i, b], slots,
                                   predicted=views[3:5, slots, i, b].T, v_cmd=views[5:7, slots, i, b].T,
                                   age_s=np.broadcast_to(nb_age, (N, N, T))[slots, i, b])
            else:
                nbo = NeighbourObs(views[:2, slots, i, b].T, views[2, slots, i, b], slots)
            ids = np.flatnonzero(seen[:, i, b])
            on = True if setup.boundary_on is None else bool(setup.boundary_on[i])
            cmd = ctrls[b][i].step(t, pos[:, i, b], J[i, b], nbo, obs_b[ids], ids, on,
                                   None if u_ref is None else u_ref[:, i, b],
                                   measured_velocity=v_meas[:, i, b])
            v[:, i, b] = cmd.velocity
            if cmd.predicted is not None:
                predicted[:, i, b] = cmd.predicted
            shared[i, b] = cmd.shared_signal
            in_box[i, b] = cmd.in_keepout
            if M:
                mode[:, i, b] = 0
                for oid, (q, c, s) in ctrls[b][i].mode_table.items():
                    mode[oid, i, b] = q
                    frame[0, oid, i, b] = c
                    frame[1, oid, i, b] = s
    return v, shared, in_box, predicted
