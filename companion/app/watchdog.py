"""The control-loop watchdog: a thread outside the event loop.

Why it exists: MAVSDK re-sends the last offboard setpoint by itself at 20 Hz for as long as the
process lives (DESIGN.md 5), so if our event loop hangs, PX4's offboard-loss failsafe never fires
and the drone flies on at the last velocity. The loop calls :meth:`LoopWatchdog.beat` every tick;
this thread checks every ``period_s / 2`` and, when the loop has been silent for
``timeout_s`` (a few control periods), calls ``on_stall`` (the agent passes
``MavsdkFlight.watchdog_zero``: zero velocity, setpoint gate shut). When the stall lasts
``escalate_after_s`` it calls ``on_escalate`` (the agent lands the vehicle from this thread).
If the whole process is stuck (the GIL held in C code, a deadlock), systemd's watchdog
(WATCHDOG=1 comes only from the healthy loop) kills and restarts it, and PX4's own
offboard-loss failsafe then sees the setpoints stop.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Callable

from companion.app.failsafe import StallDetector

log = logging.getLogger("companion.watchdog")


class LoopWatchdog:
    def __init__(self, timeout_s: float, on_stall: Callable[[float], None], *,
                 on_escalate: Callable[[float], None] | None = None, escalate_after_s: float | None = None,
                 on_recover: Callable[[float], None] | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        self.detector = StallDetector(timeout_s, escalate_after_s)
        self._on_stall = on_stall
        self._on_escalate = on_escalate
        self._on_recover = on_recover
        self._clock = clock
        self._last_beat = clock()
        self._stop = threading.Event()
        self._armed = False
        self.stall_count = 0
        self.stalled_at: float | None = None
        self._thread = threading.Thread(target=self._run, name="loop-watchdog", daemon=True)
        self._check_s = max(0.005, timeout_s / 6.0)
        # The silence is judged on a clock that advances only while this thread runs, by at
        # most this much per check: when the whole process was not scheduled, the loop could
        # not beat either, and that is the machine's lateness, not a stalled loop.
        self._credit_cap_s = max(2.0 * self._check_s, timeout_s / 2.0)
        self._awake_clock = 0.0
        self._awake_beat = 0.0
        self._seen_beat: float | None = None
        self._prev_check: float | None = None
        # How long the last stall lasted on that clock: the loop's own share of it, which is
        # what says whether the loop can be trusted again (the rest was the machine's).
        self.stall_awake_s = 0.0
        self._stalled_beat: float | None = None

    def start(self) -> None:
        self._last_beat = self._clock()
        self._thread.start()

    def arm(self) -> None:
        """Start watching (once the loop is commanding the vehicle)."""
        self._last_beat = self._clock()
        self._prev_check = None
        self._armed = True

    def disarm(self) -> None:
        self._armed = False

    def beat(self) -> None:
        """Called by the control loop each tick (a float store: atomic under the GIL)."""
        self._last_beat = self._clock()

    @property
    def tripped(self) -> bool:
        return self.stall_count > 0

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(1.0)

    def _run(self) -> None:
        while not self._stop.wait(self._check_s):
            if not self._armed:
                continue
            now = self._clock()
            beat = self._last_beat
            awake_now, awake_beat = self._awake_times(now, beat)
            if self.detector.stalled and beat == self._stalled_beat:
                self.stall_awake_s = awake_now - awake_beat
            event = self.detector.update(awake_now, awake_beat)
            if event == "stall":
                self._stalled_beat = beat
                self.stall_awake_s = awake_now - awake_beat
            if event is None:
                continue
            age = now - beat
            try:
                if event == "stall":
                    self.stall_count += 1
                    self.stalled_at = now
                    log.error("control loop stalled for %.3f s: commanding zero velocity from the watchdog", age)
                    self._on_stall(age)
                elif event == "escalate" and self._on_escalate is not None:
                    log.error("control loop still stalled after %.1f s: landing from the watchdog", age)
                    self._on_escalate(age)
                elif event == "recovered" and self._on_recover is not None:
                    self._on_recover(now - (self.stalled_at or now))
            except Exception:  # the watchdog must outlive whatever its callbacks hit
                log.exception("watchdog action failed")

    def _awake_times(self, now: float, beat: float) -> tuple[float, float]:
        """(now, last beat) on the awake clock: real time, except that a check that came late
        adds only ``_credit_cap_s``."""
        step = 0.0 if self._prev_check is None else min(max(now - self._prev_check, 0.0), self._credit_cap_s)
        self._prev_check = now
        self._awake_clock += step
        if beat != self._seen_beat:
            self._seen_beat = beat
            # the beat happened since the previous check: at most that long ago on this clock
            self._awake_beat = self._awake_clock - min(max(now - beat, 0.0), step)
        return self._awake_clock, self._awake_beat
