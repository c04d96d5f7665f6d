"""The launcher's live view of a flying swarm: a redrawn table on a TTY, plain lines otherwise.

Pure rendering (rows in, text out) so that it is tested without a terminal; `LiveDisplay`
only decides how to put the text on the screen.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from typing import TextIO


@dataclass(frozen=True)
class AgentView:
    """What the launcher knows about one agent at one moment (from the mesh).

    distance_m: horizontal distance from the agent to the target [m, world frame];
    loop_hz: the agent's control-loop rate as it reports it, or as observed from its
    state messages when it does not; age_s: time since its last state message arrived
    (local clock).
    """

    agent_id: str
    phase: str = "?"
    modes: str = ""
    distance_m: float | None = None
    neighbours: int | None = None
    loop_hz: float | None = None
    age_s: float | None = None
    alive: bool = True
    gone: str = ""      # how its process ended, once it has (e.g. "killed by SIGKILL")


@dataclass(frozen=True)
class SwarmView:
    """The swarm as a whole: mission time [s since start command, None before],
    centroid error [m] and centroid speed [m/s]."""

    stage: str
    mission_s: float | None
    centroid_error_m: float | None
    centroid_speed_mps: float | None
    tolerance_m: float | None


def _fmt(value: float | int | None, spec: str, missing: str = "-") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return missing
    return format(value, spec)


COLUMNS = ("agent", "phase", "modes", "dist m", "nbrs", "loop Hz", "age s")


def render_table(agents: list[AgentView], swarm: SwarmView) -> list[str]:
    """Fixed-width table lines: one header line for the swarm, column titles, one row each."""
    head = (
        f"{swarm.stage:<10} t={_fmt(swarm.mission_s, '6.1f', '     -')} s  "
        f"centroid error {_fmt(swarm.centroid_error_m, '.2f')} m"
        f" (tolerance {_fmt(swarm.tolerance_m, '.2f')})  "
        f"speed {_fmt(swarm.centroid_speed_mps, '.2f')} m/s"
    )
    rows = []
    for a in agents:
        if a.alive:
            rows.append((a.agent_id, a.phase, a.modes or "-", _fmt(a.distance_m, ".2f"),
                         _fmt(a.neighbours, "d"), _fmt(a.loop_hz, ".1f"), _fmt(a.age_s, ".1f")))
        else:  # its last state is history: the row says what ended it, not stale numbers
            rows.append((a.agent_id, f"gone: {a.gone or 'exited'} (last {a.phase})", "-", "-", "-", "-", "-"))
    widths = [max(len(COLUMNS[i]), *(len(r[i]) for r in rows)) if rows else len(COLUMNS[i])
              for i in range(len(COLUMNS))]
    line = lambda cells: "  ".join(c.ljust(w) for c, w in zip(cells, widths)).rstrip()  # noqa: E731
    out = [head, line(COLUMNS), *(line(r) for r in rows)]
    legend = id_legend(agents)
    return out + [legend] if legend else out


def id_legend(agents: list[AgentView]) -> str:
    """What the marks after an agent id mean, when any is shown ("" when none is)."""
    marks = []
    if any("*" in a.agent_id for a in agents):
        marks.append("* posed by the virtual OptiTrack")
    if any("^" in a.agent_id for a in agents):
        marks.append("^ flies PX4 SITL")
    return "  ".join(marks)


def render_line(agents: list[AgentView], swarm: SwarmView) -> str:
    """One log line for a non-TTY (journal, CI): swarm state then
    `id:phase/d=dist/n=nbrs/rate[/modes=...]` per agent, `id:gone(how,last-phase)` once its
    process has ended."""
    parts = [
        f"[swarm] {swarm.stage} t={_fmt(swarm.mission_s, '.1f')}s"
        f" err={_fmt(swarm.centroid_error_m, '.2f')}m"
        f" v={_fmt(swarm.centroid_speed_mps, '.2f')}m/s"
    ]
    for a in agents:
        if not a.alive:
            gone = (a.gone or "exited").replace(" ", "-")
            parts.append(f"{a.agent_id}:gone({gone},last-{a.phase})")
            continue
        modes = f"/modes={a.modes.replace(' ', ',')}" if a.modes else ""
        parts.append(
            f"{a.agent_id}:{a.phase}/d={_fmt(a.distance_m, '.2f')}"
            f"/n={_fmt(a.neighbours, 'd')}/{_fmt(a.loop_hz, '.0f')}Hz{modes}"
        )
    return " ".join(parts)


class LiveDisplay:
    """Redraws the table in place on a TTY; prints a plain line every `line_period_s`
    otherwise. Writes to stderr by default so that `--json` keeps stdout clean."""

    def __init__(self, stream: TextIO | None = None, tty: bool | None = None,
                 line_period_s: float = 2.0) -> None:
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.line_period_s = line_period_s
        self._drawn = 0
        self._last_line_at: float | None = None

    def update(self, now: float, agents: list[AgentView], swarm: SwarmView) -> None:
        if self.tty:
            lines = render_table(agents, swarm)
            out = []
            if self._drawn:
                out.append(f"\x1b[{self._drawn}F")  # cursor up to the first line drawn
            out.extend(f"\x1b[2K{line}\n" for line in lines)
            self.stream.write("".join(out))
            self.stream.flush()
            self._drawn = len(lines)
        elif self._last_line_at is None or now - self._last_line_at >= self.line_period_s:
            self.stream.write(render_line(agents, swarm) + "\n")
            self.stream.flush()
            self._last_line_at = now

    def message(self, text: str) -> None:
        """A one-off line that must stay on screen (it ends the in-place table)."""
        self.stream.write(text + "\n")
        self.stream.flush()
        self._drawn = 0
