"""The setpoint gate and the out-of-loop watchdog (unit level; the SITL edge test flies it)."""

import math
import threading
import time

import pytest

from companion.app.watchdog import LoopWatchdog
from companion.flight.gate import NonFiniteVelocity, SetpointGate


class Recorder:
    def __init__(self):
        self.sent = []
        self.lock = threading.Lock()

    def __call__(self, n, e, d):
        with self.lock:
            self.sent.append((time.monotonic(), n, e, d, threading.current_thread().name))


def test_gate_refuses_nan_and_sends_zero_instead():
    r = Recorder()
    g = SetpointGate(r)
    assert g.command(0.3, -0.1, 0.0)
    with pytest.raises(NonFiniteVelocity):
        g.command(math.nan, 0.0, 0.0)
    with pytest.raises(NonFiniteVelocity):
        g.command(0.0, math.inf, 0.0)
    assert [s[1:4] for s in r.sent] == [(0.3, -0.1, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)]


def test_after_a_trip_no_late_setpoint_overrides_the_zero():
    r = Recorder()
    g = SetpointGate(r)
    g.command(1.0, 0.0, 0.0)
    g.trip("stalled")
    assert not g.command(1.0, 0.0, 0.0)
    assert r.sent[-1][1:4] == (0.0, 0.0, 0.0) and g.refused == 1
    g.close()                             # closing leaves a zero behind (sent once)
    g.trip("again")                       # closed: nothing at all goes out any more
    assert len(r.sent) == 3 and r.sent[-1][1:4] == (0.0, 0.0, 0.0)


def test_closing_the_gate_leaves_a_zero_as_the_last_setpoint():
    """MAVSDK re-sends the last setpoint for 3 s after offboard ends, and PX4's offboard-loss
    fallback is not latched: the setpoint left behind must be zero, not the last velocity."""
    r = Recorder()
    g = SetpointGate(r)
    g.command(1.2, 0.4, 0.0)
    g.close()
    g.close()
    assert [s[1:4] for s in r.sent] == [(1.2, 0.4, 0.0), (0.0, 0.0, 0.0)]
    assert not g.command(1.0, 0.0, 0.0)


def test_trip_does_not_wait_behind_a_send_stuck_in_the_autopilot_call():
    release = threading.Event()
    r = Recorder()

    def send(n, e, d):
        r(n, e, d)
        if n == 1.0:                      # the loop's send hangs inside the autopilot call
            release.wait(5.0)

    g = SetpointGate(send)
    loop = threading.Thread(target=g.command, args=(1.0, 0.0, 0.0), daemon=True)
    loop.start()
    time.sleep(0.05)
    t0 = time.monotonic()
    g.trip("stalled")
    waited = time.monotonic() - t0
    release.set()
    loop.join(2.0)
    assert waited < 1.0 and g.tripped
    assert r.sent[-1][1:4] == (0.0, 0.0, 0.0)


def test_watchdog_zeroes_a_blocked_event_loop_within_a_few_periods():
    """A real asyncio loop beating at 20 Hz is blocked by time.sleep (as the fault-injection hook
    does); the watchdog thread must send zero from its own thread while the loop is still blocked."""
    import asyncio

    r = Recorder()
    gate = SetpointGate(r)
    period = 0.05
    wd = LoopWatchdog(3 * period, on_stall=lambda age: gate.trip(f"{age:.3f}"))
    blocked_at = {}

    async def loop_body():
        wd.start()
        wd.arm()
        for k in range(10):
            wd.beat()
            gate.command(0.5, 0.0, 0.0)
            await asyncio.sleep(period)
        blocked_at["t"] = time.monotonic()
        time.sleep(1.0)                   # the stall
        blocked_at["end"] = time.monotonic()
        wd.beat()

    try:
        asyncio.run(loop_body())
    finally:
        wd.stop()
    zeros = [s for s in r.sent if s[1:4] == (0.0, 0.0, 0.0)]
    assert len(zeros) == 1
    t_zero, thread = zeros[0][0], zeros[0][4]
    assert thread == "loop-watchdog"
    reaction = t_zero - blocked_at["t"]
    assert blocked_at["t"] < t_zero < blocked_at["end"]
    assert reaction < 3 * period + 0.1, f"zero after {reaction:.3f} s"
    assert wd.stall_count == 1 and gate.tripped


def test_watchdog_escalates_when_the_stall_lasts():
    events = []
    wd = LoopWatchdog(0.15, on_stall=lambda a: events.append(("stall", a)),
                      on_escalate=lambda a: events.append(("land", a)), escalate_after_s=0.5)
    wd.start()
    wd.arm()
    time.sleep(0.9)
    wd.stop()
    assert [e[0] for e in events] == ["stall", "land"]
    assert 0.15 <= events[0][1] < 0.3 and 0.5 <= events[1][1] < 0.7


def test_disarmed_watchdog_stays_quiet():
    events = []
    wd = LoopWatchdog(0.05, on_stall=lambda a: events.append(a))
    wd.start()
    time.sleep(0.2)
    wd.stop()
    assert events == []


def test_time_the_watchdog_itself_was_not_scheduled_is_not_blamed_on_the_loop():
    """The awake clock: a check that comes late (the whole process was starved) adds at most
    a couple of check periods, so a loop that beats right after is not stalled; a loop that
    stays silent while the watchdog runs is, after the timeout."""
    wd = LoopWatchdog(0.06, on_stall=lambda a: None)
    beat = 10.0
    now, b = wd._awake_times(10.0, beat)
    assert now - b == 0.0
    now, b = wd._awake_times(12.0, beat)            # 2 s with nobody scheduled
    assert now - b <= wd._credit_cap_s < 0.06
    assert wd.detector.update(now, b) is None
    for k in range(1, 8):                           # then the watchdog runs on time, the loop does not
        now, b = wd._awake_times(12.0 + 0.01 * k, beat)
    assert wd.detector.update(now, b) == "stall"
