"""Scenario files: one YAML document describing a target-locating experiment.

The simulator (``companion sim``) and the virtual swarm launcher (``companion swarm``) read the
same file. ``load_scenario(path)`` validates it strictly and returns a frozen :class:`Scenario`;
anything it cannot use raises :class:`companion.errors.ConfigError` naming the file, the dotted
key path and the problem (unknown keys come with a did-you-mean).

Units: metres, seconds, radians; positions in the world frame of the thesis (x, y horizontal).

The stable keys (DESIGN.md section 3; outside checks read them) are ``name``, ``algorithm``,
``signal``, ``obstacles``, ``agents.{count, formation, radius, start, positions}``, ``gains``,
``memory``, ``avoidance``, ``max_speed``, ``boundary``, ``sim``. Everything else is an addition
with a default. Every scalar parameter is declared once, with its default, unit, bounds and
key (:data:`SCHEMA`: the control and safety ones beside their fields in
``companion.control.params``, the rest below); :data:`DEFAULTS` lays them out as a file, with
the structured keys. ``python -m companion.scenario --defaults`` prints the defaults as YAML,
``--table`` the docs table of configs/scenarios/README.md.

Eq 14 and the success tolerance are decided here, once (:func:`convergence_radius_m`,
:func:`success_tolerance_m`), for the simulator, the launcher and the agent.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import yaml

from companion.control import params as _params
from companion.control.delay import CompensationParams
from companion.errors import ConfigError, ParamError
from companion.limits import (LIMITS, MAX_FILE_BYTES, YamlTooBig, load_yaml, read_text, short,
                              type_name)

Point = tuple[float, float]
Matrix2 = tuple[tuple[float, float], tuple[float, float]]

# ---------------------------------------------------------------------------------------------
# Names accepted for enumerated keys. The control core owns the behaviour behind each name and
# declares the names of its own parameters; the others are the simulator's.
ALGORITHMS = _params.ALGORITHMS
NORMALISATIONS = _params.NORMALISATIONS
BARRIERS = _params.BARRIERS  # Table 1, in the thesis' order
SAFETY_VERSIONS = _params.SAFETY_VERSIONS  # 0 off, 1 scale toward zero (3.2.1), 2 repulsive (3.2.2)
SIGNAL_KINDS = ("quadratic", "gaussian", "inverse_square")
FORMATIONS = ("circle", "asymmetric4", "rotating_circle", "list")
COMM_GRAPHS = ("all_to_all", "range")
PERTURB_TARGETS = ("agents", "target", "obstacles")
REFERENCE_KINDS = ("ellipse",)

REQUIRED = object()  # marks a key without a default

# ---------------------------------------------------------------------------------------------
# THE schema: every scalar parameter a scenario sets, declared once with its default, unit,
# bounds and key. The control and safety parameters are declared beside their fields in
# companion.control.params; the rest (the swarm, the signal, dynamics, comms, compensation,
# the run and its success) here. The loader checks each value against its declaration, the
# defaults below and ``--defaults`` are read from it, and so is the docs table (``--table``).


def _own(key: str, default: Any, kind: str | None = None, **declaration: Any) -> _params.Param:
    if kind is None:
        kind = ("boolean" if isinstance(default, bool) else
                "integer" if isinstance(default, int) and default is not REQUIRED else
                "choice" if "choices" in declaration else "number")
    return _params.Param(key, kind, default, **declaration)


def _compensation_default(name: str) -> Any:
    """CompensationParams' own default: the predictor's defaults are written once, there."""
    return next(f.default for f in dataclasses.fields(CompensationParams) if f.name == name)


_SCENARIO_PARAMS = (
    _own("signal.kind", "quadratic", choices=SIGNAL_KINDS,
         doc="[4] J = -(r-r*)^T P (r-r*); gaussian / inverse_square for robustness"),
    _own("signal.amplitude", 1.0, gt=0.0, limit="signal", doc="peak value (gaussian, inverse_square)"),
    _own("signal.width_m", 1.0, unit="m", gt=0.0, limit="length_m",
         doc="gaussian sigma / inverse-square softening length"),
    _own("signal.noise_std", 0.0, min=0.0, limit="signal",
         doc="additive measurement noise, standard deviation (thesis: none)"),
    _own("obstacle_radius", 0.1, unit="m", min=0.0, limit="length_m",
         doc="default physical radius of a point obstacle (collision metric)"),
    _own("agents.count", REQUIRED, "integer", unit="agents", min=1, limit="agents",
         doc="N, the number of agents"),
    _own("agents.formation", "circle", choices=FORMATIONS,
         doc="circle [15], asymmetric4 [16], rotating_circle [24], list (agents.offsets)"),
    _own("agents.radius", 0.5, unit="m", min=0.0, limit="length_m", doc="A0 of [15]/[16]"),
    _own("agents.agent_radius", 0.1, unit="m", min=0.0, limit="length_m",
         doc="physical radius of a drone (collision metric)"),
    _own("gains.formation_switching", _params.ControlParams.formation_switching == "hard",
         doc="2.3.2: formation gain 0 while the agent avoids"),
    _own("dynamics.lag_s", 0.0, unit="s", min=0.0, max=10.0,
         doc="first-order velocity lag time constant"),
    _own("dynamics.delay_s", 0.0, unit="s", min=0.0, max=10.0,
         doc="transport delay of the command"),
    _own("dynamics.sensing_delay_s", 0.0, unit="s", min=0.0, max=10.0,
         doc="age of the pose the law sees (mocap, radio, telemetry)"),
    _own("dynamics.jitter_s", 0.0, unit="s", min=0.0, max=10.0,
         doc="each step both delays grow by a uniform draw of whole steps in [0, jitter_s]"),
    _own("comms.graph", "all_to_all", choices=COMM_GRAPHS, doc="range needs comms.range_m"),
    _own("comms.range_m", None, "number", unit="m", gt=0.0, limit="length_m", optional=True,
         doc="communication range of graph: range"),
    _own("comms.drop_rate", 0.0, min=0.0, lt=1.0,
         doc="probability a neighbour's message is lost per step"),
    _own("comms.delay_steps", 1, unit="steps", min=0, max=100,
         doc="steps a neighbour's message takes: 1 (a distributed loop hears the previous "
             "tick) or 0 (the thesis' idealised same-tick neighbours of chapter 2)"),
    _own("compensation.enabled", _compensation_default("enabled"),
         doc="predictor feedback (companion.control.delay); false: the thesis' law as printed"),
    _own("compensation.prior_delay_s", _compensation_default("prior_delay_s"), unit="s",
         min=0.0, max=10.0, doc="dead time assumed until it is measured, <= max_delay_s"),
    _own("compensation.prior_lag_s", _compensation_default("prior_lag_s"), unit="s", min=0.0,
         max=10.0, doc="velocity lag assumed until it is measured"),
    _own("compensation.max_delay_s", _compensation_default("max_delay_s"), unit="s", gt=0.0,
         max=10.0, doc="the largest dead time considered"),
    _own("compensation.estimate", _compensation_default("estimate"),
         doc="measure the dead time online from commanded vs measured velocity"),
    _own("compensation.neighbour_horizon_s", _compensation_default("neighbour_horizon_s"),
         unit="s", min=0.0, max=10.0, doc="longest extrapolation of a neighbour's position"),
    _own("compensation.braking_decel", _compensation_default("braking_decel"), unit="m/s^2",
         gt=0.0, limit="accel_mps2", doc="deceleration the airframe brakes with"),
    _own("compensation.model_error_s", _compensation_default("model_error_s"), unit="s",
         min=0.0, max=10.0, doc="how far off the predicted horizon is assumed until measured"),
    _own("sim.dt", 0.02, unit="s", gt=0.0, doc="time step, <= sim.duration"),
    _own("sim.duration", 60.0, unit="s", gt=0.0,
         doc=f"length of a trial; sim.duration / sim.dt <= {LIMITS['steps'].value:g} steps"),
    _own("sim.trials", 20, unit="trials", min=1, limit="trials", doc="Monte Carlo trials"),
    _own("sim.perturbation", 0.1, unit="m", min=0.0, limit="length_m",
         doc="half-width of the uniform perturbation of 2.5/3.6"),
    _own("sim.seed", 1, min=0, doc="seed of the perturbations and the noise"),
    _own("success.tolerance_m", None, "number", unit="m", gt=0.0, limit="length_m",
         optional=True, doc="centroid-to-target tolerance; null: eps of [14]"),
    _own("success.rest_speed", 0.05, unit="m/s", gt=0.0, limit="speed_mps",
         doc="at rest: every agent slower than this over the last second"),
)


def _core_params() -> list[tuple[type, str, _params.Param]]:
    """(class, field, declaration) of every control and safety field a scenario sets."""
    return [(cls, name, p) for cls in (_params.ControlParams, _params.SafetyParams)
            for name, p in _params.declared(cls).items() if p.key is not None]


def _schema() -> dict[str, _params.Param]:
    out: dict[str, _params.Param] = {}
    for p in [p for _, _, p in _core_params()] + list(_SCENARIO_PARAMS):
        if p.key in out:
            raise RuntimeError(f"scenario key {p.key} is declared twice")
        out[p.key] = p
    return out


SCHEMA: dict[str, _params.Param] = _schema()
_CORE_FIELD_KEYS = {(cls, name): p.key for cls, name, p in _core_params()}


def _d(key: str) -> Any:
    """The declared default of a key (the one place it is written)."""
    return SCHEMA[key].default


def _section(prefix: str) -> dict[str, Any]:
    """Every declared key directly under ``prefix``, with its default, in declaration order:
    a section whose keys are all declared needs no list of its own."""
    return {k[len(prefix) + 1:]: p.default for k, p in SCHEMA.items()
            if k.startswith(prefix + ".") and "." not in k[len(prefix) + 1:]}


# The layout of a scenario file, with every default. A key that is absent takes the value here;
# the scalar ones are read from SCHEMA, the structured ones (points, lists, sections that may be
# null) are written here.
DEFAULTS: dict[str, Any] = {
    "name": REQUIRED,  # short identifier, used in reports
    "figure": None,  # which thesis figure the scenario stands for (free text)
    "description": "",
    "algorithm": _d("algorithm"),
    "signal": {
        "kind": _d("signal.kind"),
        "target": REQUIRED,  # r* [m, world]
        "P": [[1.0, 0.0], [0.0, 1.0]],  # symmetric positive definite (quadratic only)
        "amplitude": _d("signal.amplitude"),
        "width_m": _d("signal.width_m"),
        "noise_std": _d("signal.noise_std"),
    },
    "obstacles": [],  # [[x, y], ...] or [{at: [x, y], radius: r}, ...]
    "obstacle_radius": _d("obstacle_radius"),
    "agents": {
        "count": REQUIRED,
        "formation": _d("agents.formation"),
        "radius": _d("agents.radius"),
        "start": None,  # formation centroid at t=0 [m]; or `positions`, or `start_groups`
        "positions": None,  # one [x, y] per agent
        "start_groups": None,  # [{agents: [0, 1, 2], at: [x, y]}, ...]: sub-swarms (test 5)
        "offsets": None,  # formation: list -> one [x, y] per agent (relative positions F)
        "agent_radius": _d("agents.agent_radius"),
        "omega": _d("agents.omega"),
        "center": _d("agents.center"),
        "center_gain": _d("agents.center_gain"),
    },
    "gains": _section("gains"),
    "memory": _d("memory"),
    "min_sample_spacing": _d("min_sample_spacing"),
    "normalisation": _section("normalisation"),
    "avoidance": _section("avoidance"),
    "max_speed": _d("max_speed"),
    "boundary": None,  # {x: [lo, hi], y: [lo, hi]} room [m] (Table 5/6), or null
    "safety": {
        "version": _d("safety.version"),
        "boundary": {
            "radius_of_effect": _d("safety.boundary.radius_of_effect"),
            "gain": _d("safety.boundary.gain"),
            "safety_radius": _d("safety.boundary.safety_radius"),
            "agents": None,  # indices that apply boundary avoidance; None = all
        },
        "noncollision": _section("safety.noncollision"),
    },
    "dynamics": _section("dynamics"),
    "comms": _section("comms"),
    "compensation": _section("compensation"),
    "reference": None,  # {kind: ellipse, ...}: follow a path instead of the gradient (3.2.1.3)
    "sim": {
        "dt": _d("sim.dt"),
        "duration": _d("sim.duration"),
        "trials": _d("sim.trials"),
        "perturbation": _d("sim.perturbation"),
        "perturb": ["agents", "target", "obstacles"],  # what the perturbation moves
        "seed": _d("sim.seed"),
    },
    "success": _section("success"),
}

REFERENCE_DEFAULTS: dict[str, Any] = {
    "kind": "ellipse",
    "center": [0.0, 0.0],  # [m]
    "semi_axes": REQUIRED,  # [a_x, a_y] [m]
    "period_s": 20.0,  # one lap [s]
    "gain": 1.0,  # position-tracking gain [1/s] (feed-forward velocity + gain * error)
}


# ---------------------------------------------------------------------------------------------
# Eq 14 and the success tolerance, one rule for the simulator, the launcher and the agent.

#: the tolerance [m] when the scenario gives none and eps of [14] is undefined (one agent, or a
#: graph that is not connected); the loader warns when a file falls back to it
FALLBACK_TOLERANCE_M = 0.5


def convergence_radius_m(alpha: float, beta: float, graph: str, range_m: float | None,
                         starts) -> float:
    """[14] eps = 2 alpha sqrt(N) gbar / (beta lambda_2) [m], with gbar = 1 (the law follows the
    normalised gradient) and lambda_2 of the communication graph's Laplacian: all-to-all, or
    the range graph among ``starts`` (N, 2), the unperturbed start positions. Eq 14 is a
    property of the swarm as designed (its gains and its graph), not of one trial's random
    perturbation, and the unperturbed starts are what flies. Infinite when the graph is not
    connected (lambda_2 = 0) or beta is 0."""
    from companion.control.graph import (algebraic_connectivity, all_to_all,
                                         convergence_radius, range_graph)

    p = np.asarray(starts, dtype=float).reshape(-1, 2)
    adj = all_to_all(len(p)) if graph == "all_to_all" else range_graph(p, range_m)
    return float(convergence_radius(alpha, beta, len(p), algebraic_connectivity(adj), 1.0))


def success_tolerance_m(tolerance_m: float | None, eps_m: float | None) -> float:
    """The centroid-to-target tolerance that judges "located": success.tolerance_m when the
    file gives it, else eps of [14], else (eps undefined) FALLBACK_TOLERANCE_M."""
    if tolerance_m is not None:
        return float(tolerance_m)
    if eps_m is not None and math.isfinite(eps_m):
        return float(eps_m)
    return FALLBACK_TOLERANCE_M


# ---------------------------------------------------------------------------------------------
# The scenario, as typed frozen dataclasses.


@dataclass(frozen=True)
class SignalSpec:
    """The target's signal. ``target`` is r* [m, world]; ``P`` the matrix of [4]."""

    kind: str
    target: Point
    P: Matrix2
    amplitude: float
    width_m: float
    noise_std: float


