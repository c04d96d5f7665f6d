"""Scenario files: one YAML document describing a target-locating experiment.

The simulator (``companion sim``) and the virtual swarm launcher (``companion swarm``) read the
same file. ``load_scenario(path)`` validates it strictly and returns a frozen :class:`Scenario`;
anything it cannot use raises :class:`companion.errors.ConfigError` naming the file, the dotted
key path and the problem (unknown keys come with a did-you-mean).

Units: metres, seconds, radians; positions in the world frame of the thesis (x, y horizontal).

The stable keys (DESIGN.md section 3; outside checks read them) are ``name``, ``algorithm``,
``signal``, ``obstacles``, ``agents.{count, formation, radius, start, positions}``, ``gains``,
``memory``, ``avoidance``, ``max_speed``, ``boundary``, ``sim``. Everything else is an addition
with a default. Every default lives in :data:`DEFAULTS` below, the one place they are written
down; ``python -m companion.scenario --defaults`` prints them as YAML.
"""

from __future__ import annotations

import difflib
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np
import yaml

from companion.errors import ConfigError
from companion.limits import (LIMITS, MAX_FILE_BYTES, Limit, YamlTooBig, load_yaml, read_text,
                              short)

Point = tuple[float, float]
Matrix2 = tuple[tuple[float, float], tuple[float, float]]

# ---------------------------------------------------------------------------------------------
# Names accepted for enumerated keys. The control core owns the behaviour behind each name; the
# lists are repeated here only so that a scenario can be validated before anything runs, and a
# test checks that they agree with companion.control's registries.
ALGORITHMS = (1, 2)
SIGNAL_KINDS = ("quadratic", "gaussian", "inverse_square")
FORMATIONS = ("circle", "asymmetric4", "rotating_circle", "list")
NORMALISATIONS = ("selective", "always", "never", "saturate")
BARRIERS = (  # Table 1, in the thesis' order
    "scaled_log",
    "weakly_scaled_log",
    "unscaled_log",
    "scaled_inverse",
    "weakly_scaled_inverse",
    "unscaled_inverse",
    "strongly_scaled_inverse",
    "strongly_scaled_inverse_squared",
)
SAFETY_VERSIONS = (0, 1, 2)  # 0 off, 1 scale toward zero (3.2.1), 2 repulsive (3.2.2)
COMM_GRAPHS = ("all_to_all", "range")
PERTURB_TARGETS = ("agents", "target", "obstacles")
REFERENCE_KINDS = ("ellipse",)

REQUIRED = object()  # marks a key without a default

