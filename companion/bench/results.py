"""The shapes a benchmark reports: measurements with units and percentiles, and targets.

A `Measurement` is one named quantity with its unit, summarised over its repeats (median and
percentiles; n = 1 when it was measured once). A `Target` names a measurement, the statistic
of it that is judged (median, p99, ...), a comparison and a threshold, and says whether it was
met and by how much. A `BenchmarkResult` groups what one benchmark produced, or says why it
was not measured (a piece not landed yet, an error) rather than inventing a number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Literal

import numpy as np

PERCENTILES = (5, 25, 50, 75, 90, 99)


class NotReady(RuntimeError):
    """The piece a benchmark measures exists but cannot be measured yet (the message says why)."""


@dataclass(frozen=True)
class Measurement:
    """One quantity: `samples` are the repeats, in `unit`."""

    key: str  # stable dotted name, e.g. "control_tick.alg2.obstacles3.agents6"
    unit: str  # "us", "ms", "trials/s", "x", "m", "MB", "B", "msg/s", "B/s", "%", "agents"
    samples: tuple[float, ...]
    description: str = ""

    @staticmethod
    def of(key: str, unit: str, samples: Iterable[float], description: str = "") -> "Measurement":
        values = tuple(float(s) for s in samples)
        if not values:
            raise ValueError(f"measurement {key!r} has no samples")
        return Measurement(key, unit, values, description)

    def stat(self, name: str) -> float:
        """median | mean | min | max | pNN (e.g. p99) | value (the median, for n = 1)."""
        a = np.asarray(self.samples, dtype=float)
        if name in ("median", "value", "p50"):
            return float(np.median(a))
        if name == "mean":
            return float(a.mean())
        if name == "min":
            return float(a.min())
        if name == "max":
            return float(a.max())
        if name.startswith("p") and name[1:].replace(".", "", 1).isdigit():
            return float(np.percentile(a, float(name[1:])))
        raise ValueError(f"unknown statistic {name!r}")

    def to_json(self) -> dict[str, Any]:
        a = np.asarray(self.samples, dtype=float)
        out: dict[str, Any] = {
            "unit": self.unit,
            "n": int(a.size),
            "median": _finite(np.median(a)),
            "mean": _finite(a.mean()),
            "min": _finite(a.min()),
            "max": _finite(a.max()),
        }
        for p in PERCENTILES:
            out[f"p{p}"] = _finite(np.percentile(a, p))
        if self.description:
            out["description"] = self.description
        return out


def _finite(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass(frozen=True)
class Target:
    """`measurement`'s `statistic` must be `op` `threshold` (same unit as the measurement)."""

    label: str  # what a reader of the README table sees, e.g. "control tick, 6 agents, 3 obst."
    measurement: str
    statistic: str
    op: Literal["<=", ">="]
    threshold: float
    unit: str  # of the threshold; must be the measurement's unit


@dataclass
class TargetOutcome:
    label: str
    measurement: str
    statistic: str
    op: str
    threshold: float
    unit: str
    measured: float | None
    met: bool | None  # None: not measured
    verdict: str  # "met (4.1x headroom)", "missed by 12 us (24 %)", "not measured: ..."

    def to_json(self) -> dict[str, Any]:
        return dict(self.__dict__)


