"""Upper bounds on every number that means memory or time, and a YAML loader that cannot grow.

A scenario or a drone config is written by hand and may come from anywhere: a typo of three
zeros must give one line ``FILE: KEY: PROBLEM`` at load, not an hour of swapping. The limits
are far above anything a lab flies or simulates, so they only ever stop a mistake. They are
written down once, here: the loaders check against them and their messages quote them.

``load_yaml(text)`` is ``yaml.safe_load`` with aliases capped (``*name``: one short line may
expand to gigabytes) and with a cap on nesting depth (the parser recurses); files are read through
``read_text`` which stops at :data:`MAX_FILE_BYTES` (a device file or a log never ends).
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

MAX_FILE_BYTES = 1 << 20  # a scenario with every limit reached is far smaller
MAX_YAML_DEPTH = 32  # nesting of mappings and lists; the files use four or five levels
MAX_YAML_NODES = 100_000  # values in a document, aliases expanded; at every limit far fewer


def limit(name: str) -> Limit:
    return LIMITS[name]


class _BoundedLoader(yaml.SafeLoader):
    """SafeLoader that bounds what aliases can expand to, and the nesting, before anything is
    constructed. An alias (``*name``) is allowed (``yaml.safe_dump`` writes them for shared
    values) but counts as a copy of its anchor's whole tree: when the document, so expanded,
    has more than MAX_YAML_NODES values, or an alias refers to its own enclosing node, it is
    refused. Every later walk (the parser, a ``str()`` in an error) is then bounded too."""

    def compose_node(self, parent, index):  # noqa: D102 (PyYAML's hook)
        sizes = self.__dict__.setdefault("_sizes", {})
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            node = self.anchors.get(event.anchor)
            if node is not None and id(node) not in sizes:
                raise yaml.composer.ComposerError(
                    None, None, f"alias *{event.anchor} refers to its own enclosing value",
                    event.start_mark)
            return super().compose_node(parent, index)
        depth = getattr(self, "_depth", 0)
        if depth >= MAX_YAML_DEPTH:
            raise yaml.composer.ComposerError(
                None, None, f"nested deeper than {MAX_YAML_DEPTH} levels", self.peek_event().start_mark)
        self._depth = depth + 1
        start = self.peek_event().start_mark
        try:
            node = super().compose_node(parent, index)
        finally:
            self._depth = depth
        if isinstance(node, yaml.SequenceNode):
            size = 1 + sum(sizes.get(id(c), 1) for c in node.value)
        elif isinstance(node, yaml.MappingNode):
            size = 1 + sum(sizes.get(id(k), 1) + sizes.get(id(v), 1) for k, v in node.value)
        else:
            size = 1
        if size > MAX_YAML_NODES:
            raise yaml.composer.ComposerError(
                None, None, f"expands to more than {MAX_YAML_NODES} values (aliases count as "
                            "copies of what they refer to)", start)
        sizes[id(node)] = size
        return node


class YamlTooBig(ValueError):
    """A number or string the YAML constructor itself cannot turn into a value."""


def load_yaml(text: str) -> Any:
    """``yaml.safe_load`` with aliases capped, with bounded nesting. Raises ``yaml.YAMLError``, or
    ``YamlTooBig`` for a literal Python refuses to convert (an integer of thousands of digits)."""
    loader = _BoundedLoader(text)
    try:
        return loader.get_single_data()
    except (ValueError, OverflowError, RecursionError) as exc:
        if isinstance(exc, yaml.YAMLError):
            raise
        raise YamlTooBig(" ".join(str(exc).split())[:200]) from None
    finally:
        loader.dispose()


def read_text(file: str | os.PathLike[str]) -> str:
    """The file's text, refusing (ValueError) more than MAX_FILE_BYTES. OSError and
    UnicodeDecodeError pass through for the caller to name."""
    with Path(file).open("rb") as f:
        data = f.read(MAX_FILE_BYTES + 1)
    if len(data) > MAX_FILE_BYTES:
        raise ValueError(f"larger than {MAX_FILE_BYTES} bytes, the limit of a hand-written file")
    return data.decode("utf-8")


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