# ---------------------------------------------------------------------------------------------
# THE defaults, in one place. A key that is absent from a file takes the value here.
DEFAULTS: dict[str, Any] = {
    "name": REQUIRED,  # short identifier, used in reports
    "figure": None,  # which thesis figure the scenario stands for (free text)
    "description": "",
    "algorithm": 2,  # 1 augmented signal shared (2.3), 2 local repulsion (2.4)
    "signal": {
        "kind": "quadratic",  # [4] J = -(r-r*)^T P (r-r*); gaussian / inverse_square for robustness
        "target": REQUIRED,  # r* [m, world]
        "P": [[1.0, 0.0], [0.0, 1.0]],  # symmetric positive definite (quadratic only)
        "amplitude": 1.0,  # peak value (gaussian, inverse_square)
        "width_m": 1.0,  # gaussian sigma / inverse-square softening length [m]
        "noise_std": 0.0,  # additive measurement noise, standard deviation (thesis: none)
    },
    "obstacles": [],  # [[x, y], ...] or [{at: [x, y], radius: r}, ...]
    "obstacle_radius": 0.1,  # default physical radius of a point obstacle [m] (collision metric)
    "agents": {
        "count": REQUIRED,
        "formation": "circle",  # circle [15] | asymmetric4 [16] | rotating_circle [24] | list
        "radius": 0.5,  # A0 [m]
        "start": None,  # formation centroid at t=0 [m]; or `positions`, or `start_groups`
        "positions": None,  # one [x, y] per agent
        "start_groups": None,  # [{agents: [0, 1, 2], at: [x, y]}, ...]: sub-swarms (test 5)
        "offsets": None,  # formation: list -> one [x, y] per agent (relative positions F)
        "agent_radius": 0.1,  # physical radius of a drone [m] (collision metric)
        "omega": 0.0,  # rotating_circle: angular rate of [24] [rad/s]
        "center": None,  # rotating_circle: go-to-point of 3.3 [m] (None: no such term)
        "center_gain": 0.5,  # gain of that go-to-point term [1/s]
    },
    "gains": {
        "alpha": 1.8,  # gradient gain of [9]/[13]
        "beta": 5.0,  # formation gain of [9]/[13]
        "formation_switching": True,  # 2.3.2: formation gain 0 while the agent avoids
    },
    "memory": 5,  # own past samples in the least squares (2.2.1; Table 2 "num saved")
    "min_sample_spacing": 0.05,  # store a new own sample only after moving this far [m]
    "normalisation": {
        # selective (2.2.2 as printed) by default. The continuous saturate g / max(|g|, t) rests
        # better in the delay-free simulator (test 1, 1000 trials: 1000 vs 994 at rest; shape
        # [16] in the lab: 10/10 vs 0/10), but near the target it is a position gain of
        # 2 alpha / t (36 1/s at alpha 1.8): with a tick or two of telemetry and neighbour
        # delay in flight the swarm rings and never rests (SITL, test 1: residual 0.45-1.06 m/s
        # after 60-120 s, against located in 14-20 s with selective). Files with a small alpha
        # (the lab, 0.5) choose saturate. selective | always | never | saturate
        "strategy": "selective",
        "threshold": 0.1,
    },
    "avoidance": {
        "kappa": 1.5,  # detection radius [m]
        "h": 0.4,  # half-size of the virtual box [m]
        "rho": 0.4,  # repulsion depth, in the squared-distance units of z [m^2]
        "mu": 0.8,  # hysteresis of the jump map [12] (0 < mu < 1)
        "barrier": "strongly_scaled_inverse_squared",  # Table 1
        "signal_scaling": True,  # [17] (|J|+1)^2 factor, algorithm 1
    },
    "max_speed": 1.5,  # [m/s], Table 2 maxVel
    "boundary": None,  # {x: [lo, hi], y: [lo, hi]} room [m] (Table 5/6), or null
    "safety": {
        "version": 0,  # 0 off (chapter 2), 1 (3.2.1), 2 (3.2.2)
        "boundary": {
            "radius_of_effect": 0.3,  # [m] scalar or {x: .., y: ..} (Table 6: 0.3; Table 5: 0.5)
            "gain": 0.5,  # a of [20] (Table 7)
            "safety_radius": 0.0,  # s of [20] (Table 7)
            "agents": None,  # indices that apply boundary avoidance; None = all
        },
        "noncollision": {
            "danger_zone": 0.75,  # [m] (Table 7)
            "safety_radius": 0.0,  # s [m] (Table 7)
            "gain": 0.6,  # a of [23] (Table 7)
        },
    },
    "dynamics": {
        "lag_s": 0.0,  # first-order velocity lag time constant [s]
        "delay_s": 0.0,  # transport delay of the command [s] (thesis measured ~0.7)
        "sensing_delay_s": 0.0,  # age of the pose the law sees [s] (mocap, radio, telemetry)
        "jitter_s": 0.0,  # each step both delays grow by a uniform draw in [0, jitter_s] [s]
    },
    "comms": {
        "graph": "all_to_all",  # all_to_all | range
        "range_m": None,  # required for graph: range [m]
        "drop_rate": 0.0,  # probability a neighbour's message is lost per step
        # steps a neighbour's message takes: 1 (realistic: a distributed loop hears the previous
        # tick) or 0 (the thesis' idealised same-tick neighbours of its chapter-2 figures)
        "delay_steps": 1,
    },
    "compensation": {
        # predictor feedback (companion.control.delay): formation, avoidance and safety act at
        # the position each agent will have when its command takes effect. false: the thesis'
        # law as printed
        "enabled": True,
        "prior_delay_s": 0.1,  # dead time assumed until it is measured [s]
        "prior_lag_s": 0.2,  # velocity lag assumed until it is measured [s]
        "max_delay_s": 1.5,  # the largest dead time considered [s]
        "estimate": True,  # measure the dead time online from commanded vs measured velocity
        "neighbour_horizon_s": 0.5,  # longest extrapolation of a neighbour's position [s]
        "braking_decel": 2.0,  # deceleration the airframe brakes with [m/s^2]
        "model_error_s": 0.05,  # how far off the predicted horizon is assumed until measured [s]
    },
    "reference": None,  # {kind: ellipse, ...}: follow a path instead of the gradient (3.2.1.3)
    "sim": {
        "dt": 0.02,  # [s]
        "duration": 60.0,  # [s]
        "trials": 20,  # Monte Carlo trials
        "perturbation": 0.1,  # half-width of the uniform perturbation of 2.5/3.6 [m]
        "perturb": ["agents", "target", "obstacles"],  # what the perturbation moves
        "seed": 1,
    },
    "success": {
        "tolerance_m": None,  # centroid-to-target tolerance [m]; None = eps of [14]
        "rest_speed": 0.05,  # "at rest": every agent slower than this at the end [m/s]
    },
}

