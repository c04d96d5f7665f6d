"""Owning child processes: start each in its own process group, log it, always end it.

A virtual swarm is one SITL world plus one agent process per drone. The launcher owns all of
them: each child runs in a new session (so it is its own process-group leader and a Ctrl-C
on the terminal reaches only the launcher, which then decides the order of shutdown), its
stdout and stderr go line by line to a log file and to whoever listens, and
`ProcessSupervisor.stop_all` ends every group it started: SIGTERM first (an agent lands on
SIGTERM), then SIGKILL after a grace period. Nothing is ever looked up by name.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

LineHandler = Callable[[str], None]

_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _end_with_parent() -> None:
    """In the child before exec: the kernel sends it SIGTERM if the launcher dies, even by
    SIGKILL, when no cleanup of ours can run (Linux; elsewhere nothing happens)."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    except (OSError, AttributeError):
        pass

_STREAM_LIMIT = 1 << 20  # a JSON ready line with many vehicles can be long


def describe_exit(returncode: int | None) -> str:
    """How a child ended, in words: "running", "exited with code N", "killed by signal N"."""
    if returncode is None:
        return "running"
    if returncode < 0:
        try:
            name = signal.Signals(-returncode).name
        except ValueError:
            name = f"signal {-returncode}"
        return f"killed by {name}"
    return f"exited with code {returncode}"


class ChildExited(RuntimeError):
    """A child ended while we were waiting for something from it."""

    def __init__(self, child: "Child", waiting_for: str) -> None:
        tail = "\n".join(f"    {line}" for line in child.tail)
        super().__init__(
            f"{child.name} (pid {child.pid}) exited with code {child.returncode} while "
            f"waiting for {waiting_for}; its last output:\n{tail or '    (none)'}"
        )
        self.child = child


@dataclass
class Child:
    """One started process; its pid is also its process-group id."""

    name: str
    argv: tuple[str, ...]
    process: asyncio.subprocess.Process
    tier: int  # stop_all ends higher tiers first (agents land before their world goes)
    log_path: Path | None
    started_at: float  # time.monotonic()
    tail: deque[str] = field(default_factory=lambda: deque(maxlen=30))
    history: deque[str] = field(default_factory=lambda: deque(maxlen=2000))
    handlers: list[LineHandler] = field(default_factory=list)
    _reader: asyncio.Task[None] | None = None
    _exited: asyncio.Event = field(default_factory=asyncio.Event)
    _log: TextIO | None = None
    _group_reaped: bool = False

    @property
    def pid(self) -> int:
        return self.process.pid

    @property
    def returncode(self) -> int | None:
        return self.process.returncode

    @property
    def alive(self) -> bool:
        return self.process.returncode is None

    async def wait(self, timeout: float | None = None) -> int | None:
        """Wait for exit (and for its output to be drained); None on timeout."""
        try:
            await asyncio.wait_for(self._exited.wait(), timeout)
        except asyncio.TimeoutError:
            return None
        return self.returncode

    def signal_group(self, sig: int) -> bool:
        """Send `sig` to the child's whole process group; False if it is gone."""
        if self._group_reaped:
            return False
        try:
            os.killpg(self.pid, sig)
            return True
        except ProcessLookupError:
            return False
        except PermissionError:  # the pgid now belongs to somebody else: never touch it
            self._group_reaped = True
            return False

    async def wait_for_line(
        self, predicate: Callable[[str], Any], timeout: float, what: str
    ) -> Any:
        """First output line for which `predicate` returns a truthy value, looking at the
        lines already printed (the last 2000) and then at new ones. Returns that value. Raises ChildExited if the child ends first, TimeoutError after
        `timeout` seconds.
        """
        loop = asyncio.get_running_loop()
        found: asyncio.Future[Any] = loop.create_future()

        def handler(line: str) -> None:
            if found.done():
                return
            try:
                value = predicate(line)
            except Exception as exc:  # a predicate bug must surface, not hang
                found.set_exception(exc)
                return
            if value:
                found.set_result(value)

        for old in list(self.history):
            value = predicate(old)
            if value:
                return value
        self.handlers.append(handler)
        exit_wait = asyncio.ensure_future(self._exited.wait())
        try:
            done, _ = await asyncio.wait(
                {found, exit_wait}, timeout=timeout, return_when=asyncio.FIRST_COMPLETED
            )
            if found in done:
                return found.result()
            if exit_wait in done:
                raise ChildExited(self, what)
            raise TimeoutError(
                f"{self.name} (pid {self.pid}) printed no {what} within {timeout:.0f} s"
            )
        finally:
            exit_wait.cancel()
            self.handlers.remove(handler)
            if not found.done():
                found.cancel()


