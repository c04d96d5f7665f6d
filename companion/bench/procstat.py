"""What a running process costs, read from /proc (Linux): resident memory and CPU time.

Used on agent processes in flight: RSS is VmRSS (resident set, MB = 2^20 bytes); CPU time is
utime + stime of the process and its threads (Zenoh and MAVSDK run their own threads).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

_CLK_TCK = os.sysconf("SC_CLK_TCK")


@dataclass(frozen=True)
class ProcSample:
    pid: int
    t: float  # time.monotonic() of the sample [s]
    rss_mb: float
    cpu_s: float  # user + system time so far [s]
    threads: int


def sample(pid: int) -> ProcSample | None:
    """None when the process is gone."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return None
    rss_kb = 0
    threads = 0
    for line in status.splitlines():
        if line.startswith("VmRSS:"):
            rss_kb = int(line.split()[1])
        elif line.startswith("Threads:"):
            threads = int(line.split()[1])
    # fields after the command name (which may contain spaces) start at ")"
    fields = stat[stat.rindex(")") + 2 :].split()
    utime, stime = int(fields[11]), int(fields[12])
    return ProcSample(pid, time.monotonic(), rss_kb / 1024.0, (utime + stime) / _CLK_TCK, threads)


def children_of(pid: int) -> list[int]:
    """Direct children (to find an agent started through a wrapper)."""
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(x) for x in text.split()]


def machine_cpu_s() -> float:
    """All CPUs' busy time so far [s] (user+nice+system+irq+softirq+steal), from /proc/stat."""
    first = Path("/proc/stat").read_text().splitlines()[0].split()
    user, nice, system, _idle, _iowait, irq, softirq, steal = (int(x) for x in first[1:9])
    return (user + nice + system + irq + softirq + steal) / _CLK_TCK


def thread_cpu(pid: int) -> dict[int, tuple[str, float]]:
    """{thread id: (thread name, CPU seconds so far)} of every thread of a process."""
    out: dict[int, tuple[str, float]] = {}
    base = Path(f"/proc/{pid}/task")
    try:
        tids = [int(t) for t in os.listdir(base)]
    except OSError:
        return out
    for tid in tids:
        try:
            stat = (base / str(tid) / "stat").read_text()
        except OSError:
            continue
        name = stat[stat.index("(") + 1 : stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2 :].split()
        out[tid] = (name, (int(fields[11]) + int(fields[12])) / _CLK_TCK)
    return out


def thread_cpu_share(before: dict[int, tuple[str, float]], after: dict[int, tuple[str, float]],
                     seconds: float, pid: int | None = None) -> list[tuple[str, float]]:
    """CPU of each thread name between two snapshots [% of one core], largest first.
    Threads of one name are summed (Zenoh names its pools: app, net, rx, tx, acc); Python
    threads and MAVSDK's native threads all show as "python", so the main thread (tid = pid,
    the asyncio loop) is listed on its own."""
    share: dict[str, float] = {}
    for tid, (name, cpu) in after.items():
        prev = before.get(tid, (name, 0.0))[1]
        label = "main thread (asyncio loop)" if tid == pid else f"{name} threads"
        share[label] = share.get(label, 0.0) + 100.0 * (cpu - prev) / seconds
    return sorted(share.items(), key=lambda kv: -kv[1])
