"""When the agent's control step runs: on a new pose, no faster than the configured rate, and at
a deadline without one.

A fixed timer that is not synchronised with the pose stream uses each pose, on average, half a
period after it arrived; the law then acts on a position that old, and delay is what breaks the
formation. So the step runs when the pose source says a new pose is stored (:class:`PoseWakeup`,
safe to call from the NatNet or MAVSDK thread) and :class:`TickScheduler` decides whether it may
run now:

- the rate is a ceiling: a token bucket that refills at ``rate_hz`` and holds at most
  ``burst`` tokens, one per tick, and never two ticks closer than ``min_gap`` periods. A strict
  one-period minimum interval would hold back every pose that arrives a little early after a
  late one, adding the stream's jitter to our own latency; the bucket absorbs that jitter while
  the number of ticks in any window stays within ``rate_hz`` x window + ``burst``;
- a pose that comes when the ceiling does not allow a tick waits for it only briefly
  (``max_hold_periods``); otherwise it is passed over and the tick runs on the next pose (or on
  the passed-over one, once the next is overdue). A stream faster than the rate (the stub's and
  PX4's default position rate, Motive's 120-240 Hz) would otherwise have each tick run on a
  pose that waited up to a stream period for the ceiling: passing over keeps every tick on a
  pose that just arrived, at the cost of uneven intervals, which the law does not mind (it is
  given the time);
- the deadline: without a new pose for ``deadline_s`` after the last tick the step runs anyway on
  the last pose, so the watchdog, the failsafes (stale pose -> hold -> land) and systemd's
  watchdog keep being fed when the stream stops.

The scheduler is pure (times are passed in), so its rules are tested without a clock.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from dataclasses import dataclass

POSE = "pose"          # the tick ran on a pose that arrived since the last tick
DEADLINE = "deadline"  # no new pose within the deadline: ran on the last one

DEADLINE_PERIODS = 1.5   # without a new pose, tick after this many periods
WATCHDOG_MARGIN_PERIODS = 1.5  # ... and at least this long before the loop watchdog would trip
BURST_TOKENS = 1.5       # jitter allowance of the rate ceiling [ticks]
MIN_GAP_PERIODS = 0.5    # never two ticks closer than this [periods]
MAX_HOLD_PERIODS = 0.1   # a pose waits at most this long for the ceiling, else the next one is used


def deadline_for(period_s: float, watchdog_timeout_s: float) -> float:
    """The deadline [s]: DEADLINE_PERIODS, but WATCHDOG_MARGIN_PERIODS before the loop watchdog
    would trip (when the stream stops, the deadline tick is what beats it, and a busy machine may
    start it late), and never under a period."""
    margin = WATCHDOG_MARGIN_PERIODS * period_s
    return max(period_s, min(DEADLINE_PERIODS * period_s, watchdog_timeout_s - margin))


@dataclass
class TickPlan:
    """What started a tick and how late it started."""

    trigger: str          # POSE or DEADLINE
    due: float            # when it should have started [s, monotonic]
    late_s: float         # start - due [s]
    interval_s: float     # since the previous tick's start [s] (0 for the first)


class TickScheduler:
    """The ceiling and deadline rules of the event-driven control step (times in seconds)."""

    def __init__(self, period_s: float, deadline_s: float, *, burst: float = BURST_TOKENS,
                 min_gap_periods: float = MIN_GAP_PERIODS,
                 max_hold_periods: float = MAX_HOLD_PERIODS) -> None:
        if not period_s > 0:
            raise ValueError("period_s must be positive")
        if not deadline_s >= period_s:
            raise ValueError("the deadline must be at least one period (it would tick faster than the rate)")
        if not burst >= 1.0:
            raise ValueError("burst must hold at least one tick")
        self.period_s = float(period_s)
        self.deadline_s = float(deadline_s)
        self.burst = float(burst)
        self.min_gap_s = float(min_gap_periods) * self.period_s
        self.max_hold_s = float(max_hold_periods) * self.period_s
        self._last: float | None = None   # start of the previous tick
        self._tokens = self.burst          # tokens left right after the previous tick

    @property
    def last_start(self) -> float | None:
        return self._last

    def earliest(self) -> float:
        """The earliest start the ceiling allows for the next tick."""
        if self._last is None:
            return -math.inf
        refill = max(0.0, 1.0 - self._tokens) * self.period_s
        return self._last + max(self.min_gap_s, refill)

    def deadline(self) -> float:
        """When the next tick runs even without a new pose."""
        return -math.inf if self._last is None else self._last + self.deadline_s

    def due(self, pose_at: float | None, passed_at: float | None = None,
            stream_interval_s: float | None = None) -> tuple[float, str]:
        """(when the next tick should start, why): at the pose waiting since ``pose_at`` (or once
        the ceiling allows, if that is within ``max_hold_s`` of it); else, if a pose was passed
        over at ``passed_at``, at its :meth:`fallback`; else at the deadline."""
        if pose_at is not None and self.usable(pose_at):
            return max(self.earliest(), pose_at), POSE
        if passed_at is not None:
            return self.fallback(passed_at, stream_interval_s), POSE
        return self.deadline(), DEADLINE

    def usable(self, pose_at: float) -> bool:
        """Whether a pose notified at ``pose_at`` gets a tick (False: pass over it, wait for the next)."""
        if self._last is None:
            return True
        t = max(self.earliest(), pose_at)
        return t - pose_at <= self.max_hold_s and t <= self.deadline()

    def fallback(self, passed_at: float, stream_interval_s: float | None) -> float:
        """When a passed-over pose gets its tick after all, if no newer one came: once the next
        pose of the stream is overdue (1.5 of its intervals, when known) and the ceiling allows,
        never after the deadline. A stream that stalls after a burst thus costs at most that
        wait, not the whole deadline."""
        t = self.earliest()
        if stream_interval_s is not None and math.isfinite(stream_interval_s):
            t = max(t, passed_at + 1.5 * stream_interval_s)
        return min(t, self.deadline())

    def start(self, now: float, pose_at: float | None, passed_at: float | None = None,
              stream_interval_s: float | None = None) -> TickPlan:
        """Account for a tick starting at ``now`` (call once per tick, at its start), with what
        :meth:`due` was given."""
        due, trigger = self.due(pose_at, passed_at, stream_interval_s)
        due = min(due, now) if math.isfinite(due) else now
        if self._last is None:
            interval = 0.0
            tokens = self.burst
        else:
            interval = now - self._last
            tokens = min(self.burst, self._tokens + interval / self.period_s)
        self._tokens = max(0.0, tokens - 1.0)
        self._last = now
        return TickPlan(trigger, due, now - due, interval)


class PoseWakeup:
    """'A new pose is stored': set from any thread, awaited by the control loop.

    ``notify()`` takes the time of the first notification since the last ``take()`` and wakes
    the loop through ``call_soon_threadsafe`` (directly when called on the loop's own thread);
    further notifications before the loop takes it only update nothing but the flag, so a
    240 Hz mocap stream does not flood the loop with wake-ups.
    """

    def __init__(self) -> None:
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread: int | None = None
        self._lock = threading.Lock()
        self._at: float | None = None
        self._waiter: asyncio.Future | None = None
        self.notified = 0
        self.passed_over = 0   # notifications taken without a tick (the ceiling did not allow one)
        self.interval_s: float | None = None   # smoothed interval between notifications [s]
        self._last_notify: float | None = None

    def attach(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self._loop_thread = threading.get_ident()

    def notify(self) -> None:
        now = time.monotonic()
        with self._lock:
            self.notified += 1
            last, self._last_notify = self._last_notify, now
            if last is not None:   # the stream's interval, smoothed (what a passed-over pose waits for)
                dt = now - last
                self.interval_s = dt if self.interval_s is None else 0.8 * self.interval_s + 0.2 * dt
            if self._at is not None:
                return
            self._at = now
        loop = self._loop
        if loop is None:
            return
        if threading.get_ident() == self._loop_thread:
            self._wake()
            return
        try:
            loop.call_soon_threadsafe(self._wake)
        except RuntimeError:  # the loop is closed: the agent is exiting
            pass

    @property
    def pending_since(self) -> float | None:
        """When the waiting pose was notified [s, monotonic]; None if none is waiting."""
        return self._at

    def take(self) -> float | None:
        """Consume the notification (at a tick's start); returns when it came."""
        with self._lock:
            at, self._at = self._at, None
        return at

    def _wake(self) -> None:
        w = self._waiter
        if w is not None and not w.done():
            w.set_result(None)

    async def wait(self, timeout_s: float) -> None:
        """Until a notification or ``timeout_s`` (on the loop)."""
        if self._at is not None or timeout_s <= 0:
            return
        loop = asyncio.get_running_loop()
        w = loop.create_future()
        self._waiter = w
        handle = loop.call_later(timeout_s, self._wake)
        try:
            if self._at is None:   # a notification between the check and here set no waiter
                await w
        finally:
            handle.cancel()
            self._waiter = None


async def next_tick(scheduler: TickScheduler, wakeup: PoseWakeup,
                    clock=time.monotonic) -> tuple[float, float | None]:
    """Wait until the next tick may start; returns (start time, when the pose passed over last
    was notified, or None). Call ``scheduler.start(now, wakeup.take(), passed, wakeup.interval_s)``.

    Sleeps until a pose is notified or the deadline passes. A pose that came a little too soon
    after the last tick waits for the ceiling; one that would wait longer is passed over (its
    notification taken, counted in ``wakeup.passed_over``): the next pose wakes the loop, or, if
    none comes, the passed-over one gets its tick at :meth:`TickScheduler.fallback`."""
    passed: float | None = None
    while True:
        now = clock()
        at = wakeup.pending_since
        if at is not None and not scheduler.usable(at):
            wakeup.take()
            wakeup.passed_over += 1
            passed = at
            continue
        due, _ = scheduler.due(at, passed, wakeup.interval_s)
        if now >= due:
            return now, (None if at is not None else passed)
        if at is not None:
            await asyncio.sleep(due - now)       # waiting briefly for the ceiling
        else:
            await wakeup.wait(due - now)         # waiting for a pose, the fallback or the deadline