@dataclass(frozen=True)
class ObstacleSpec:
    """A point obstacle at ``at`` [m, world] with physical radius ``radius`` [m]."""

    at: Point
    radius: float = 0.1


@dataclass(frozen=True)
class StartGroup:
    """A sub-swarm starting around ``at``: its agents keep their slot offsets (test 5)."""

    agents: tuple[int, ...]
    at: Point


@dataclass(frozen=True)
class AgentsSpec:
    count: int
    formation: str
    radius: float  # A0 [m]
    start: Point | None
    positions: tuple[Point, ...] | None
    start_groups: tuple[StartGroup, ...] | None
    offsets: tuple[Point, ...] | None
    agent_radius: float
    omega: float  # [rad/s]
    center: Point | None
    center_gain: float


@dataclass(frozen=True)
class GainsSpec:
    alpha: float
    beta: float
    formation_switching: bool


@dataclass(frozen=True)
class NormalisationSpec:
    strategy: str
    threshold: float


@dataclass(frozen=True)
class AvoidanceSpec:
    kappa: float  # [m]
    h: float  # [m]
    rho: float  # [m^2]
    mu: float
    barrier: str
    signal_scaling: bool


@dataclass(frozen=True)
class BoundarySpec:
    """The room: x in [x[0], x[1]], y in [y[0], y[1]] [m, world]."""

    x: tuple[float, float]
    y: tuple[float, float]

    def contains(self, p: Iterable[float], margin: float = 0.0) -> bool:
        px, py = p
        return (
            self.x[0] + margin <= px <= self.x[1] - margin
            and self.y[0] + margin <= py <= self.y[1] - margin
        )


