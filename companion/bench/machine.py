"""Facts about the machine a benchmark ran on, so that a number can be judged later."""

from __future__ import annotations

import datetime as _dt
import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith(("model name", "hardware", "cpu model")):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def load_average() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def git_commit(repo: Path) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(repo), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() or None


def uncommitted_paths(repo: Path) -> list[str] | None:
    """Tracked files with uncommitted edits: the code measured is the work tree, not the commit."""
    try:
        out = subprocess.run(["git", "-C", str(repo), "diff", "--name-only", "HEAD"],
                             capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return [ln for ln in out.stdout.splitlines() if ln and ln not in ("README.md", "bench/results.json")]


def machine_facts(repo: Path | None = None) -> dict[str, Any]:
    import numpy

    facts: dict[str, Any] = {
        "cpu_model": cpu_model(),
        "cores": os.cpu_count(),
        "cores_usable": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "machine": platform.machine(),
        "kernel": platform.release(),
        "python": sys.version.split()[0],
        "numpy": numpy.__version__,
        "date_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "load_average_1_5_15": load_average(),
    }
    try:
        mem_kb = next(int(line.split()[1]) for line in Path("/proc/meminfo").read_text().splitlines()
                      if line.startswith("MemTotal:"))
        facts["memory_total_mb"] = round(mem_kb / 1024.0)
    except (OSError, StopIteration, ValueError):
        pass
    if repo is not None:
        facts["git_commit"] = git_commit(repo)
        facts["uncommitted_paths"] = uncommitted_paths(repo)
    return facts