REFERENCE_DEFAULTS: dict[str, Any] = {
    "kind": "ellipse",
    "center": [0.0, 0.0],  # [m]
    "semi_axes": REQUIRED,  # [a_x, a_y] [m]
    "period_s": 20.0,  # one lap [s]
    "gain": 1.0,  # position-tracking gain [1/s] (feed-forward velocity + gain * error)
}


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
            file, "<root>", f"expected a mapping of keys, got {_type_name(doc)}"
        )
    return _Parser(file).scenario(doc)


def _type_name(v: Any) -> str:
    if v is None:
        return "null"
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "a list", dict: "a mapping"}.get(type(v), type(v).__name__)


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
            raise self.fail(key, f"expected a mapping, got {_type_name(value)}")
        for k in value:
            if not isinstance(k, str) or k not in defaults:
                raise self.fail(_join(key, str(k)), "unknown key" + _did_you_mean(k, defaults))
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
    def number(self, v: Any, key: str, *, min: float | None = None, gt: float | None = None,
               max: float | Limit | None = None, lt: float | None = None, optional: bool = False,
               limit: str | None = None) -> float | None:
        if v is None and optional:
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(key, f"expected a number, got {_type_name(v)} {short(v)}")
        try:
            x = float(v)
        except OverflowError:  # an integer literal of hundreds of digits
            raise self.fail(key, f"must be finite, got an integer of {len(str(v))} digits") from None
        if not math.isfinite(x):
            raise self.fail(key, f"must be finite, got {v!r}")
        if limit is not None and abs(x) > LIMITS[limit].value:
            raise self.fail(key, f"magnitude must be <= {LIMITS[limit].text()}, got {v!r}")
        if min is not None and x < min:
            raise self.fail(key, f"must be >= {min:g}, got {v!r}" + (
                " (negative)" if min == 0 else ""))
        if gt is not None and x <= gt:
            raise self.fail(key, f"must be > {gt:g}, got {v!r}")
        if max is not None and x > max:
            raise self.fail(key, f"must be <= {max:g}, got {v!r}")
        if lt is not None and x >= lt:
            raise self.fail(key, f"must be < {lt:g}, got {v!r}")
        return x

    def integer(self, v: Any, key: str, *, min: int | None = None, max: int | None = None,
                limit: str | None = None) -> int:
        if isinstance(v, bool) or not isinstance(v, int):
            if isinstance(v, float) and v.is_integer():
                v = int(v)
            else:
                raise self.fail(key, f"expected an integer, got {_type_name(v)} {short(v)}")
        if min is not None and v < min:
            raise self.fail(key, f"must be >= {min}, got {short(v)}")
        if limit is not None and v > LIMITS[limit].value:
            raise self.fail(key, f"must be <= {LIMITS[limit].text()}, got {short(v)}")
        if max is not None and v > max:
            raise self.fail(key, f"must be <= {max}, got {short(v)}")
        return v

    def boolean(self, v: Any, key: str) -> bool:
        if not isinstance(v, bool):
            raise self.fail(key, f"expected true or false, got {_type_name(v)} {short(v)}")
        return v

    def string(self, v: Any, key: str) -> str:
        if not isinstance(v, str) or not v.strip():
            raise self.fail(key, f"expected a non-empty string, got {_type_name(v)} {short(v)}")
        if len(v) > LIMITS["text_chars"].value:
            raise self.fail(key, f"{len(v)} characters, more than {LIMITS['text_chars'].text()}")
        return v

    def choice(self, v: Any, key: str, names: Iterable[Any]) -> Any:
        names = tuple(names)
        if v in names and not isinstance(v, bool):
            return v
        listed = ", ".join(str(n) for n in names)
        close = difflib.get_close_matches(v, [str(n) for n in names], n=1, cutoff=0.6) \
            if isinstance(v, str) and len(v) < 100 else []
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise self.fail(key, f"unknown value {short(v)}{hint}; choose one of: {listed}")

    def point(self, v: Any, key: str) -> Point:
        if not isinstance(v, (list, tuple)) or len(v) != 2:
            got = f"{len(v)} numbers" if isinstance(v, (list, tuple)) else _type_name(v)
            raise self.fail(key, f"expected a point [x, y], got {got}")
        return (self.number(v[0], f"{key}[0]", limit="length_m"),
                self.number(v[1], f"{key}[1]", limit="length_m"))

    def points(self, v: Any, key: str, rows: int, what: str) -> tuple[Point, ...]:
        if not isinstance(v, (list, tuple)):
            raise self.fail(key, f"expected a list of [x, y] rows, got {_type_name(v)}")
        if len(v) != rows:
            raise self.fail(key, f"has {len(v)} rows, expected {rows} ({what})")
        return tuple(self.point_row(r, f"{key}[{i}]") for i, r in enumerate(v))

    def point_row(self, v: Any, key: str) -> Point:
        if not isinstance(v, (list, tuple)):
            raise self.fail(key, f"expected a row [x, y], got {_type_name(v)}")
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
            raise self.fail("description", f"expected a string, got {_type_name(description)}")
        if len(description) > LIMITS["text_chars"].value:
            raise self.fail("description", f"{len(description)} characters, more than "
                                           f"{LIMITS['text_chars'].text()}")
        algorithm = self.choice(d["algorithm"], "algorithm", ALGORITHMS)
        signal = self.signal(d["signal"])
        obstacle_radius = self.number(d["obstacle_radius"], "obstacle_radius", min=0.0,
                                      limit="length_m")
        obstacles = self.obstacles(d["obstacles"], obstacle_radius)
        agents = self.agents(d["agents"])
        gains = self.gains(d["gains"])
        memory = self.integer(d["memory"], "memory", min=0, limit="memory")
        spacing = self.number(d["min_sample_spacing"], "min_sample_spacing", min=0.0,
                              limit="length_m")
        norm = self.normalisation(d["normalisation"])
        avoidance = self.avoidance(d["avoidance"])
        max_speed = self.number(d["max_speed"], "max_speed", gt=0.0, limit="speed_mps")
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
        import dataclasses

        return dataclasses.replace(sc, warnings=tuple(f"{self.file}: {k}: {w}"
                                                      for k, w in self.degenerate(sc)))

    def degenerate(self, sc: Scenario) -> list[tuple[str, str]]:
        """(key, what the swarm cannot do) for swarms too small or too flat for the least
        squares gradient of 2.2.1: it needs two independent directions among the agent's own
        samples and its neighbours' positions."""
        from companion.sim.metrics import FALLBACK_TOLERANCE_M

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
        kind = self.choice(d["kind"], "signal.kind", SIGNAL_KINDS)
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
            amplitude=self.number(d["amplitude"], "signal.amplitude", gt=0.0, limit="signal"),
            width_m=self.number(d["width_m"], "signal.width_m", gt=0.0, limit="length_m"),
            noise_std=self.number(d["noise_std"], "signal.noise_std", min=0.0, limit="signal"),
        )

    def matrix2(self, v: Any, key: str) -> Matrix2:
        if not isinstance(v, (list, tuple)):
            raise self.fail(key, f"expected a 2x2 matrix [[a, b], [c, d]], got {_type_name(v)}")
        if len(v) != 2:
            raise self.fail(key, f"has {len(v)} rows, expected 2")
        rows = []
        for i, r in enumerate(v):
            if not isinstance(r, (list, tuple)) or len(r) != 2:
                n = len(r) if isinstance(r, (list, tuple)) else _type_name(r)
                raise self.fail(f"{key}[{i}]", f"has {n} columns, expected 2")
            rows.append((self.number(r[0], f"{key}[{i}][0]", limit="signal"),
                         self.number(r[1], f"{key}[{i}][1]", limit="signal")))
        return (rows[0], rows[1])

    def obstacles(self, v: Any, default_radius: float) -> tuple[ObstacleSpec, ...]:
        if v is None:
            return ()
        if not isinstance(v, list):
            raise self.fail("obstacles", f"expected a list of obstacles, got {_type_name(v)}")
        if len(v) > LIMITS["obstacles"].value:
            raise self.fail("obstacles", f"{len(v)} obstacles, more than {LIMITS['obstacles'].text()}")
        out = []
        for i, item in enumerate(v):
            key = f"obstacles[{i}]"
            if isinstance(item, dict):
                d = self.mapping(item, key, {"at": REQUIRED, "radius": default_radius})
                at = self.point(d["at"], f"{key}.at")
                radius = self.number(d["radius"], f"{key}.radius", min=0.0, limit="length_m")
            else:
                at = self.point(item, key)
                radius = default_radius
            out.append(ObstacleSpec(at=at, radius=radius))
        return tuple(out)

    def agents(self, v: Any) -> AgentsSpec:
        d = self.mapping(v, "agents", DEFAULTS["agents"])
        count = self.integer(d["count"], "agents.count", min=1, limit="agents")
        formation = self.choice(d["formation"], "agents.formation", FORMATIONS)
        radius = self.number(d["radius"], "agents.radius", min=0.0, limit="length_m")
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
        center = self.point(d["center"], "agents.center") if d["center"] is not None else None
        return AgentsSpec(
            count=count, formation=formation, radius=radius, start=start, positions=positions,
            start_groups=groups, offsets=offsets,
            agent_radius=self.number(d["agent_radius"], "agents.agent_radius", min=0.0,
                                     limit="length_m"),
            omega=self.number(d["omega"], "agents.omega", limit="rate_radps"),
            center=center,
            center_gain=self.number(d["center_gain"], "agents.center_gain", min=0.0, limit="gain"),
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
            alpha=self.number(d["alpha"], "gains.alpha", min=0.0, limit="gain"),
            beta=self.number(d["beta"], "gains.beta", min=0.0, limit="gain"),
            formation_switching=self.boolean(d["formation_switching"], "gains.formation_switching"),
        )

    def normalisation(self, v: Any) -> NormalisationSpec:
        if isinstance(v, str):  # shorthand: `normalisation: saturate`
            v = {"strategy": v}
        d = self.mapping(v, "normalisation", DEFAULTS["normalisation"])
        return NormalisationSpec(
            strategy=self.choice(d["strategy"], "normalisation.strategy", NORMALISATIONS),
            threshold=self.number(d["threshold"], "normalisation.threshold", gt=0.0, limit="signal"),
        )

    def avoidance(self, v: Any) -> AvoidanceSpec:
        d = self.mapping(v, "avoidance", DEFAULTS["avoidance"])
        return AvoidanceSpec(
            kappa=self.number(d["kappa"], "avoidance.kappa", gt=0.0, limit="length_m"),
            h=self.number(d["h"], "avoidance.h", gt=0.0, limit="length_m"),
            rho=self.number(d["rho"], "avoidance.rho", gt=0.0, limit="area_m2"),
            mu=self.number(d["mu"], "avoidance.mu", gt=0.0, lt=1.0),
            barrier=self.choice(d["barrier"], "avoidance.barrier", BARRIERS),
            signal_scaling=self.boolean(d["signal_scaling"], "avoidance.signal_scaling"),
        )

    def boundary(self, v: Any) -> BoundarySpec | None:
        if v is None:
            return None
        d = self.mapping(v, "boundary", {"x": REQUIRED, "y": REQUIRED})
        return BoundarySpec(x=self.interval(d["x"], "boundary.x"),
                            y=self.interval(d["y"], "boundary.y"))

    def safety(self, v: Any, count: int) -> SafetySpec:
        d = self.mapping(v, "safety", DEFAULTS["safety"])
        version = self.choice(d["version"], "safety.version", SAFETY_VERSIONS)
        b = self.mapping(d["boundary"], "safety.boundary", DEFAULTS["safety"]["boundary"])
        roe = b["radius_of_effect"]
        if isinstance(roe, dict):
            r = self.mapping(roe, "safety.boundary.radius_of_effect", {"x": REQUIRED, "y": REQUIRED})
            roe_xy = (self.number(r["x"], "safety.boundary.radius_of_effect.x", gt=0.0,
                                  limit="length_m"),
                      self.number(r["y"], "safety.boundary.radius_of_effect.y", gt=0.0,
                                  limit="length_m"))
        else:
            x = self.number(roe, "safety.boundary.radius_of_effect", gt=0.0, limit="length_m")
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
            gain=self.number(b["gain"], "safety.boundary.gain", min=0.0, limit="gain"),
            safety_radius=self.number(b["safety_radius"], "safety.boundary.safety_radius", min=0.0,
                                      limit="length_m"),
            agents=agents,
        )
        n = self.mapping(d["noncollision"], "safety.noncollision", DEFAULTS["safety"]["noncollision"])
        nc = NonCollisionSpec(
            danger_zone=self.number(n["danger_zone"], "safety.noncollision.danger_zone", gt=0.0,
                                    limit="length_m"),
            safety_radius=self.number(n["safety_radius"], "safety.noncollision.safety_radius", min=0.0,
                                      limit="length_m"),
            gain=self.number(n["gain"], "safety.noncollision.gain", min=0.0, limit="gain"),
        )
        if nc.safety_radius >= nc.danger_zone:
            raise self.fail("safety.noncollision.safety_radius",
                            f"must be < danger_zone ({nc.danger_zone:g} m), got {nc.safety_radius:g}")
        return SafetySpec(version=version, boundary=boundary, noncollision=nc)

    def dynamics(self, v: Any) -> DynamicsSpec:
        d = self.mapping(v, "dynamics", DEFAULTS["dynamics"])
        return DynamicsSpec(
            lag_s=self.number(d["lag_s"], "dynamics.lag_s", min=0.0, max=10.0),
            delay_s=self.number(d["delay_s"], "dynamics.delay_s", min=0.0, max=10.0),
            sensing_delay_s=self.number(d["sensing_delay_s"], "dynamics.sensing_delay_s", min=0.0,
                                        max=10.0),
            jitter_s=self.number(d["jitter_s"], "dynamics.jitter_s", min=0.0, max=10.0))

    def compensation(self, v: Any) -> CompensationSpec:
        d = self.mapping(v, "compensation", DEFAULTS["compensation"])
        out = CompensationSpec(
            enabled=self.boolean(d["enabled"], "compensation.enabled"),
            prior_delay_s=self.number(d["prior_delay_s"], "compensation.prior_delay_s", min=0.0,
                                      max=10.0),
            prior_lag_s=self.number(d["prior_lag_s"], "compensation.prior_lag_s", min=0.0, max=10.0),
            max_delay_s=self.number(d["max_delay_s"], "compensation.max_delay_s", gt=0.0, max=10.0),
            estimate=self.boolean(d["estimate"], "compensation.estimate"),
            neighbour_horizon_s=self.number(d["neighbour_horizon_s"],
                                            "compensation.neighbour_horizon_s", min=0.0, max=10.0),
            braking_decel=self.number(d["braking_decel"], "compensation.braking_decel", gt=0.0,
                                      limit="accel_mps2"),
            model_error_s=self.number(d["model_error_s"], "compensation.model_error_s", min=0.0,
                                        max=10.0))
        if out.prior_delay_s > out.max_delay_s:
            raise self.fail("compensation.prior_delay_s",
                            f"must be <= max_delay_s ({out.max_delay_s:g} s), got {out.prior_delay_s:g}")
        return out

    def comms(self, v: Any) -> CommsSpec:
        d = self.mapping(v, "comms", DEFAULTS["comms"])
        graph = self.choice(d["graph"], "comms.graph", COMM_GRAPHS)
        range_m = self.number(d["range_m"], "comms.range_m", gt=0.0, optional=True, limit="length_m")
        if graph == "range" and range_m is None:
            raise self.fail("comms.range_m", "graph: range needs range_m [m]")
        return CommsSpec(graph=graph, range_m=range_m,
                         drop_rate=self.number(d["drop_rate"], "comms.drop_rate", min=0.0, lt=1.0),
                         delay_steps=self.integer(d["delay_steps"], "comms.delay_steps", min=0, max=100))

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
        dt = self.number(d["dt"], "sim.dt", gt=0.0)
        duration = self.number(d["duration"], "sim.duration", gt=0.0)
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
            trials=self.integer(d["trials"], "sim.trials", min=1, limit="trials"),
            perturbation=self.number(d["perturbation"], "sim.perturbation", min=0.0, limit="length_m"),
            perturb=tuple(self.choice(p, f"sim.perturb[{i}]", PERTURB_TARGETS)
                          for i, p in enumerate(perturb)),
            seed=self.integer(d["seed"], "sim.seed", min=0),
        )

    def success(self, v: Any) -> SuccessSpec:
        d = self.mapping(v, "success", DEFAULTS["success"])
        return SuccessSpec(
            tolerance_m=self.number(d["tolerance_m"], "success.tolerance_m", gt=0.0, optional=True,
                                    limit="length_m"),
            rest_speed=self.number(d["rest_speed"], "success.rest_speed", gt=0.0, limit="speed_mps"),
        )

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