@dataclass(frozen=True)
class BoundarySafetySpec:
    radius_of_effect: tuple[float, float]  # (x, y) [m]
    gain: float
    safety_radius: float  # [m]
    agents: tuple[int, ...] | None  # None = every agent


@dataclass(frozen=True)
class NonCollisionSpec:
    danger_zone: float  # [m]
    safety_radius: float  # [m]
    gain: float


@dataclass(frozen=True)
class SafetySpec:
    version: int
    boundary: BoundarySafetySpec
    noncollision: NonCollisionSpec


@dataclass(frozen=True)
class DynamicsSpec:
    lag_s: float
    delay_s: float
    sensing_delay_s: float = 0.0
    jitter_s: float = 0.0


@dataclass(frozen=True)
class CommsSpec:
    graph: str
    range_m: float | None
    drop_rate: float
    delay_steps: int = 1


@dataclass(frozen=True)
class CompensationSpec:
    enabled: bool
    prior_delay_s: float
    prior_lag_s: float
    max_delay_s: float
    estimate: bool
    neighbour_horizon_s: float
    braking_decel: float
    model_error_s: float


@dataclass(frozen=True)
class ReferenceSpec:
    """A path to follow instead of the gradient (the boundary-avoidance ellipse of 3.2.1.3)."""

    kind: str
    center: Point
    semi_axes: Point
    period_s: float
    gain: float


@dataclass(frozen=True)
class SimSpec:
    dt: float
    duration: float
    trials: int
    perturbation: float
    perturb: tuple[str, ...]
    seed: int


