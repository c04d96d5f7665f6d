"""Parameters of the control law (Table 2, Table 7) as frozen, validated dataclasses.

Units: metres, seconds, radians. ``rho`` is in the units of z, a SQUARED distance [m^2]
(2.3.3): the repulsion reaches sqrt(rho) metres from the barrier set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

from companion.control.delay import CompensationParams

ALGORITHMS = (1, 2)
NORMALISATIONS = ("selective", "always", "never", "saturate")
FORMATION_SWITCHING = ("hard", "off")
SAFETY_VERSIONS = (0, 1, 2)


def _positive(name: str, value: float, *, allow_zero: bool = False) -> None:
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if value < 0 or (value == 0 and not allow_zero):
        raise ValueError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {value!r}")


def _interval(name: str, v) -> tuple[float, float]:
    lo, hi = (float(v[0]), float(v[1]))
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"{name} must be (lo, hi) with lo < hi, got {v!r}")
    return lo, hi


@dataclass(frozen=True)
class SafetyParams:
    """The safety suite of 3.2 (boundary avoidance and non-collision).

    version: 0 off (chapter 2 simulations), 1 scale toward zero (3.2.1), 2 repulsive (3.2.2).
    boundary: the allowed box, ``{"x": (lo, hi), "y": (lo, hi)}`` or ``((xlo, xhi), (ylo, yhi))``
        [m, world], or None (no boundary avoidance). Tables 5 (v1) and 6 (v2).
    boundary_margin: (x, y) radius of effect [m]: d of the v1 pseudocode, danger_zone of v2.
    boundary_gain: a of [20] (v2). boundary_safety_radius: s of [20] [m].
    noncollision: apply non-collision between neighbours.
    danger_zone [m], safety_radius s [m], noncollision_gain a of [23] (Table 7).
    taper: version 2 only: start the [20]/[23] magnitudes from 0 at the edge of the danger zone
        (ours; the printed law jumps there, and an agent resting near the edge chatters).
    boundary_enabled: False for an agent exempt from boundary avoidance (the thesis' virtual
        drones were not restricted); ``AgentController.step(boundary_on=...)`` overrides it.
    """

    version: int = 0
    boundary: object = None
    boundary_margin: tuple[float, float] = (0.3, 0.3)
    boundary_gain: float = 0.5
    boundary_safety_radius: float = 0.0
    noncollision: bool = True
    danger_zone: float = 0.75
    safety_radius: float = 0.0
    noncollision_gain: float = 0.6
    taper: bool = True
    boundary_enabled: bool = True

    def __post_init__(self) -> None:
        if self.version not in SAFETY_VERSIONS:
            raise ValueError(f"safety version must be 0, 1 or 2, got {self.version!r}")
        b = self.boundary
        if b is not None:
            if isinstance(b, Mapping):
                b = (b["x"], b["y"])
            object.__setattr__(self, "boundary", (_interval("boundary x", b[0]), _interval("boundary y", b[1])))
        m = self.boundary_margin
        if isinstance(m, (int, float)):
            m = (m, m)
        m = (float(m[0]), float(m[1]))
        for v in m:
            _positive("boundary_margin", v)
        object.__setattr__(self, "boundary_margin", m)
        _positive("boundary_gain", self.boundary_gain, allow_zero=True)
        _positive("boundary_safety_radius", self.boundary_safety_radius, allow_zero=True)
        _positive("danger_zone", self.danger_zone)
        _positive("safety_radius", self.safety_radius, allow_zero=True)
        _positive("noncollision_gain", self.noncollision_gain, allow_zero=True)
        if self.safety_radius >= self.danger_zone:
            raise ValueError(f"safety_radius ({self.safety_radius}) must be < danger_zone ({self.danger_zone})")
        if any(self.boundary_safety_radius >= v for v in m):
            raise ValueError("boundary_safety_radius must be < boundary_margin")


@dataclass(frozen=True)
class ControlParams:
    """Every gain and switch of the control law (chapter 2; defaults = Table 2, test 1).

    algorithm: 1 augmented signal J_q shared (2.3), 2 local repulsion (2.4).
    alpha: gradient gain [m/s per unit of normalised gradient]; beta: formation gain [1/s].
    memory: own past samples kept for the least squares (2.2.1, "num saved").
    min_sample_spacing: store a new own sample only after moving this far [m].
    degeneracy_tol: smallest eigenvalue of R^T R below which the estimate is declared
        degenerate (indicator I of [13] = 0) [m^2].
    normalisation: "selective" (2.2.2: g/|g| if |g| >= norm_threshold else g), "always",
        "never", or "saturate" (g / max(|g|, norm_threshold): continuous). Default "saturate",
        by the numbers: thesis test 1, algorithm 2, 1000 trials: 1000 at rest on the target with
        saturate, 994 with selective (the other 6 chatter on the discontinuity); algorithm 1,
        20 trials: 20 vs 16; lab (shape [16]): 10/10 vs 0/10 at rest.
    kappa: detection radius [m]; h: half side of the virtual box [m]; rho: repulsion depth in
        squared distance [m^2]; mu: jump-map hysteresis of [12] (switch when
        |J_{3-q}| < mu |J_q|, strict so that it cannot toggle at J = 0; DESIGN writes <=); barrier: Table 1 name; signal_scaling: factor (|J|+1)^2 of [17]
        (used by algorithm 1 only, as in 2.4).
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

    algorithm: int = 2
    alpha: float = 1.8
    beta: float = 5.0
    memory: int = 5
    min_sample_spacing: float = 0.05
    degeneracy_tol: float = 1e-3
    normalisation: str = "saturate"
    norm_threshold: float = 0.1
    kappa: float = 1.5
    h: float = 0.4
    rho: float = 0.4
    mu: float = 0.8
    barrier: str = "strongly_scaled_inverse_squared"
    signal_scaling: bool = True
    barrier_min_distance: float = 0.01
    barrier_cap: float = 1e9
    repulsion_max: float | None = None
    tangential_gain: float = 1.0
    max_speed: float = 1.5
    formation_switching: str = "hard"
    omega: float = 0.0
    goal: tuple[float, float] | None = None
    goal_gain: float = 0.5
    safety: SafetyParams = field(default_factory=SafetyParams)
    compensation: CompensationParams = field(default_factory=lambda: CompensationParams(enabled=False))

    def __post_init__(self) -> None:
        from companion.control.barriers import BARRIER_FUNCTIONS

        if self.algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm must be 1 or 2, got {self.algorithm!r}")
        if self.normalisation not in NORMALISATIONS:
            raise ValueError(f"normalisation must be one of {NORMALISATIONS}, got {self.normalisation!r}")
        if self.formation_switching is True:
            object.__setattr__(self, "formation_switching", "hard")
        elif self.formation_switching is False:
            object.__setattr__(self, "formation_switching", "off")
        if self.formation_switching not in FORMATION_SWITCHING:
            raise ValueError(f"formation_switching must be one of {FORMATION_SWITCHING}")
        if self.barrier not in BARRIER_FUNCTIONS:
            raise ValueError(f"barrier {self.barrier!r} is not a Table 1 name; known: {', '.join(BARRIER_FUNCTIONS)}")
        if not isinstance(self.memory, int) or self.memory < 0:
            raise ValueError(f"memory must be an integer >= 0, got {self.memory!r}")
        for name in ("alpha", "beta", "min_sample_spacing", "degeneracy_tol", "goal_gain"):
            _positive(name, getattr(self, name), allow_zero=True)
        for name in ("norm_threshold", "kappa", "h", "rho", "mu", "barrier_min_distance",
                     "barrier_cap", "max_speed"):
            _positive(name, getattr(self, name))
        _positive("tangential_gain", self.tangential_gain, allow_zero=True)
        if self.repulsion_max is not None:
            _positive("repulsion_max", self.repulsion_max)
        if not math.isfinite(self.omega):
            raise ValueError("omega must be finite")
        if not self.mu < 1.0:
            raise ValueError(f"mu must be in (0, 1) (hysteresis of [12]), got {self.mu}")
        if self.barrier_min_distance ** 2 >= self.rho:
            raise ValueError("barrier_min_distance must be below sqrt(rho)")
        if self.goal is not None:
            object.__setattr__(self, "goal", (float(self.goal[0]), float(self.goal[1])))
            if not all(map(math.isfinite, self.goal)):
                raise ValueError(f"goal must be 2 finite numbers [m], got {self.goal!r}")
        if not isinstance(self.safety, SafetyParams):
            raise ValueError("safety must be a SafetyParams")
        if not isinstance(self.compensation, CompensationParams):
            raise ValueError("compensation must be a CompensationParams")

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