# Control-core field -> the scenario key it comes from (to name the key when the core refuses).
_PARAM_KEYS = {
    "alpha": "gains.alpha", "beta": "gains.beta", "memory": "memory",
    "min_sample_spacing": "min_sample_spacing", "normalisation": "normalisation.strategy",
    "norm_threshold": "normalisation.threshold", "kappa": "avoidance.kappa", "h": "avoidance.h",
    "rho": "avoidance.rho", "mu": "avoidance.mu", "barrier": "avoidance.barrier",
    "max_speed": "max_speed", "omega": "agents.omega", "goal": "agents.center",
    "goal_gain": "agents.center_gain", "boundary_margin": "safety.boundary.radius_of_effect",
    "boundary_gain": "safety.boundary.gain", "danger_zone": "safety.noncollision.danger_zone",
    "boundary_safety_radius": "safety.boundary.safety_radius",
    "safety_radius": "safety.noncollision.safety_radius",
    "noncollision_gain": "safety.noncollision.gain", "barrier_min_distance": "avoidance.rho",
}


def _build_control_params(sc: Scenario, algorithm: int, agent: int | None = None):
    """Map the scenario's keys onto the control core's parameter dataclasses.

    ``agent``: index of the agent the parameters are for; only ``safety.boundary.agents`` makes
    agents differ (None: boundary avoidance as for an agent in that list, or every agent).
    """
    if algorithm not in ALGORITHMS:
        raise ConfigError(sc.path, "algorithm", f"must be 1 or 2, got {algorithm!r}")
    from companion.control.delay import CompensationParams
    from companion.control.params import ControlParams, SafetyParams

    import dataclasses

    s = sc.safety
    enabled = s.boundary.agents is None or agent is None or agent in s.boundary.agents
    # a per-agent exemption, where the control core carries it in its parameters (else the
    # simulator applies safety.boundary.agents itself)
    per_agent = {"boundary_enabled": enabled} if "boundary_enabled" in {
        f.name for f in dataclasses.fields(SafetyParams)} else {}
    try:
        safety = SafetyParams(
            version=s.version,
            boundary=None if sc.boundary is None else {"x": sc.boundary.x, "y": sc.boundary.y},
            boundary_margin=s.boundary.radius_of_effect,
            boundary_gain=s.boundary.gain,
            boundary_safety_radius=s.boundary.safety_radius,
            noncollision=s.version != 0,
            danger_zone=s.noncollision.danger_zone,
            safety_radius=s.noncollision.safety_radius,
            noncollision_gain=s.noncollision.gain,
            **per_agent,
        )
        rotating = sc.agents.formation == "rotating_circle"
        return ControlParams(
            algorithm=algorithm,
            alpha=sc.gains.alpha,
            beta=sc.gains.beta,
            memory=sc.memory,
            min_sample_spacing=sc.min_sample_spacing,
            normalisation=sc.normalisation.strategy,
            norm_threshold=sc.normalisation.threshold,
            kappa=sc.avoidance.kappa,
            h=sc.avoidance.h,
            rho=sc.avoidance.rho,
            mu=sc.avoidance.mu,
            barrier=sc.avoidance.barrier,
            signal_scaling=sc.avoidance.signal_scaling,
            max_speed=sc.max_speed,
            formation_switching="hard" if sc.gains.formation_switching else "off",
            omega=sc.agents.omega if rotating else 0.0,
            goal=sc.agents.center if rotating else None,
            goal_gain=sc.agents.center_gain,
            safety=safety,
            compensation=CompensationParams(
                enabled=sc.compensation.enabled, prior_delay_s=sc.compensation.prior_delay_s,
                prior_lag_s=sc.compensation.prior_lag_s,
                max_delay_s=sc.compensation.max_delay_s, estimate=sc.compensation.estimate,
                neighbour_horizon_s=sc.compensation.neighbour_horizon_s,
                braking_decel=sc.compensation.braking_decel,
                model_error_s=sc.compensation.model_error_s),
        )
    except ValueError as exc:  # the core's own checks: name the scenario key
        msg = str(exc)
        field_name = next((f for f in sorted(_PARAM_KEYS, key=len, reverse=True)
                           if msg.startswith(f)), None)
        raise ConfigError(sc.path, _PARAM_KEYS.get(field_name, "<root>"), msg) from None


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


if __name__ == "__main__":  # python -m companion.scenario [--defaults | FILE...]
    import sys

    args = sys.argv[1:]
    if not args or args == ["--defaults"]:
        print(_defaults_yaml(), end="")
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
