"""Scheduling priority a process takes for itself: the stub's clock, the agent's control path.

On a busy machine the kernel shares the CPU by niceness. A vehicle stub whose physics tick
runs late sends its telemetry, heartbeats and acknowledgements late, and an agent whose loop
runs late sends its setpoints late and reads stale telemetry: both look like a bad link to the
other side. So each of these processes asks, once at start and before it starts any thread
(on Linux niceness is per thread, and a new thread inherits its creator's), for a lower nice
value than ordinary work. Lowering niceness needs privilege (root, CAP_SYS_NICE or an
RLIMIT_NICE allowance); without it the process runs as it is and says so in one line: every
timing judgement in the stack has a margin for a late loop, priority only makes lateness rarer.

A process already at or below the asked value (systemd's ``Nice=``, a caller's choice) is left
alone.
"""

from __future__ import annotations

import os
from typing import Callable

__all__ = ["AGENT_NICE", "STUB_NICE", "take_priority"]

# The stub is the "hardware" every agent waits on, so it comes first; agents come before
# ordinary work (builds, tests, other users' jobs) but after the stub.
STUB_NICE = -10
AGENT_NICE = -5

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
    say(f"{who}: running at nice {nice} (was {current}) so that a busy machine does not make it late")
    return nice
