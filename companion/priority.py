"""Scheduling priority a process or thread takes for itself.

On a busy machine the kernel shares the CPU by niceness. The vehicle stub is the one process
every agent waits on: when its clock runs late it sends telemetry, heartbeats and
acknowledgements late, which every agent sees as a bad link. So the stub asks, once at start
and before it starts any thread (on Linux niceness is per thread, and a new thread inherits its
creator's), for a lower nice value than ordinary work. Lowering niceness needs privilege (root,
CAP_SYS_NICE or an RLIMIT_NICE allowance); without it the process runs as it is and says so in
one line: every timing judgement in the stack has a margin for a late loop, and priority only
makes lateness rarer.

With the kernel's autogroup scheduling (the default on desktop and many server kernels) the
CPU is first shared between sessions, and a process's niceness only counts inside its own
session. The stub and each agent run in a session of their own (the launcher starts every child
that way, systemd every service), so they also set their session's niceness (``/proc/self/autogroup``); a process that does not lead
its own session leaves that alone, as it would change its whole terminal's share.

Agents come next (``AGENT_NICE``): their control path must not wait behind ordinary work
either, but behind the stub they all depend on. Within its own process an agent also gives its
helpers less: :func:`yield_priority` raises the niceness of the calling thread only (the flight
recorder's writer), so the control loop wins there too.

A process already at or below the asked value (systemd's ``Nice=``, a caller's choice) is left
alone.
"""

from __future__ import annotations

import os
from typing import Callable

__all__ = ["AGENT_NICE", "HELPER_NICE_STEP", "STUB_NICE", "take_priority", "yield_priority"]

STUB_NICE = -10        # the stub's clock comes before ordinary work (builds, tests, other jobs)
AGENT_NICE = -5        # agents come before ordinary work, after the stub they all wait on
HELPER_NICE_STEP = 5   # a helper thread runs this much nicer than the thread that started it

ENV_DISABLE = "COMPANION_NO_PRIORITY"   # "1": never touch niceness (profiling, fairness tests)


def take_priority(nice: int, who: str, say: Callable[[str], None]) -> int:
    """Try to run this thread (and the threads it starts) at ``nice``; return the niceness in
    effect. Never raises: on refusal ``say`` gets one line and nothing else changes."""
    try:
        current = os.getpriority(os.PRIO_PROCESS, 0)
    except (AttributeError, OSError):   # not a POSIX system: nothing to take
        return 0
    if os.environ.get(ENV_DISABLE) == "1" or current <= nice:
        return current
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except OSError as e:
        say(f"{who}: running at nice {current} (could not take nice {nice}: {e.strerror or e}); "
            "a busy machine will make it later")
        return current
    group = _take_session_priority(nice)
    say(f"{who}: running at nice {nice} (was {current}{group}) so that a busy machine does not make it late")
    return nice


def _take_session_priority(nice: int) -> str:
    """Set the autogroup niceness of our own session; returns a note for the log line."""
    try:
        if os.getsid(0) != os.getpid():
            return ""
        with open("/proc/self/autogroup", "w", encoding="ascii") as f:
            f.write(str(nice))
        return f"; session nice {nice}"
    except OSError:   # no autogroup scheduling, or not allowed: the thread niceness still counts
        return ""


def yield_priority(step: int = HELPER_NICE_STEP) -> None:
    """Make the calling thread ``step`` nicer (always allowed); never raises. On Linux this is
    the calling thread only, so call it first thing in the helper thread itself."""
    try:
        current = os.getpriority(os.PRIO_PROCESS, 0)
        os.setpriority(os.PRIO_PROCESS, 0, min(19, current + step))
    except (AttributeError, OSError):
        pass
