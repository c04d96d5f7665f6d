"""Upper bounds on every number that means memory or time, and a YAML loader that cannot grow.

A scenario or a drone config is written by hand and may come from anywhere: a typo of three
zeros must give one line ``FILE: KEY: PROBLEM`` at load, not an hour of swapping. The limits
are far above anything a lab flies or simulates, so they only ever stop a mistake. They are
written down once, here: the loaders check against them and their messages quote them.

``load_yaml(text)`` is ``yaml.safe_load`` with aliases capped (``*name``: one short line may
expand to gigabytes) and nesting capped, both checked on the parser's events before anything
is built (with libyaml when installed: the pure-Python parser is slow near the limits); files
are read through ``read_text``, which stops at :data:`MAX_FILE_BYTES` (a device file or a log
never ends).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml


@dataclass(frozen=True)
class Limit:
    value: float
    unit: str
    why: str

    def text(self) -> str:
        v = f"{self.value:g}" if isinstance(self.value, float) else f"{self.value}"
        return f"{v}{' ' + self.unit if self.unit else ''} ({self.why})"


# THE limits. Keys are referred to by the loaders; ``python -m companion.limits`` prints them.
LIMITS: dict[str, Limit] = {
    "agents": Limit(1024, "agents", "the simulator's message arrays grow with agents squared"),
    "trials": Limit(100_000, "trials", "every trial is stepped at once"),
    "steps": Limit(10_000_000, "steps", "sim.duration / sim.dt steps per trial"),
    "obstacles": Limit(1024, "obstacles", "every agent senses every obstacle each step"),
    "memory": Limit(1000, "samples", "each agent keeps this many own samples per trial"),
    "length_m": Limit(1.0e4, "m", "positions and sizes; squared they must stay finite"),
    "area_m2": Limit(1.0e8, "m^2", "squared distances, such as avoidance.rho"),
    "speed_mps": Limit(1.0e3, "m/s", "no airframe flies faster"),
    "accel_mps2": Limit(1.0e3, "m/s^2", "no airframe brakes harder"),
    "gain": Limit(1.0e4, "", "a larger gain is a step response faster than any control period"),
    "rate_radps": Limit(1.0e3, "rad/s", "a formation turning faster than the control loop"),
    "signal": Limit(1.0e6, "", "signal scale: J times (|J| + 1)^2 must stay finite"),
    "period_s": Limit(1.0e6, "s", "a reference lap longer than any run"),
    "timeout_s": Limit(86_400.0, "s", "a day; a longer wait is a mistake"),
    "members": Limit(1024, "members", "the swarm's slots"),
    "list_items": Limit(1024, "entries", "a list in a drone config, at most one per slot"),
    "text_chars": Limit(10_000, "characters", "free text such as description"),
}

MAX_FILE_BYTES = 256 << 10  # a scenario with every limit reached is a fraction of this
MAX_YAML_DEPTH = 32  # nesting of mappings and lists; the files use four or five levels
MAX_YAML_NODES = 25_000  # values, aliases expanded; a scenario at every limit has some 16000


def limit(name: str) -> Limit:
    return LIMITS[name]


# libyaml when it is installed: the pure-Python parser takes seconds for a file near the limit
_Loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def _refuse(problem: str, mark) -> yaml.YAMLError:
    return yaml.composer.ComposerError(None, None, problem, mark)


def _check_events(text: str) -> None:
    """Walk the parser's events (nothing is built yet) and refuse, at the first event that
    crosses a limit: nesting deeper than MAX_YAML_DEPTH, more than MAX_YAML_NODES values with
    every alias (``*name``) counted as a copy of its anchor's whole tree, or an alias inside
    the value it refers to. ``yaml.safe_dump`` writes aliases for shared values, so a small
    one is fine; an "alias bomb" expands a few lines to gigabytes and is not."""
    anchors: dict[str, int | None] = {}  # anchor -> expanded size (None while still open)
    stack: list[list] = []  # [expanded size so far, anchor] of every open collection
    total = 0
    for ev in yaml.parse(text, Loader=_Loader):
        if isinstance(ev, (yaml.SequenceStartEvent, yaml.MappingStartEvent)):
            if len(stack) >= MAX_YAML_DEPTH:
                raise _refuse(f"nested deeper than {MAX_YAML_DEPTH} levels", ev.start_mark)
            stack.append([1, ev.anchor])
            if ev.anchor:
                anchors[ev.anchor] = None
            add = 1
        elif isinstance(ev, (yaml.SequenceEndEvent, yaml.MappingEndEvent)):
            size, anchor = stack.pop()
            if anchor:
                anchors[anchor] = size
            if stack:
                stack[-1][0] += size
            continue
        elif isinstance(ev, yaml.ScalarEvent):
            if ev.anchor:
                anchors[ev.anchor] = 1
            add = 1
        elif isinstance(ev, yaml.AliasEvent):
            if ev.anchor in anchors and anchors[ev.anchor] is None:
                raise _refuse(f"alias *{ev.anchor} refers to its own enclosing value", ev.start_mark)
            add = anchors.get(ev.anchor) or 1  # an undefined one: the loader names it
        else:
            continue
        total += add
        if total > MAX_YAML_NODES:
            raise _refuse(f"expands to more than {MAX_YAML_NODES} values (aliases count as "
                          "copies of what they refer to)", ev.start_mark)
        if stack and not isinstance(ev, (yaml.SequenceStartEvent, yaml.MappingStartEvent)):
            stack[-1][0] += add


class YamlTooBig(ValueError):
    """A number or string the YAML constructor itself cannot turn into a value."""


def load_yaml(text: str) -> Any:
    """``yaml.safe_load`` with aliases capped, with bounded nesting. Raises ``yaml.YAMLError``, or
    ``YamlTooBig`` for a literal Python refuses to convert (an integer of thousands of digits)."""
    _check_events(text)
    try:
        return yaml.load(text, Loader=_Loader)
    except (ValueError, OverflowError, RecursionError) as exc:
        if isinstance(exc, yaml.YAMLError):
            raise
        raise YamlTooBig(" ".join(str(exc).split())[:200]) from None


def read_text(file: str | os.PathLike[str]) -> str:
    """The file's text, refusing (ValueError) more than MAX_FILE_BYTES. OSError and
    UnicodeDecodeError pass through for the caller to name."""
    with Path(file).open("rb") as f:
        data = f.read(MAX_FILE_BYTES + 1)
    if len(data) > MAX_FILE_BYTES:
        raise ValueError(f"larger than {MAX_FILE_BYTES} bytes, the limit of a hand-written file")
    return data.decode("utf-8")


def type_name(v: Any) -> str:
    """What a YAML value is, in words, for error messages ("a list", "null")."""
    if v is None:
        return "null"
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "a list", dict: "a mapping"}.get(type(v), type(v).__name__)


def short(v: Any, width: int = 60) -> str:
    """repr(v) cut to ``width`` characters, for error messages about arbitrary input."""
    if isinstance(v, (list, dict, tuple)) and len(v) > 20:
        return f"{type(v).__name__} of {len(v)} items"
    r = repr(v)
    return r if len(r) <= width else r[: width - 3] + "..."


if __name__ == "__main__":  # python -m companion.limits
    for k, lim in LIMITS.items():
        print(f"{k:12s} <= {lim.text()}")
    print(f"{'file':12s} <= {MAX_FILE_BYTES} bytes; YAML nesting <= {MAX_YAML_DEPTH}, "
          f"<= {MAX_YAML_NODES} values with aliases expanded")
