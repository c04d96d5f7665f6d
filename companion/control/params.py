"""Parameters of the control law (Table 2, Table 7) as frozen, validated dataclasses.

Units: metres, seconds, radians. ``rho`` is in the units of z, a SQUARED distance [m^2]
(2.3.3): the repulsion reaches sqrt(rho) metres from the barrier set.

Every parameter a scenario can set is declared once, here, beside its field: its default, its
unit, its bounds and the scenario key it is read from (:class:`Param`, attached to the field
with :func:`param`). The dataclasses check themselves against those declarations; the scenario
loader reads its keys, checks its values and prints its defaults and its docs table from the
same declarations (``companion.scenario.SCHEMA``). A refusal is a
:class:`companion.errors.ParamError` that carries the field.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field, fields
from typing import Any, Mapping

from companion.control.barriers import BARRIER_FUNCTIONS
from companion.control.delay import CompensationParams
from companion.errors import ParamError
from companion.limits import LIMITS, short, type_name

ALGORITHMS = (1, 2)
NORMALISATIONS = ("selective", "always", "never", "saturate")
FORMATION_SWITCHING = ("hard", "off")
SAFETY_VERSIONS = (0, 1, 2)
BARRIERS = tuple(BARRIER_FUNCTIONS)  # Table 1

KINDS = ("number", "integer", "boolean", "choice", "point")


@dataclass(frozen=True)
class Param:
    """One parameter, declared once.

    key: the dotted scenario key it is read from (None: the core's own, no scenario sets it);
    kind: number | integer | boolean | choice | point ([x, y]);
    default, unit, doc: what the docs table shows;
    min (>=), gt (>), max (<=), lt (<): bounds; limit: a name of ``companion.limits.LIMITS``
    that bounds the magnitude (where a number means memory or time, or would overflow);
    choices: the names a choice takes; optional: None is allowed (and means "not given").
    """

    key: str | None
    kind: str
    default: Any
    unit: str = ""
    doc: str = ""
    min: float | None = None
    gt: float | None = None
    max: float | None = None
    lt: float | None = None
    limit: str | None = None
    choices: tuple = ()
    optional: bool = False

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")

    def check(self, v: Any, name: str | None = None) -> Any:
        """``v`` as this parameter's type, or ParamError(name or key, problem)."""
        name = name or self.key or "<param>"
        if v is None and self.optional:
            return None
        try:
            return getattr(self, "_" + self.kind)(v)
        except _Problem as p:
            raise ParamError(name, str(p)) from None

    # -- one checker per kind; each raises _Problem with what is wrong --------------------------
    def _number(self, v: Any) -> float:
        if isinstance(v, bool) or not isinstance(v, numbers.Real):
            raise _Problem(f"expected a number, got {type_name(v)} {short(v)}")
        try:
            x = float(v)
        except OverflowError:  # an integer literal of hundreds of digits
            raise _Problem(f"must be finite, got an integer of {len(str(v))} digits") from None
        if not math.isfinite(x):
            raise _Problem(f"must be finite, got {v!r}")
        if self.limit is not None and abs(x) > LIMITS[self.limit].value:
            raise _Problem(f"magnitude must be <= {LIMITS[self.limit].text()}, got {v!r}")
        if self.min is not None and x < self.min:
            raise _Problem(f"must be >= {self.min:g}, got {v!r}"
                           + (" (negative)" if self.min == 0 else ""))
        if self.gt is not None and x <= self.gt:
            raise _Problem(f"must be > {self.gt:g}, got {v!r}")
        if self.max is not None and x > self.max:
            raise _Problem(f"must be <= {self.max:g}, got {v!r}")
        if self.lt is not None and x >= self.lt:
            raise _Problem(f"must be < {self.lt:g}, got {v!r}")
        return x

    def _integer(self, v: Any) -> int:
        if isinstance(v, bool) or not isinstance(v, numbers.Integral):
            if isinstance(v, float) and v.is_integer():
                v = int(v)
            else:
                raise _Problem(f"expected an integer, got {type_name(v)} {short(v)}")
        v = int(v)
        if self.min is not None and v < self.min:
            raise _Problem(f"must be >= {self.min:g}, got {short(v)}")
        if self.limit is not None and v > LIMITS[self.limit].value:
            raise _Problem(f"must be <= {LIMITS[self.limit].text()}, got {short(v)}")
        if self.max is not None and v > self.max:
            raise _Problem(f"must be <= {self.max:g}, got {short(v)}")
        return v

    def _boolean(self, v: Any) -> bool:
        if not isinstance(v, bool):
            raise _Problem(f"expected true or false, got {type_name(v)} {short(v)}")
        return v

    def _choice(self, v: Any) -> Any:
        # an integer choice takes any integer type (numpy's too), never 2.0 or true
        same_type = (isinstance(v, numbers.Integral) if isinstance(self.default, int)
                     else isinstance(v, type(self.default)))
        if same_type and not isinstance(v, bool) and v in self.choices:
            return v
        import difflib

        listed = ", ".join(str(n) for n in self.choices)
        close = (difflib.get_close_matches(v, [str(n) for n in self.choices], n=1, cutoff=0.6)
                 if isinstance(v, str) and len(v) < 100 else [])
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise _Problem(f"unknown value {short(v)}{hint}; choose one of: {listed}")

    def _point(self, v: Any) -> tuple[float, float]:
        if not isinstance(v, (list, tuple)) or len(v) != 2:
            got = f"{len(v)} numbers" if isinstance(v, (list, tuple)) else type_name(v)
            raise _Problem(f"expected a point [x, y], got {got}")
        coordinate = Param(None, "number", 0.0, limit="length_m")
        return (coordinate._number(v[0]), coordinate._number(v[1]))

    # -- for the docs table -----------------------------------------------------------------------
    def bounds_text(self) -> str:
        """The allowed values in words, e.g. ``> 0, <= 10000`` or ``one of a, b``."""
        if self.kind == "choice":
            return "one of " + ", ".join(str(c) for c in self.choices)
        if self.kind == "boolean":
            return "true or false"
        if self.kind == "point":
            return f"[x, y], |x|, |y| <= {LIMITS['length_m'].value:g}"
        out = [f"{op} {v:g}" for op, v in ((">=", self.min), (">", self.gt), ("<", self.lt),
                                           ("<=", self.max)) if v is not None]
        if self.limit is not None:
            signed = self.kind == "number" and self.min is None and self.gt is None
            out.append(f"{'|x| ' if signed else ''}<= {LIMITS[self.limit].value:g}")
        if self.kind == "integer":
            out.insert(0, "integer")
        if self.optional:
            out.append("or null")
        return ", ".join(out)


class _Problem(Exception):
    """What is wrong with a value, before it is known under which name it is reported."""


def param(default: Any, key: str | None, kind: str | None = None, **declaration: Any):
    """A dataclass field with its declaration (:class:`Param`) in its metadata."""
    if kind is None:
        kind = ("boolean" if isinstance(default, bool) else "integer" if isinstance(default, int)
                else "choice" if "choices" in declaration else "number")
    return field(default=default, metadata={"param": Param(key, kind, default, **declaration)})


def declared(cls) -> dict[str, Param]:
    """field name -> Param, for every declared field of a parameter dataclass."""
    return {f.name: f.metadata["param"] for f in fields(cls) if "param" in f.metadata}


def _check_declared(obj, skip: tuple[str, ...] = ()) -> None:
    """Check every declared field of a frozen parameter dataclass; integers given as whole
    floats and points given as lists are stored as the declared type."""
    for name, p in declared(type(obj)).items():
        if name not in skip:
            v = p.check(getattr(obj, name), name)
            if p.kind in ("integer", "point"):
                object.__setattr__(obj, name, v)


def _interval(name: str, v) -> tuple[float, float]:
    try:
        lo, hi = (float(v[0]), float(v[1]))
    except (TypeError, ValueError, IndexError):
        raise ParamError(name, f"must be (lo, hi), got {short(v)}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ParamError(name, f"must be (lo, hi) with lo < hi, got {v!r}")
    return lo, hi


@dataclass(frozen=True)
class SafetyParams:
    """The safety suite of 3.2 (boundary avoidance and non-collision).

    version: 0 off (chapter 2 simulations), 1 scale toward zero (3.2.1), 2 repulsive (3.2.2).
    boundary: the allowed box, ``{"x": (lo, hi), "y": (lo, hi)}`` or ``((xlo, xhi), (ylo, yhi))``
        [m, world], or None (no boundary avoidance). Tables 5 (v1) and 6 (v2).
    boundary_margin: (x, y) radius of effect [m] (one number: both): d of the v1 pseudocode,
        danger_zone of v2.
    boundary_gain: a of [20] (v2). boundary_safety_radius: s of [20] [m].
    noncollision: apply non-collision between neighbours.
    danger_zone [m], safety_radius s [m], noncollision_gain a of [23] (Table 7).
    taper: version 2 only: start the [20]/[23] magnitudes from 0 at the edge of the danger zone
        (ours; the printed law jumps there, and an agent resting near the edge chatters).
    boundary_enabled: False for an agent exempt from boundary avoidance (the thesis' virtual
        drones were not restricted); ``AgentController.step(boundary_on=...)`` overrides it.
    """

    version: int = param(0, "safety.version", "choice", choices=SAFETY_VERSIONS,
                         doc="0 off (chapter 2), 1 scale toward zero (3.2.1), 2 repulsive (3.2.2)")
    boundary: object = None
    boundary_margin: tuple[float, float] | float = param(
        0.3, "safety.boundary.radius_of_effect", unit="m", gt=0.0, limit="length_m",
        doc="radius of effect of the boundary (Table 6: 0.3; Table 5: 0.5); "
            "or {x: .., y: ..}")
    boundary_gain: float = param(0.5, "safety.boundary.gain", min=0.0, limit="gain",
                                 doc="a of [20] (Table 7)")
    boundary_safety_radius: float = param(0.0, "safety.boundary.safety_radius", unit="m",
                                          min=0.0, limit="length_m", doc="s of [20] (Table 7)")
    noncollision: bool = True
    danger_zone: float = param(0.75, "safety.noncollision.danger_zone", unit="m", gt=0.0,
                               limit="length_m", doc="Table 7")
    safety_radius: float = param(0.0, "safety.noncollision.safety_radius", unit="m", min=0.0,
                                 limit="length_m", doc="s of [23] (Table 7), < danger_zone")
    noncollision_gain: float = param(0.6, "safety.noncollision.gain", min=0.0, limit="gain",
                                     doc="a of [23] (Table 7)")
    taper: bool = True
    boundary_enabled: bool = True

    def __post_init__(self) -> None:
        _check_declared(self, skip=("boundary_margin",))
        b = self.boundary
        if b is not None:
            if isinstance(b, Mapping):
                b = (b["x"], b["y"])
            object.__setattr__(self, "boundary", (_interval("boundary", b[0]),
                                                  _interval("boundary", b[1])))
        m = self.boundary_margin
        if isinstance(m, (int, float)):
            m = (m, m)
        margin = declared(SafetyParams)["boundary_margin"]
        m = (margin.check(m[0], "boundary_margin"), margin.check(m[1], "boundary_margin"))
        object.__setattr__(self, "boundary_margin", m)
        if self.safety_radius >= self.danger_zone:
            raise ParamError("safety_radius", f"must be < danger_zone ({self.danger_zone:g} m), "
                                              f"got {self.safety_radius:g}")
        if any(self.boundary_safety_radius >= v for v in m):
            raise ParamError("boundary_safety_radius",
                             f"must be < the radius of effect ({min(m):g} m), "
                             f"got {self.boundary_safety_radius:g}")


@dataclass(frozen=True)
class ControlParams:
    """Every gain and switch of the control law (chapter 2; defaults = Table 2, test 1).

    algorithm: 1 augmented signal J_q shared (2.3), 2 local repulsion (2.4).
    alpha: gradient gain [m/s per unit of normalised gradient]; beta: formation gain [1/s].
    memory: own past samples kept for the least squares (2.2.1, "num saved").
    min_sample_spacing: store a new own sample only after moving this far [m].
    degeneracy_tol: smallest eigenvalue of R^T R below which the estimate is declared
        degenerate (indicator I of [13] = 0) [m^2].
    normalisation: "selective" (2.2.2 as printed: g/|g| if |g| >= norm_threshold else g, the
        default, what flies), "always", "never", or "saturate" (g / max(|g|, norm_threshold):
        continuous, it rests better without delay, but near the target it is a position gain
        of 2 alpha / norm_threshold, which rings with the delays of flight at a large alpha).
    kappa: detection radius [m]; h: half side of the virtual box [m]; rho: repulsion depth in
        squared distance [m^2]; mu: jump-map hysteresis of [12] (switch when
        |J_{3-q}| < mu |J_q|, strict so that it cannot toggle at J = 0; DESIGN writes <=);
        barrier: Table 1 name; signal_scaling: factor (|J|+1)^2 of [17] (used by algorithm 1
        only, as in 2.4).
    barrier_min_distance: the barrier is evaluated at no less than this distance [m]: the
        finite cap as z -> 0. barrier_cap: |B| never exceeds this.
    repulsion_max: algorithm 2's repulsion per obstacle saturates smoothly at this speed [m/s]
        (None: 2 * max_speed). tangential_gain: share of the side-deciding component along the
        face (DESIGN trap (a)).
    max_speed [m/s]: clamp before and after the safety suite.
    formation_switching: "hard" (2.3.2: beta = 0 while any barrier value is non-zero) or "off".
    omega [rad/s]: rotation rate of the rotating circle [24] (0: static formation).
    goal: go-to-point of 3.3 [m, world] or None; goal_gain [1/s].
    safety: SafetyParams.
    """

    algorithm: int = param(2, "algorithm", "choice", choices=ALGORITHMS,
                           doc="1 augmented signal shared (2.3), 2 local repulsion (2.4)")
    alpha: float = param(1.8, "gains.alpha", unit="m/s", min=0.0, limit="gain",
                         doc="gradient gain of [9]/[13]")
    beta: float = param(5.0, "gains.beta", unit="1/s", min=0.0, limit="gain",
                        doc="formation gain of [9]/[13]")
    memory: int = param(5, "memory", unit="samples", min=0, limit="memory",
                        doc="own past samples in the least squares (2.2.1; Table 2 num saved)")
    min_sample_spacing: float = param(0.05, "min_sample_spacing", unit="m", min=0.0,
                                      limit="length_m",
                                      doc="store a new own sample only after moving this far")
    degeneracy_tol: float = param(1e-3, None, unit="m^2", min=0.0)
    normalisation: str = param("selective", "normalisation.strategy", choices=NORMALISATIONS,
                               doc="selective (2.2.2 as printed) flies; saturate is continuous "
                                   "but rings with flight delays at a large alpha; a bare name "
                                   "(normalisation: saturate) works too")
    norm_threshold: float = param(0.1, "normalisation.threshold", gt=0.0, limit="signal",
                                  doc="gradient magnitude of 2.2.2's switch")
    kappa: float = param(1.5, "avoidance.kappa", unit="m", gt=0.0, limit="length_m",
                         doc="detection radius")
    h: float = param(0.4, "avoidance.h", unit="m", gt=0.0, limit="length_m",
                     doc="half-size of the virtual box")
    rho: float = param(0.4, "avoidance.rho", unit="m^2", gt=0.0, limit="area_m2",
                       doc="repulsion depth, in the squared-distance units of z")
    mu: float = param(0.8, "avoidance.mu", gt=0.0, lt=1.0, doc="hysteresis of the jump map [12]")
    barrier: str = param("strongly_scaled_inverse_squared", "avoidance.barrier",
                         choices=BARRIERS, doc="Table 1")
    signal_scaling: bool = param(True, "avoidance.signal_scaling",
                                 doc="the (|J|+1)^2 factor of [17] (algorithm 1)")
    barrier_min_distance: float = param(0.01, None, unit="m", gt=0.0, limit="length_m")
    barrier_cap: float = param(1e9, None, gt=0.0)
    repulsion_max: float | None = param(None, None, "number", unit="m/s", gt=0.0,
                                        limit="speed_mps", optional=True)
    tangential_gain: float = param(1.0, None, min=0.0, limit="gain")
    max_speed: float = param(1.5, "max_speed", unit="m/s", gt=0.0, limit="speed_mps",
                             doc="Table 2 maxVel")
    formation_switching: str = param("hard", None, choices=FORMATION_SWITCHING)
    omega: float = param(0.0, "agents.omega", unit="rad/s", limit="rate_radps",
                         doc="rotating_circle: angular rate of [24]")
    goal: tuple[float, float] | None = param(None, "agents.center", "point", unit="m",
                                             optional=True,
                                             doc="rotating_circle: go-to-point of 3.3 "
                                                 "(null: no such term)")
    goal_gain: float = param(0.5, "agents.center_gain", unit="1/s", min=0.0, limit="gain",
                             doc="gain of that go-to-point term")
    safety: SafetyParams = field(default_factory=SafetyParams)
    compensation: CompensationParams = field(default_factory=lambda: CompensationParams(enabled=False))

    def __post_init__(self) -> None:
        if self.formation_switching is True:
            object.__setattr__(self, "formation_switching", "hard")
        elif self.formation_switching is False:
            object.__setattr__(self, "formation_switching", "off")
        _check_declared(self)
        if self.barrier_min_distance ** 2 >= self.rho:
            raise ParamError("rho", f"must be > barrier_min_distance squared "
                                    f"({self.barrier_min_distance ** 2:g} m^2), got {self.rho:g}")
        if not isinstance(self.safety, SafetyParams):
            raise ParamError("safety", "must be a SafetyParams")
        if not isinstance(self.compensation, CompensationParams):
            raise ParamError("compensation", "must be a CompensationParams")

    @property
    def repulsion_limit(self) -> float:
        """Saturation speed of one obstacle's repulsion (algorithm 2) [m/s]."""
        return 2.0 * self.max_speed if self.repulsion_max is None else self.repulsion_max

    @property
    def barrier_reach(self) -> float:
        """Distance from the barrier set at which B becomes non-zero: sqrt(rho) [m]."""
        return math.sqrt(self.rho)

    def problems(self) -> list[str]:
        """Soft problems: combinations that break a promise of the thesis (not errors)."""
        out = []
        if self.kappa < math.sqrt(2.0) * self.h + self.barrier_reach:
            out.append(
                f"kappa {self.kappa} m < h*sqrt(2) + sqrt(rho) = {math.sqrt(2) * self.h + self.barrier_reach:.3f} m: "
                "the box's barrier is already non-zero at detection, J_q jumps (DESIGN trap (b))")
        return out
