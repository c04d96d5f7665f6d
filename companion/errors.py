"""Errors shared by every piece that reads a user's file (scenarios, drone configs, lab rooms).

A CLI that catches :class:`ConfigError` prints ``str(err)`` (one line) on stderr and exits 2.
"""

from __future__ import annotations

import os


class ConfigError(ValueError):
    """A configuration or scenario file that cannot be used.

    ``file``: the path as the user gave it (or ``"<string>"`` for in-memory text);
    ``key``: the dotted key path inside the file, e.g. ``avoidance.barrier`` or
    ``agents.offsets[2]`` (``"<root>"`` for the document itself);
    ``problem``: what is wrong, said so that the user knows what to change.
    """

    def __init__(self, file: str | os.PathLike[str], key: str, problem: str) -> None:
        self.file = os.fspath(file)
        self.key = key or "<root>"
        # One line, always: a YAML parser's multi-line message is folded.
        self.problem = " ".join(str(problem).split())
        super().__init__(self.file, self.key, self.problem)

    def __str__(self) -> str:
        return f"{self.file}: {self.key}: {self.problem}"


class ParamError(ValueError):
    """A parameter value the control core or the schema refuses.

    ``field``: the parameter's name where it is declared (a field of ``ControlParams`` or
    ``SafetyParams``, or a dotted scenario key); ``problem``: what is wrong with it. A loader
    names the file's key from ``field`` (the declaration carries the key), never from the text.
    """

    def __init__(self, field: str, problem: str) -> None:
        self.field = field
        self.problem = " ".join(str(problem).split())
        super().__init__(f"{field} {self.problem}")
