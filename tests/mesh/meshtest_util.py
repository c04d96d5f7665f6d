"""Helpers for mesh tests (not a conftest: imported by name): free loopback ports, waiting."""

import random
import socket
import time



def free_ports(n: int) -> list[int]:
    """n distinct free TCP ports on 127.0.0.1, below the kernel's ephemeral range so that
    no outgoing connection of another test takes one as its source port meanwhile."""
    lo, hi = 20000, 32000
    try:
        eph_lo = int(open("/proc/sys/net/ipv4/ip_local_port_range").read().split()[0])
        hi = min(hi, eph_lo - 1)
    except (OSError, ValueError, IndexError):
        pass
    rng = random.Random()
    out: list[int] = []
    while len(out) < n:
        port = rng.randint(lo, hi)
        if port in out:
            continue
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
        out.append(port)
    return out


def wait_for(cond, timeout: float = 5.0, step: float = 0.01):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = cond()
        if v:
            return v
        time.sleep(step)
    return cond()
