"""What a run of ``companion sim`` will cost, estimated before anything is allocated.

The engine steps every agent of every trial at once, so its arrays scale with the batch:
  - per agent and trial: the delay compensation's command history (one entry per step of its
    span) and its estimator's grid of candidate dead times, the law's state, the dynamics' rings;
  - per pair of agents and trial: the neighbour views and masks (N, N, T), the pair distances
    of the separation metric, and, on a lossy or range graph, the last message of every sender;
  - per obstacle, agent and trial: the relative positions, modes and box frames;
  - the recording, capped by the engine's RECORD_BUDGET (it decimates beyond it).
The coefficients are bytes per element of those shapes, measured with tracemalloc on the
batched engine and rounded up; the time (per step: agents x trials, pairs x trials, and each
agent's least squares over its N neighbours, N^3 x trials) is a rough figure of the same kind,
for a refusal of runs that would take days, not for planning.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

GIB = 1 << 30
DEFAULT_MAX_MEMORY = 4 * GIB  # a quarter of a small lab workstation
DEFAULT_MAX_TIME_S = 24 * 3600.0  # a day: longer is a mistake in the file or the flags

_BASE = 16 << 20  # the interpreter's and the engine's own tables, whatever the batch [B]
_PER_AGENT_TRIAL = 1536  # law state, dynamics, messages, metrics [B]
_PER_GRID = 240  # compensation estimator, per candidate dead time [B]
_PER_HISTORY = 112  # compensation command history, per entry [B]
_PER_PAIR = 48  # views, masks, pair distances, per (sender, receiver, trial) [B]
_PER_PAIR_LOSSY = 96  # the last message kept per sender on a lossy or range graph [B]
_PER_OBSTACLE = 80  # per (obstacle, agent, trial) [B]
_PER_RECORDED = 48  # recorded position, its transposed copy and the centroid [B]

_STEP_S = 1e-3  # per step, whatever the batch [s]
_AGENT_TRIAL_S = 2e-6  # per agent and trial and step [s]
_PAIR_S = 0.2e-6  # per pair and trial and step [s]
# each agent's least squares over its neighbours is a solve over N rows: N^3 per trial and step
_SOLVE_S = 7e-9
_OBSTACLE_S = 0.5e-6  # per obstacle, agent and trial and step [s]
_PER_AGENT_ENGINE_S = 300e-6  # one AgentController step, per agent and trial [s]


@dataclass(frozen=True)
class Estimate:
    bytes: int
    seconds: float
    parts: dict  # name -> bytes

    def text(self) -> str:
        top = sorted(self.parts.items(), key=lambda kv: -kv[1])[:3]
        return (f"about {fmt_bytes(self.bytes)} and {fmt_seconds(self.seconds)} "
                f"(largest: {', '.join(f'{k} {fmt_bytes(v)}' for k, v in top)})")


def fmt_bytes(n: float) -> str:
    for unit, size in (("GiB", GIB), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{int(n)} B"


def fmt_seconds(s: float) -> str:
    if s >= 86400:
        return f"{s / 86400:.3g} d"
    if s >= 3600:
        return f"{s / 3600:.3g} h"
    if s >= 60:
        return f"{s / 60:.3g} min"
    return f"{s:.2g} s"


def parse_bytes(text: str) -> int:
    """'4G', '512M', '1.5GiB', '2e9' -> bytes (ValueError when it is none of those)."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([kKmMgGtT]?)(i?[bB])?\s*", text)
    if not m:
        raise ValueError(f"expected a size like 4G or 512M, got {text!r}")
    scale = {"": 1, "k": 1 << 10, "m": 1 << 20, "g": GIB, "t": 1 << 40}[m.group(2).lower()]
    value = float(m.group(1)) * scale
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"must be a positive size, got {text!r}")
    return int(value)


def estimate(scenario, *, trials: int, steps: int, engine: str = "batched") -> Estimate:
    """The memory [B] and wall time [s] of simulating ``scenario`` (a validated Scenario)."""
    from companion.control.delay import CompensationParams
    from companion.sim.engine import RECORD_BUDGET

    n, t, m = scenario.agents.count, trials, len(scenario.obstacles)
    dt = scenario.sim.dt
    nt = n * t
    per_nt = _PER_AGENT_TRIAL
    comp = scenario.compensation
    if comp.enabled:
        grid = comp.max_delay_s / CompensationParams.resolution_s + 1  # candidate dead times
        history = math.ceil((comp.max_delay_s + dt) / dt) + 2
        per_nt += _PER_GRID * grid + _PER_HISTORY * history
    d = scenario.dynamics
    ring = (d.delay_s + 2 * d.jitter_s + d.sensing_delay_s) / dt + scenario.comms.delay_steps
    per_nt += 8 * 7 * ring + 8 * 3 * scenario.memory
    lossy = scenario.comms.graph != "all_to_all" or scenario.comms.drop_rate > 0
    parts = {
        "base": _BASE,
        "agents x trials": nt * per_nt,
        "pairs x trials": n * n * t * (_PER_PAIR + (_PER_PAIR_LOSSY if lossy else 0)) + n * n * 24,
        "obstacles x agents x trials": m * nt * _PER_OBSTACLE,
        "recording": _PER_RECORDED * min(RECORD_BUDGET + 2 * nt, (steps + 1) * nt),
    }
    if engine == "per_agent":
        parts["agents x trials"] *= 2
    total = int(sum(parts.values()) * 1.1)
    per_step = (_STEP_S + nt * _AGENT_TRIAL_S + n * n * t * _PAIR_S + n ** 3 * t * _SOLVE_S
                + m * nt * _OBSTACLE_S)
    if engine == "per_agent":
        per_step += nt * _PER_AGENT_ENGINE_S
    return Estimate(bytes=total, seconds=steps * per_step, parts=parts)