@dataclass(frozen=True)
class SuccessSpec:
    tolerance_m: float | None
    rest_speed: float


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. Build with :func:`load_scenario` or :func:`parse_scenario`."""

    name: str
    path: str
    figure: str | None
    description: str
    algorithm: int
    signal: SignalSpec
    obstacles: tuple[ObstacleSpec, ...]
    agents: AgentsSpec
    gains: GainsSpec
    memory: int
    min_sample_spacing: float
    normalisation: NormalisationSpec
    avoidance: AvoidanceSpec
    max_speed: float
    boundary: BoundarySpec | None
    safety: SafetySpec
    dynamics: DynamicsSpec
    comms: CommsSpec
    compensation: CompensationSpec
    reference: ReferenceSpec | None
    sim: SimSpec
    success: SuccessSpec
    raw: dict = field(default_factory=dict, repr=False, compare=False)
    # what this swarm cannot do although the file is valid ("FILE: KEY: what"), for the user
    warnings: tuple[str, ...] = field(default=(), compare=False)

    # -- derived ------------------------------------------------------------------------------
    @property
    def target(self) -> Point:
        return self.signal.target

    def formation_offsets(self):
        """Formation offsets F, one row per agent, shape (N, 2) [m, world], at t = 0."""
        import numpy as np

        if self.agents.formation == "list":
            return np.asarray(self.agents.offsets, dtype=float)
        from companion.control.formation import formation_offsets

        return np.asarray(
            formation_offsets(self.agents.formation, self.agents.count, self.agents.radius),
            dtype=float,
        )

    def start_positions(self):
        """Unperturbed start positions, shape (N, 2) [m, world].

        ``positions`` as given; else ``start`` is the formation centroid and each agent sits at
        its offset from it; else each start group keeps its members' offsets around ``at``.
        """
        import numpy as np

        a = self.agents
        if a.positions is not None:
            return np.asarray(a.positions, dtype=float)
        offsets = self.formation_offsets()
        if a.start_groups is not None:
            out = np.zeros((a.count, 2))
            for g in a.start_groups:
                idx = list(g.agents)
                out[idx] = np.asarray(g.at) + offsets[idx] - offsets[idx].mean(axis=0)
            return out
        return np.asarray(a.start, dtype=float) + offsets - offsets.mean(axis=0)

    def obstacle_positions(self):
        """Obstacle points, shape (M, 2) [m, world]."""
        import numpy as np

        return np.asarray([o.at for o in self.obstacles], dtype=float).reshape(-1, 2)

    def eps_m(self) -> float:
        """[14] for this scenario (:func:`convergence_radius_m`): its gains, its graph among
        its unperturbed start positions [m]."""
        return convergence_radius_m(self.gains.alpha, self.gains.beta, self.comms.graph,
                                    self.comms.range_m, self.start_positions())

    def success_tolerance(self) -> float:
        """The tolerance [m] that judges "located" (:func:`success_tolerance_m`)."""
        return success_tolerance_m(self.success.tolerance_m, self.eps_m())

    def control_params(self, algorithm: int | None = None, *, agent: int | None = None):
        """The control core's :class:`companion.control.ControlParams` for this scenario.

        ``algorithm`` overrides the file's (1 or 2). ``agent``: the agent index, which matters
        only when ``safety.boundary.agents`` exempts some agents from boundary avoidance.
        Raises :class:`ConfigError` if the control core refuses a combination.
        """
        a = self.algorithm if algorithm is None else algorithm
        return _build_control_params(self, a, agent)

    def delay_margins(self, period_s: float | None = None, lag_s: float | None = None):
        """The delay margins of this scenario's gains on its graph
        (:func:`companion.control.margins.delay_margins`): the formation loop on the graph at
        the start, the gradient loop with the normalisation in use at the target. period_s: the
        control period [s] (default sim.dt); lag_s: the airframe's velocity lag [s] (default
        dynamics.lag_s)."""
        from companion.control.graph import all_to_all, range_graph
        from companion.control.margins import delay_margins

        n = self.agents.count
        adj = (all_to_all(n) if self.comms.graph == "all_to_all"
               else range_graph(np.asarray(self.start_positions(), dtype=float), self.comms.range_m))
        return delay_margins(self.control_params(), adj, self.signal_curvature(),
                             self.sim.dt if period_s is None else period_s,
                             self.dynamics.lag_s if lag_s is None else lag_s)

    def signal_curvature(self) -> float:
        """lambda_max of -Hessian(J) at the target: how steep the gradient grows away from it
        (2 lambda_max(P) for [4]; by central differences for the other fields)."""
        sig = self.signal
        if sig.kind == "quadratic":
            P = np.asarray(sig.P, dtype=float)
            return float(2.0 * np.max(np.linalg.eigvalsh(0.5 * (P + P.T))))
        from companion.sim.world import Signal

        f = Signal.from_spec(sig)
        h = 1e-3 * sig.width_m
        c = np.asarray(sig.target, dtype=float)
        e = np.eye(2) * h
        J = lambda p: float(f.value(np.asarray(p).reshape(1, 2))[0])  # noqa: E731
        H = np.empty((2, 2))
        for i in range(2):
            for j in range(2):
                H[i, j] = (J(c + e[i] + e[j]) - J(c + e[i] - e[j]) - J(c - e[i] + e[j])
                           + J(c - e[i] - e[j])) / (4.0 * h * h)
        return float(np.max(np.linalg.eigvalsh(-0.5 * (H + H.T))))

    def agent_control_params(self, algorithm: int | None = None) -> tuple:
        """One ControlParams per agent (index order)."""
        return tuple(self.control_params(algorithm, agent=i) for i in range(self.agents.count))

    def with_algorithm(self, algorithm: int) -> "Scenario":
        """The same scenario run with another algorithm (1 or 2)."""
        import dataclasses

        if algorithm not in ALGORITHMS:
            raise ConfigError(self.path, "algorithm", f"must be 1 or 2, got {algorithm!r}")
        return dataclasses.replace(self, algorithm=algorithm)


# ---------------------------------------------------------------------------------------------
# Loading and validation.


def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Read and validate a scenario file. Raises :class:`ConfigError` on anything unusable."""
    file = os.fspath(path)
    try:
        text = read_text(file)
    except FileNotFoundError:
        raise ConfigError(file, "<root>", "file not found") from None
    except IsADirectoryError:
        raise ConfigError(file, "<root>", "is a directory, expected a .yaml file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(file, "<root>", f"cannot read: {exc}") from None
    except ValueError as exc:  # over the size limit
        raise ConfigError(file, "<root>", str(exc)) from None
    return parse_scenario(text, file)


def steps_problem(duration: float, dt: float) -> str | None:
    """Why ``duration`` / ``dt`` steps per trial are too many (None: they are not)."""
    steps = duration / dt
    lim = LIMITS["steps"]
    if steps > lim.value:
        return (f"{duration:g} s at dt {dt:g} s is {steps:.3g} steps, more than {lim.text()}")
    return None


def parse_scenario(text: str, file: str = "<string>") -> Scenario:
    """Validate scenario YAML text; ``file`` is only used in error messages and ``sc.path``."""
    if len(text) > MAX_FILE_BYTES:  # the file limit, for text handed in directly
        raise ConfigError(file, "<root>", "text larger than a hand-written scenario can be")
    try:
        doc = load_yaml(text)
    except YamlTooBig as exc:
        raise ConfigError(file, "<root>", f"not usable YAML: {exc}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(file, "<root>", f"not valid YAML: {where}{problem}") from None
    if not isinstance(doc, dict):
        raise ConfigError(
            file, "<root>", f"expected a mapping of keys, got {type_name(doc)}"
        )
    return _Parser(file).scenario(doc)


class _Parser:
    """Walks the document with the dotted key path of every value, for error messages."""

    def __init__(self, file: str) -> None:
        self.file = file

    def fail(self, key: str, problem: str) -> ConfigError:
        return ConfigError(self.file, key, problem)

    # -- mappings -----------------------------------------------------------------------------
    def mapping(self, value: Any, key: str, defaults: dict[str, Any]) -> dict[str, Any]:
        """Merge ``value`` over ``defaults``; unknown keys and missing required ones fail."""
        if value is None:
            value = {}
        if not isinstance(value, dict):
            raise self.fail(key, f"expected a mapping, got {type_name(value)}")
        for k in value:
            if not isinstance(k, str):  # a list or a mapping as a key: named, never str()-ed
                raise self.fail(key, f"keys must be names, got {short(k)}")
            if k not in defaults:
                raise self.fail(_join(key, k), "unknown key" + _did_you_mean(k, defaults))
        out = {}
        for k, default in defaults.items():
            if k in value:
                out[k] = value[k]
            elif default is REQUIRED:
                raise self.fail(_join(key, k), "required key is missing")
            else:
                out[k] = default
        return out

    # -- scalars ------------------------------------------------------------------------------
    def declared(self, section: dict[str, Any], key: str, *, name: str | None = None) -> Any:
        """The value of ``key`` (its last part looked up in ``section``) checked against its
        declaration in SCHEMA; ``name``: the key to report when it is a part of ``key``."""
        return self.check(SCHEMA[key], section[key.rsplit(".", 1)[-1]], name or key)

    def check(self, p: _params.Param, v: Any, key: str) -> Any:
        try:
            return p.check(v, key)
        except ParamError as exc:
            raise self.fail(key, exc.problem) from None

    def number(self, v: Any, key: str, *, optional: bool = False, **bounds: Any) -> float | None:
        """A number with the bounds of a structured value (a coordinate, an index, a size)."""
        return self.check(_params.Param(key, "number", None, optional=optional, **bounds), v, key)

    def integer(self, v: Any, key: str, **bounds: Any) -> int:
        return self.check(_params.Param(key, "integer", 0, **bounds), v, key)

    def string(self, v: Any, key: str) -> str:
        if not isinstance(v, str) or not v.strip():
            raise self.fail(key, f"expected a non-empty string, got {type_name(v)} {short(v)}")
        if len(v) > LIMITS["text_chars"].value:
            raise self.fail(key, f"{len(v)} characters, more than {LIMITS['text_chars'].text()}")
        return v

    def choice(self, v: Any, key: str, names: Iterable[Any]) -> Any:
        names = tuple(names)
        return self.check(_params.Param(key, "choice", names[0], choices=names), v, key)

    def point(self, v: Any, key: str) -> Point:
        if not isinstance(v, (list, tuple)) or len(v) != 2:
            got = f"{len(v)} numbers" if isinstance(v, (list, tuple)) else type_name(v)
            raise self.fail(key, f"expected a point [x, y], got {got}")
        return (self.number(v[0], f"{key}[0]", limit="length_m"),
                self.number(v[1], f"{key}[1]", limit="length_m"))

    def points(self, v: Any, key: str, rows: int, what: str) -> tuple[Point, ...]:
        if not isinstance(v, (list, tuple)):
            raise self.fail(key, f"expected a list of [x, y] rows, got {type_name(v)}")
        if len(v) != rows:
            raise self.fail(key, f"has {len(v)} rows, expected {rows} ({what})")
        return tuple(self.point_row(r, f"{key}[{i}]") for i, r in enumerate(v))

    def point_row(self, v: Any, key: str) -> Point:
        if not isinstance(v, (list, tuple)):
            raise self.fail(key, f"expected a row [x, y], got {type_name(v)}")
        if len(v) != 2:
            raise self.fail(key, f"has {len(v)} columns, expected 2 ([x, y])")
        return self.point(v, key)

    def interval(self, v: Any, key: str) -> tuple[float, float]:
        if not isinstance(v, (list, tuple)) or len(v) != 2:
            raise self.fail(key, "expected an interval [lo, hi]")
        lo = self.number(v[0], f"{key}[0]", limit="length_m")
        hi = self.number(v[1], f"{key}[1]", limit="length_m")
        if lo >= hi:
            raise self.fail(key, f"lo must be < hi, got [{v[0]}, {v[1]}]")
        return (lo, hi)

    # -- sections -----------------------------------------------------------------------------
    def scenario(self, doc: dict) -> Scenario:
        d = self.mapping(doc, "", DEFAULTS)
        name = self.string(d["name"], "name")
        figure = None if d["figure"] is None else self.string(d["figure"], "figure")
        # checked, never stringified: str() of an arbitrary YAML value can be arbitrarily large
        description = "" if d["description"] is None else d["description"]
        if not isinstance(description, str):
            raise self.fail("description", f"expected a string, got {type_name(description)}")
        if len(description) > LIMITS["text_chars"].value:
            raise self.fail("description", f"{len(description)} characters, more than "
                                           f"{LIMITS['text_chars'].text()}")
        algorithm = self.declared(d, "algorithm")
        signal = self.signal(d["signal"])
        obstacle_radius = self.declared(d, "obstacle_radius")
        obstacles = self.obstacles(d["obstacles"], obstacle_radius)
        agents = self.agents(d["agents"])
        gains = self.gains(d["gains"])
        memory = self.declared(d, "memory")
        spacing = self.declared(d, "min_sample_spacing")
        norm = self.normalisation(d["normalisation"])
        avoidance = self.avoidance(d["avoidance"])
        max_speed = self.declared(d, "max_speed")
        boundary = self.boundary(d["boundary"])
        safety = self.safety(d["safety"], agents.count)
        dynamics = self.dynamics(d["dynamics"])
        comms = self.comms(d["comms"])
        compensation = self.compensation(d["compensation"])
        reference = self.reference(d["reference"])
        sim = self.sim(d["sim"])
        success = self.success(d["success"])
        sc = Scenario(
            name=name, path=self.file, figure=figure, description=description,
            algorithm=algorithm, signal=signal, obstacles=obstacles, agents=agents, gains=gains,
            memory=memory, min_sample_spacing=spacing, normalisation=norm, avoidance=avoidance,
            max_speed=max_speed, boundary=boundary, safety=safety, dynamics=dynamics,
            comms=comms, compensation=compensation, reference=reference, sim=sim, success=success, raw=doc,
        )
        self.cross_checks(sc)
        sc.control_params()  # the core's own checks across parameters, at load
        return dataclasses.replace(sc, warnings=tuple(f"{self.file}: {k}: {w}"
                                                      for k, w in self.degenerate(sc)))

    def degenerate(self, sc: Scenario) -> list[tuple[str, str]]:
        """(key, what the swarm cannot do) for swarms too small or too flat for the least
        squares gradient of 2.2.1: it needs two independent directions among the agent's own
        samples and its neighbours' positions."""
        n = sc.agents.count
        out = []
        if n == 1:
            out.append(("agents.count", "one agent: no neighbours, its gradient estimate has only "
                                        "its own samples and it starts at rest with one, so the "
                                        "gradient is never valid and it holds its place"))
            if sc.success.tolerance_m is None:
                out.append(("success.tolerance_m",
                            f"not given, and eps of [14] needs a connected graph of two or more "
                            f"agents: located is judged within {FALLBACK_TOLERANCE_M:g} m"))
        elif n == 2:
            more = ("with memory 0 the gradient is never valid and they hold their place"
                    if sc.memory == 0 else
                    "until their own past samples (memory) add a direction, so some trials "
                    "may never move")
            out.append(("agents.count", "two agents: their positions span a single line, the "
                                        f"least-squares gradient has rank 1 {more}"))
        else:
            starts = np.asarray(sc.start_positions(), dtype=float)
            centred = starts - starts.mean(axis=0)
            sv = np.linalg.svd(centred, compute_uv=False)
            if sv[-1] <= 1e-9 * max(float(sv[0]), 1e-12):
                key = ("agents.positions" if sc.agents.positions is not None else
                       "agents.start_groups" if sc.agents.start_groups is not None else
                       "agents.offsets" if sc.agents.formation == "list" else "agents.formation")
                out.append((key, f"the {n} agents start on one line: the least-squares gradient "
                                 "sees only the direction along it until their own samples "
                                 "(memory) leave it, so trials may never move"))
        return out

    def signal(self, v: Any) -> SignalSpec:
        d = self.mapping(v, "signal", DEFAULTS["signal"])
        kind = self.declared(d, "signal.kind")
        target = self.point(d["target"], "signal.target")
        P = self.matrix2(d["P"], "signal.P")
        if kind == "quadratic":
            if abs(P[0][1] - P[1][0]) > 1e-12:
                raise self.fail("signal.P", "must be symmetric")
            det = P[0][0] * P[1][1] - P[0][1] * P[1][0]
            if P[0][0] <= 0 or det <= 0:
                raise self.fail(
                    "signal.P", "must be positive definite (else J has no single maximum)"
                )
        return SignalSpec(
            kind=kind, target=target, P=P,
            amplitude=self.declared(d, "signal.amplitude"),
            width_m=self.declared(d, "signal.width_m"),
            noise_std=self.declared(d, "signal.noise_std"),
        )

    def matrix2(self, v: Any, key: str) -> Matrix2:
        if not isinstance(v, (list, tuple)):
            raise self.fail(key, f"expected a 2x2 matrix [[a, b], [c, d]], got {type_name(v)}")
        if len(v) != 2:
            raise self.fail(key, f"has {len(v)} rows, expected 2")
        rows = []
        for i, r in enumerate(v):
            if not isinstance(r, (list, tuple)) or len(r) != 2:
                n = len(r) if isinstance(r, (list, tuple)) else type_name(r)
                raise self.fail(f"{key}[{i}]", f"has {n} columns, expected 2")
            rows.append((self.number(r[0], f"{key}[{i}][0]", limit="signal"),
                         self.number(r[1], f"{key}[{i}][1]", limit="signal")))
        return (rows[0], rows[1])

    def obstacles(self, v: Any, default_radius: float) -> tuple[ObstacleSpec, ...]:
        if v is None:
            return ()
        if not isinstance(v, list):
            raise self.fail("obstacles", f"expected a list of obstacles, got {type_name(v)}")
        if len(v) > LIMITS["obstacles"].value:
            raise self.fail("obstacles", f"{len(v)} obstacles, more than {LIMITS['obstacles'].text()}")
        out = []
        for i, item in enumerate(v):
            key = f"obstacles[{i}]"
            if isinstance(item, dict):
                d = self.mapping(item, key, {"at": REQUIRED, "radius": default_radius})
                at = self.point(d["at"], f"{key}.at")
                radius = self.check(SCHEMA["obstacle_radius"], d["radius"], f"{key}.radius")
            else:
                at = self.point(item, key)
                radius = default_radius
            out.append(ObstacleSpec(at=at, radius=radius))
        return tuple(out)

    def agents(self, v: Any) -> AgentsSpec:
        d = self.mapping(v, "agents", DEFAULTS["agents"])
        count = self.declared(d, "agents.count")
        formation = self.declared(d, "agents.formation")
        radius = self.declared(d, "agents.radius")
        if formation == "asymmetric4" and count != 4:
            raise self.fail("agents.count", f"formation asymmetric4 ([16]) has 4 agents, got {count}")
        offsets = None
        if formation == "list":
            if d["offsets"] is None:
                raise self.fail("agents.offsets", "formation: list needs one [x, y] per agent")
            offsets = self.points(d["offsets"], "agents.offsets", count, "one per agent")
        elif d["offsets"] is not None:
            raise self.fail("agents.offsets", f"only used with formation: list, not {formation}")
        placements = [k for k in ("start", "positions", "start_groups") if d[k] is not None]
        if len(placements) != 1:
            raise self.fail(
                "agents.start",
                "give exactly one of start, positions, start_groups"
                + (f" (got {', '.join(placements)})" if placements else " (got none)"),
            )
        start = self.point(d["start"], "agents.start") if d["start"] is not None else None
        positions = None
        if d["positions"] is not None:
            positions = self.points(d["positions"], "agents.positions", count, "one per agent")
        groups = None
        if d["start_groups"] is not None:
            groups = self.start_groups(d["start_groups"], count)
        center = self.declared(d, "agents.center")
        return AgentsSpec(
            count=count, formation=formation, radius=radius, start=start, positions=positions,
            start_groups=groups, offsets=offsets,
            agent_radius=self.declared(d, "agents.agent_radius"),
            omega=self.declared(d, "agents.omega"),
            center=center,
            center_gain=self.declared(d, "agents.center_gain"),
        )

    def start_groups(self, v: Any, count: int) -> tuple[StartGroup, ...]:
        key = "agents.start_groups"
        if not isinstance(v, list) or not v:
            raise self.fail(key, "expected a non-empty list of {agents: [...], at: [x, y]}")
        seen: dict[int, int] = {}
        groups = []
        for gi, item in enumerate(v):
            gk = f"{key}[{gi}]"
            d = self.mapping(item, gk, {"agents": REQUIRED, "at": REQUIRED})
            members = d["agents"]
            if not isinstance(members, list) or not members:
                raise self.fail(f"{gk}.agents", "expected a non-empty list of agent indices")
            idx = []
            for m in members:
                i = self.integer(m, f"{gk}.agents", min=0)
                if i >= count:
                    raise self.fail(f"{gk}.agents", f"agent index {i} >= agents.count {count}")
                if i in seen:
                    raise self.fail(f"{gk}.agents", f"agent {i} is already in group {seen[i]}")
                seen[i] = gi
                idx.append(i)
            groups.append(StartGroup(agents=tuple(idx), at=self.point(d["at"], f"{gk}.at")))
        missing = sorted(set(range(count)) - set(seen))
        if missing:
            raise self.fail(key, f"agents {missing} are in no group (every agent needs one)")
        return tuple(groups)

    def gains(self, v: Any) -> GainsSpec:
        d = self.mapping(v, "gains", DEFAULTS["gains"])
        return GainsSpec(
            alpha=self.declared(d, "gains.alpha"),
            beta=self.declared(d, "gains.beta"),
            formation_switching=self.declared(d, "gains.formation_switching"),
        )

    def normalisation(self, v: Any) -> NormalisationSpec:
        if isinstance(v, str):  # shorthand: `normalisation: saturate`
            v = {"strategy": v}
        d = self.mapping(v, "normalisation", DEFAULTS["normalisation"])
        return NormalisationSpec(
            strategy=self.declared(d, "normalisation.strategy"),
            threshold=self.declared(d, "normalisation.threshold"),
        )

    def avoidance(self, v: Any) -> AvoidanceSpec:
        d = self.mapping(v, "avoidance", DEFAULTS["avoidance"])
        return AvoidanceSpec(**{k: self.declared(d, f"avoidance.{k}") for k in d})

    def boundary(self, v: Any) -> BoundarySpec | None:
        if v is None:
            return None
        d = self.mapping(v, "boundary", {"x": REQUIRED, "y": REQUIRED})
        return BoundarySpec(x=self.interval(d["x"], "boundary.x"),
                            y=self.interval(d["y"], "boundary.y"))

    def safety(self, v: Any, count: int) -> SafetySpec:
        d = self.mapping(v, "safety", DEFAULTS["safety"])
        version = self.declared(d, "safety.version")
        b = self.mapping(d["boundary"], "safety.boundary", DEFAULTS["safety"]["boundary"])
        roe = b["radius_of_effect"]
        if isinstance(roe, dict):
            r = self.mapping(roe, "safety.boundary.radius_of_effect", {"x": REQUIRED, "y": REQUIRED})
            roe = SCHEMA["safety.boundary.radius_of_effect"]
            roe_xy = (self.check(roe, r["x"], "safety.boundary.radius_of_effect.x"),
                      self.check(roe, r["y"], "safety.boundary.radius_of_effect.y"))
        else:
            x = self.declared(b, "safety.boundary.radius_of_effect")
            roe_xy = (x, x)
        agents = None
        if b["agents"] is not None:
            if not isinstance(b["agents"], list):
                raise self.fail("safety.boundary.agents", "expected a list of agent indices or null")
            if len(b["agents"]) > count:
                raise self.fail("safety.boundary.agents", f"{len(b['agents'])} entries for {count} agents")
            agents = tuple(self.integer(i, "safety.boundary.agents", min=0) for i in b["agents"])
            for i in agents:
                if i >= count:
                    raise self.fail("safety.boundary.agents", f"agent index {i} >= agents.count {count}")
        boundary = BoundarySafetySpec(
            radius_of_effect=roe_xy,
            gain=self.declared(b, "safety.boundary.gain"),
            safety_radius=self.declared(b, "safety.boundary.safety_radius"),
            agents=agents,
        )
        n = self.mapping(d["noncollision"], "safety.noncollision", DEFAULTS["safety"]["noncollision"])
        nc = NonCollisionSpec(**{k: self.declared(n, f"safety.noncollision.{k}") for k in n})
        return SafetySpec(version=version, boundary=boundary, noncollision=nc)

    def dynamics(self, v: Any) -> DynamicsSpec:
        d = self.mapping(v, "dynamics", DEFAULTS["dynamics"])
        return DynamicsSpec(**{k: self.declared(d, f"dynamics.{k}") for k in d})

    def compensation(self, v: Any) -> CompensationSpec:
        d = self.mapping(v, "compensation", DEFAULTS["compensation"])
        out = CompensationSpec(**{k: self.declared(d, f"compensation.{k}") for k in d})
        if out.prior_delay_s > out.max_delay_s:
            raise self.fail("compensation.prior_delay_s",
                            f"must be <= max_delay_s ({out.max_delay_s:g} s), got {out.prior_delay_s:g}")
        return out

    def comms(self, v: Any) -> CommsSpec:
        d = self.mapping(v, "comms", DEFAULTS["comms"])
        graph = self.declared(d, "comms.graph")
        range_m = self.declared(d, "comms.range_m")
        if graph == "range" and range_m is None:
            raise self.fail("comms.range_m", "graph: range needs range_m [m]")
        return CommsSpec(graph=graph, range_m=range_m,
                         drop_rate=self.declared(d, "comms.drop_rate"),
                         delay_steps=self.declared(d, "comms.delay_steps"))

    def reference(self, v: Any) -> ReferenceSpec | None:
        if v is None:
            return None
        d = self.mapping(v, "reference", REFERENCE_DEFAULTS)
        axes = self.point(d["semi_axes"], "reference.semi_axes")
        if min(axes) <= 0:
            raise self.fail("reference.semi_axes", f"must both be > 0, got {list(axes)}")
        return ReferenceSpec(
            kind=self.choice(d["kind"], "reference.kind", REFERENCE_KINDS),
            center=self.point(d["center"], "reference.center"),
            semi_axes=axes,
            period_s=self.number(d["period_s"], "reference.period_s", gt=0.0, limit="period_s"),
            gain=self.number(d["gain"], "reference.gain", min=0.0, limit="gain"),
        )

    def sim(self, v: Any) -> SimSpec:
        d = self.mapping(v, "sim", DEFAULTS["sim"])
        dt = self.declared(d, "sim.dt")
        duration = self.declared(d, "sim.duration")
        if dt > duration:
            raise self.fail("sim.dt", f"must be <= sim.duration ({duration:g} s), got {dt:g}")
        problem = steps_problem(duration, dt)
        if problem:
            raise self.fail("sim.duration", problem)
        perturb = d["perturb"]
        if not isinstance(perturb, list):
            raise self.fail("sim.perturb", f"expected a list drawn from {list(PERTURB_TARGETS)}")
        return SimSpec(
            dt=dt, duration=duration,
            trials=self.declared(d, "sim.trials"),
            perturbation=self.declared(d, "sim.perturbation"),
            perturb=tuple(self.choice(p, f"sim.perturb[{i}]", PERTURB_TARGETS)
                          for i, p in enumerate(perturb)),
            seed=self.declared(d, "sim.seed"),
        )

    def success(self, v: Any) -> SuccessSpec:
        d = self.mapping(v, "success", DEFAULTS["success"])
        return SuccessSpec(**{k: self.declared(d, f"success.{k}") for k in d})

    # -- checks across sections -------------------------------------------------------------
    def cross_checks(self, sc: Scenario) -> None:
        b = sc.boundary
        if b is not None:
            if not b.contains(sc.signal.target):
                raise self.fail("signal.target",
                                f"{list(sc.signal.target)} is outside the boundary "
                                f"x {list(b.x)}, y {list(b.y)}")
            for i, o in enumerate(sc.obstacles):
                if not b.contains(o.at):
                    raise self.fail(f"obstacles[{i}]", f"{list(o.at)} is outside the boundary")
        # vectorised: at the limits of agents and obstacles a Python double loop takes seconds
        ob = np.asarray([o.at for o in sc.obstacles], dtype=float).reshape(-1, 2)
        if len(ob) > 1:
            d2 = ((ob[:, None] - ob[None]) ** 2).sum(axis=2)
            same = np.argwhere(np.tril(d2 < 1e-18, -1))
            if len(same):
                i, j = (int(x) for x in same[0])
                raise self.fail(f"obstacles[{i}]", f"same point as obstacles[{j}]")
        if sc.safety.version == 0 and sc.safety.boundary.agents is not None:
            raise self.fail("safety.boundary.agents", "safety.version is 0 (off)")
        if sc.agents.formation == "rotating_circle" and sc.agents.omega == 0.0:
            raise self.fail("agents.omega", "rotating_circle needs a non-zero omega [rad/s]")
        if sc.agents.formation != "rotating_circle" and (
            sc.agents.omega != 0.0 or sc.agents.center is not None
        ):
            raise self.fail("agents.omega" if sc.agents.omega else "agents.center",
                            "only used with formation: rotating_circle")
        # No agent may start inside an obstacle (whichever way the starts are given).
        key = ("agents.positions" if sc.agents.positions is not None else
               "agents.start_groups" if sc.agents.start_groups is not None else "agents.start")
        try:
            starts = sc.start_positions()
        except ValueError as exc:  # the control core refused the formation
            raise self.fail("agents.formation", str(exc)) from None
        if len(ob):
            reach = np.asarray([o.radius for o in sc.obstacles]) + sc.agents.agent_radius
            dist = np.sqrt(((np.asarray(starts)[:, None] - ob[None]) ** 2).sum(axis=2))
            inside = np.argwhere(dist < reach[None])
            if len(inside):
                i, k = (int(x) for x in inside[0])
                p = starts[i]
                where = f"{key}[{i}]" if key == "agents.positions" else key
                raise self.fail(where, f"agent {i} starts at {[round(float(v), 3) for v in p]}, "
                                       f"inside obstacles[{k}] at {list(sc.obstacles[k].at)}")
        if sc.sim.dt * 2 > sc.sim.duration:
            raise self.fail("sim.duration", "shorter than two time steps")


def _value_at(sc: Scenario, key: str) -> Any:
    """The validated scenario's value of a dotted key (``gains.alpha`` -> sc.gains.alpha)."""
    v: Any = sc
    for part in key.split("."):
        v = getattr(v, part)
    return v


def _build_control_params(sc: Scenario, algorithm: int, agent: int | None = None):
    """The control core's parameter dataclasses, each declared field read from the scenario at
    the key its declaration names.

    ``agent``: index of the agent the parameters are for; only ``safety.boundary.agents`` makes
    agents differ (None: boundary avoidance as for an agent in that list, or every agent).
    """
    from companion.control.params import ControlParams, SafetyParams

    def at_keys(cls: type) -> dict[str, Any]:
        return {name: _value_at(sc, p.key) for name, p in _params.declared(cls).items()
                if p.key is not None}

    s = sc.safety
    owner: type = SafetyParams
    try:
        safety = SafetyParams(
            **at_keys(SafetyParams),
            boundary=None if sc.boundary is None else {"x": sc.boundary.x, "y": sc.boundary.y},
            noncollision=s.version != 0,
            boundary_enabled=s.boundary.agents is None or agent is None or agent in s.boundary.agents,
        )
        owner = ControlParams
        return ControlParams(
            **{**at_keys(ControlParams), "algorithm": algorithm},
            formation_switching="hard" if sc.gains.formation_switching else "off",
            safety=safety,
            compensation=CompensationParams(**dataclasses.asdict(sc.compensation)),
        )
    except ParamError as exc:  # the core's own checks: its field names the scenario key
        key = _CORE_FIELD_KEYS.get((owner, exc.field), exc.field)
        raise ConfigError(sc.path, key, exc.problem) from None
    except ValueError as exc:  # CompensationParams (checked by the loader first)
        raise ConfigError(sc.path, "compensation", str(exc)) from None


def _join(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


def _did_you_mean(word: Any, candidates: Iterable[Any]) -> str:
    """`` (did you mean 'x'?)`` for a close match, else the list of what is known."""
    names = [str(c) for c in candidates]
    close = difflib.get_close_matches(str(word), names, n=1, cutoff=0.6)
    if close:
        return f" (did you mean {close[0]!r}?)"
    return f"; known: {', '.join(names)}"


def scenario_files(directory: str | os.PathLike[str] | None = None) -> list[Path]:
    """Every shipped scenario (``configs/scenarios/*.yaml``), sorted by name."""
    root = Path(directory) if directory else Path(__file__).resolve().parent.parent / "configs" / "scenarios"
    return sorted(root.glob("*.yaml"))


def _layout_keys(layout: dict[str, Any], prefix: str = "") -> list[str]:
    """Every dotted key of the DEFAULTS layout, in the file's order."""
    out = []
    for k, v in layout.items():
        key = _join(prefix, k)
        out += _layout_keys(v, key) if isinstance(v, dict) else [key]
    return out


def schema_table() -> str:
    """The docs table of every declared parameter (configs/scenarios/README.md), in the order
    of a scenario file: key, default, unit, allowed values, meaning."""
    def cell(text: Any) -> str:
        return str(text).replace("|", "\\|")

    def default(v: Any) -> str:
        if v is REQUIRED:
            return "required"
        return "null" if v is None else str(v).lower() if isinstance(v, bool) else f"{v}"

    rows = ["| key | default | unit | allowed | meaning |", "|---|---|---|---|---|"]
    for key in _layout_keys(DEFAULTS):
        p = SCHEMA.get(key)
        if p is not None:
            rows.append(f"| `{key}` | {cell(default(p.default))} | {cell(p.unit)} | "
                        f"{cell(p.bounds_text())} | {cell(p.doc)} |")
    return "\n".join(rows) + "\n"


def _defaults_yaml() -> str:
    def clean(v: Any) -> Any:
        if v is REQUIRED:
            return "<required>"
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        return v

    doc = clean(DEFAULTS)
    doc["reference (when given)"] = clean(REFERENCE_DEFAULTS)
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=False)


if __name__ == "__main__":  # python -m companion.scenario [--defaults | --table | FILE...]
    import sys

    args = sys.argv[1:]
    if not args or args == ["--defaults"]:
        print(_defaults_yaml(), end="")
        sys.exit(0)
    if args == ["--table"]:
        print(schema_table(), end="")
        sys.exit(0)
    status = 0
    for a in args:
        try:
            s = load_scenario(a)
            print(f"{a}: ok ({s.name}, {s.agents.count} agents, {len(s.obstacles)} obstacles)")
            for w in s.warnings:
                print(f"warning: {w}", file=sys.stderr)
            for line in s.delay_margins().lines():
                print(f"  {line}")
        except ConfigError as e:
            print(e, file=sys.stderr)
            status = 2
    sys.exit(status)
