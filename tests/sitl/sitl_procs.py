"""Start the SITL stub as a real subprocess (own session, killed by process group), free ports."""

from __future__ import annotations

import json
import os
import random
import select
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager


REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def free_udp_block(count: int, lo: int = 21000, hi: int = 30000) -> int:
    """A base port such that base..base+count-1 are free for UDP (and TCP) on loopback now."""
    rng = random.Random(os.getpid() ^ time.monotonic_ns())
    for _ in range(200):
        base = rng.randrange(lo, hi - count)
        held = []
        try:
            for p in range(base, base + count):
                for kind in (socket.SOCK_DGRAM, socket.SOCK_STREAM):
                    s = socket.socket(socket.AF_INET, kind)
                    held.append(s)
                    s.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
        finally:
            for s in held:
                s.close()
    raise RuntimeError("no free block of UDP ports on 127.0.0.1")


class SitlProcess:
    def __init__(self, proc: subprocess.Popen, ready: dict, table: str) -> None:
        self.proc = proc
        self.ready = ready
        self.table = table

    @property
    def control_port(self) -> int:
        return self.ready["control_port"]

    def port(self, i: int) -> int:
        return self.ready["vehicles"][i]["mavlink_port"]


@contextmanager
def run_sitl(*args: str, timeout_s: float = 45.0):
    cmd = [sys.executable, "-m", "sitl.cli", *args]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True, text=True)
    try:
        deadline = time.monotonic() + timeout_s
        line = ""
        while time.monotonic() < deadline:
            r, _, _ = select.select([proc.stdout], [], [], 0.2)
            if r:
                line = proc.stdout.readline()
                break
            if proc.poll() is not None:
                break
        if not line:
            err = proc.stderr.read() if proc.poll() is not None else ""
            raise RuntimeError(f"sitl did not print its ready line: {err}")
        ready = json.loads(line)
        assert ready["event"] == "ready"
        yield SitlProcess(proc, ready, "")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)
        for f in (proc.stdout, proc.stderr):
            if f:
                f.close()