def judge(target: Target, measurements: dict[str, Measurement], why_missing: str = "") -> TargetOutcome:
    m = measurements.get(target.measurement)
    if m is None:
        reason = why_missing or f"no measurement {target.measurement!r}"
        return TargetOutcome(target.label, target.measurement, target.statistic, target.op,
                             target.threshold, target.unit, None, None, f"not measured: {reason}")
    if m.unit != target.unit:
        raise ValueError(f"target {target.label!r} is in {target.unit!r} but {m.key} is in {m.unit!r}")
    value = m.stat(target.statistic)
    if not math.isfinite(value):
        return TargetOutcome(target.label, target.measurement, target.statistic, target.op,
                             target.threshold, m.unit, None, None, "not measured: non-finite value")
    met = value <= target.threshold if target.op == "<=" else value >= target.threshold
    gap = abs(value - target.threshold)
    if met:
        if target.op == "<=" and value > 0:
            verdict = f"met ({target.threshold / value:.3g}x headroom)"
        elif target.op == ">=" and target.threshold > 0:
            verdict = f"met ({value / target.threshold:.3g}x the target)"
        else:
            verdict = "met"
    else:
        rel = f" ({100.0 * gap / abs(target.threshold):.0f} %)" if target.threshold else ""
        verdict = f"missed by {format_value(gap, m.unit)}{rel}"
    return TargetOutcome(target.label, target.measurement, target.statistic, target.op,
                         target.threshold, m.unit, value, met, verdict)


def _number(value: float) -> str:
    a = abs(value)
    if a != 0 and (a < 1e-3 or a >= 1e6):
        return f"{value:.2e}"
    if a >= 100:
        return f"{value:.0f}"
    if a >= 10:
        return f"{value:.1f}"
    return f"{value:.3g}"


def format_value(value: float | None, unit: str) -> str:
    if value is None or not math.isfinite(value):
        return "n/a"
    a = abs(value)
    if a != 0 and (a < 1e-3 or a >= 1e6):
        text = f"{value:.2e}"
    elif a >= 100:
        text = f"{value:.0f}"
    elif a >= 10:
        text = f"{value:.1f}"
    else:
        text = f"{value:.3g}"
    return f"{text} {unit}".strip() if unit != "x" else f"{text}x"


@dataclass
class BenchmarkResult:
    """What one benchmark produced. status: ok | skipped (cannot run yet: reason) | error."""

    name: str
    status: Literal["ok", "skipped", "error"] = "ok"
    reason: str = ""
    measurements: list[Measurement] = field(default_factory=list)
    targets: list[Target] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    profile: list[str] = field(default_factory=list)  # top entries of a profile, when one was taken
    facts: dict[str, Any] = field(default_factory=dict)  # parameters the run used
    # measurements without a target worth a README row: see info_rows
    info: list[tuple[str, Any, str]] = field(default_factory=list)
    duration_s: float = 0.0

    def add(self, key: str, unit: str, samples: Iterable[float], description: str = "") -> Measurement:
        m = Measurement.of(key, unit, samples, description)
        self.measurements.append(m)
        return m

    def outcomes(self) -> list[TargetOutcome]:
        by_key = {m.key: m for m in self.measurements}
        why = self.reason if self.status != "ok" else ""
        return [judge(t, by_key, why) for t in self.targets]

    def info_rows(self) -> list[dict[str, str]]:
        """README rows without a target. An info entry is (label, key or keys, statistics):
        several keys give "a / b / c unit" (e.g. growth with swarm size); statistics may be
        "median,p99" to show both."""
        by_key = {m.key: m for m in self.measurements}
        rows = []
        for label, keys, stats in self.info:
            keys = [keys] if isinstance(keys, str) else list(keys)
            ms = [by_key[k] for k in keys if k in by_key]
            if not ms:
                continue
            parts = []
            for stat in stats.split(","):
                values = " / ".join(_number(m.stat(stat)) for m in ms)
                unit = ms[0].unit
                text = f"{values}x" if unit == "x" else f"{values} {unit}"
                parts.append(text if stat in ("median", "value") else f"{text} ({stat})")
            rows.append({"label": label, "measurements": ",".join(keys), "statistic": stats,
                         "measured": ", ".join(parts)})
        return rows

    def to_json(self) -> dict[str, Any]:
        return {
            "status": self.status,
            "reason": self.reason,
            "duration_s": round(self.duration_s, 3),
            "facts": self.facts,
            "measurements": {m.key: m.to_json() for m in self.measurements},
            "targets": [o.to_json() for o in self.outcomes()],
            "info_rows": self.info_rows(),
            "notes": self.notes,
            "profile": self.profile,
        }