class ProcessSupervisor:
    """Starts children in their own process groups and guarantees they all end.

    Use as `async with ProcessSupervisor() as sup:`; leaving the block (normally, by an
    exception, or by cancellation on Ctrl-C) runs `stop_all`.
    """

    def __init__(self, log_dir: Path | None = None, grace_s: float = 8.0) -> None:
        self.log_dir = log_dir
        self.grace_s = grace_s
        self.children: list[Child] = []

    async def __aenter__(self) -> "ProcessSupervisor":
        return self

    async def __aexit__(self, *exc: object) -> None:
        # Shield: a second Ctrl-C must not leave processes behind half-way.
        await asyncio.shield(self.stop_all())

    async def spawn(
        self,
        name: str,
        argv: Iterable[str],
        *,
        env: Mapping[str, str] | None = None,
        cwd: Path | str | None = None,
        on_line: LineHandler | None = None,
        tier: int = 0,
        end_with_launcher: bool = False,
    ) -> Child:
        """Start `argv` in its own session. `end_with_launcher`: the kernel also ends it if
        this process dies without cleaning up (for children that serve nobody else)."""
        argv = tuple(str(a) for a in argv)
        log = None
        log_path = None
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            log_path = self.log_dir / f"{name}.log"
            log = open(log_path, "w", encoding="utf-8", buffering=1)
        full_env = dict(os.environ if env is None else env)
        full_env.setdefault("PYTHONUNBUFFERED", "1")  # so that lines arrive as printed
        try:
            process = await asyncio.create_subprocess_exec(
                *argv,
                stdin=asyncio.subprocess.DEVNULL,
                stdout=asyncio.subprocess.PIPE,
                stderr=asyncio.subprocess.STDOUT,
                env=full_env,
                cwd=None if cwd is None else str(cwd),
                start_new_session=True,  # own process group: we signal the group
                preexec_fn=_end_with_parent if end_with_launcher else None,
                limit=_STREAM_LIMIT,
            )
        except BaseException:
            if log is not None:
                log.close()
            raise
        child = Child(
            name=name, argv=argv, process=process, tier=tier, log_path=log_path,
            started_at=time.monotonic(), _log=log,
        )
        if on_line is not None:
            child.handlers.append(on_line)
        self.children.append(child)
        child._reader = asyncio.create_task(self._pump(child), name=f"pump-{name}")
        return child

    async def _pump(self, child: Child) -> None:
        """Copy the child's output to its log and handlers until EOF, then reap it."""
        stream = child.process.stdout
        assert stream is not None
        try:
            while True:
                try:
                    raw = await stream.readline()
                except ValueError:  # a line longer than the limit: keep what we can
                    raw = await stream.read(_STREAM_LIMIT)
                if not raw:
                    break
                line = raw.decode("utf-8", errors="replace").rstrip("\r\n")
                child.tail.append(line)
                child.history.append(line)
                if child._log is not None:
                    child._log.write(line + "\n")
                for handler in list(child.handlers):
                    try:
                        handler(line)
                    except Exception as exc:  # a display bug must not kill the pump
                        child.tail.append(f"[launcher: line handler failed: {exc!r}]")
            await child.process.wait()
        finally:
            if child._log is not None:
                child._log.close()
                child._log = None
            if child.process.returncode is not None and not child._group_reaped:
                # The leader is gone; end anything it left behind in its group, once.
                child.signal_group(signal.SIGKILL)
                child._group_reaped = True
            child._exited.set()

    def alive(self) -> list[Child]:
        return [c for c in self.children if c.alive]

    async def stop(self, children: Iterable[Child], grace_s: float | None = None,
                   first_signal: int = signal.SIGTERM) -> None:
        """End `children`: `first_signal` to each group, SIGKILL after `grace_s`."""
        grace = self.grace_s if grace_s is None else grace_s
        targets = [c for c in children if c.alive]
        for c in targets:
            c.signal_group(first_signal)
        if targets:
            await asyncio.wait([asyncio.ensure_future(c.wait()) for c in targets],
                               timeout=grace)
        for c in targets:
            if c.alive:
                c.signal_group(signal.SIGKILL)
        for c in targets:
            if await c.wait(timeout=5.0) is None:  # pragma: no cover - kernel trouble
                c.tail.append("[launcher: did not exit after SIGKILL]")

    async def stop_all(self, grace_s: float | None = None) -> None:
        """End every child this supervisor started: the highest tier first, each tier
        given its own grace period (agents land on SIGTERM while their SITL still runs)."""
        for tier in sorted({c.tier for c in self.children}, reverse=True):
            await self.stop([c for c in self.children if c.tier == tier], grace_s)
        for c in self.children:
            if c._reader is not None:
                try:
                    await asyncio.wait_for(c._reader, 5.0)
                except (asyncio.TimeoutError, asyncio.CancelledError, Exception):
                    pass

    def kill_all_now(self) -> None:
        """Synchronous last resort (no event loop needed): SIGKILL every live group."""
        for c in self.children:
            if c.process.returncode is None:
                c.signal_group(signal.SIGKILL)


def parse_ready_line(line: str) -> dict[str, Any] | None:
    """The SITL world's ready announcement, or None for any other line.

    The contract (CONTRACTS.md, H3): one JSON object on one stdout line with
    `"event": "ready"`, `"vehicles": [{"index", "sysid", "mavlink_port", "start"}, ...]`,
    `"natnet"` and `"control_port"`. Human lines around it are ignored.
    """
    text = line.strip()
    if not text.startswith("{"):
        return None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError:
        return None
    if not isinstance(obj, dict) or obj.get("event") != "ready":
        return None
    vehicles = obj.get("vehicles")
    if not isinstance(vehicles, list) or not vehicles:
        raise ValueError(f"SITL ready line has no vehicle list: {text[:200]}")
    for v in vehicles:
        if not isinstance(v, dict) or not isinstance(v.get("mavlink_port"), int):
            raise ValueError(f"SITL ready line has a vehicle without mavlink_port: {v!r}")
    return obj
