"""The event-driven control step: on a new pose, under the rate ceiling, at the deadline without one.

The rules are checked on the pure scheduler with simulated times (exact), then on a real event
loop with a pose source on another thread and with the agent's own loop (margins that hold on a
loaded machine: these check order and bounds, the speed targets are the benchmark's).
"""

import asyncio
import random
import threading
import time

import numpy as np
import pytest

from companion.app.scheduler import (
    DEADLINE,
    POSE,
    PoseWakeup,
    TickScheduler,
    deadline_for,
    next_tick,
)

P = 0.05   # 20 Hz


def simulate(sched: TickScheduler, poses: list[float], until: float, stream_interval_s=None):
    """Tick times of an ideal loop (wakes exactly when due, decides as next_tick does) for pose
    arrivals ``poses``: [(start, trigger, pose_at or passed_at, plan)]."""
    poses = sorted(poses)
    ticks = []
    i = 0
    pending = passed = None
    t = 0.0
    while True:
        if pending is not None and not sched.usable(pending):
            passed, pending = pending, None   # passed over: the next pose (or the fallback) ticks
        due, _ = sched.due(pending, passed, stream_interval_s)
        due = max(due, t)
        nxt_pose = poses[i] if i < len(poses) else float("inf")
        if nxt_pose <= due:
            # a pose arrives before the tick is due: it is what the tick will wait for (a later one
            # while one waits replaces the sample, not the time the wait began)
            t = nxt_pose
            if pending is None:
                pending = nxt_pose
            i += 1
            continue
        t = due
        if t >= until:
            break
        plan = sched.start(t, pending, None if pending is not None else passed, stream_interval_s)
        ticks.append((t, plan.trigger, pending if pending is not None else passed, plan))
        pending = passed = None
    return ticks


def test_a_pose_ticks_at_once_when_the_ceiling_allows():
    s = TickScheduler(P, 2 * P)
    ticks = simulate(s, [0.0, 0.06, 0.13, 0.2], 0.25)
    assert [round(t, 6) for t, *_ in ticks] == [0.0, 0.06, 0.13, 0.2]
    assert all(trig == POSE for _, trig, *_ in ticks)
    assert all(plan.late_s == 0.0 for *_, plan in ticks)


def test_the_rate_is_a_ceiling_for_a_fast_pose_stream():
    s = TickScheduler(P, 2 * P)
    poses = list(np.arange(0.0, 4.0, 0.004))          # 250 Hz mocap
    ticks = simulate(s, poses, 4.0)
    starts = np.array([t for t, *_ in ticks])
    assert len(ticks) <= 4.0 / P + s.burst              # never above the rate over the run
    assert np.diff(starts).min() >= s.min_gap_s - 1e-12  # never two ticks closer than the gap
    for w0 in np.arange(0.0, 3.0, 0.1):                  # nor in any one-second window
        n = np.count_nonzero((starts >= w0) & (starts < w0 + 1.0))
        assert n <= 1.0 / P + s.burst
    # and it does not run slower than the ceiling either: the stream is faster
    assert len(ticks) >= 4.0 / P - 1


def test_a_jittery_stream_at_the_rate_is_not_held_back():
    """A pose that comes early after a late one runs at once (a strict one-period interval
    would hold it, adding the stream's jitter to our latency)."""
    rng = random.Random(3)
    s = TickScheduler(P, 2 * P)
    poses = [0.0] + [k * P + rng.uniform(0.0, 0.012) for k in range(1, 200)]
    ticks = simulate(s, poses, 200 * P)
    assert len(ticks) == 200
    assert all(t == pytest.approx(p) for (t, _trig, p, _plan) in ticks)   # each at its pose


def test_a_stream_faster_than_the_rate_gets_ticks_on_fresh_poses_only():
    """30 Hz poses under a 20 Hz ceiling: a pose that would wait long for the ceiling is passed
    over, so every tick runs on a pose that just arrived, and the rate stays under the ceiling."""
    s = TickScheduler(P, 2 * P)
    poses = [k / 30.0 for k in range(300)]
    ticks = simulate(s, poses, 10.0, stream_interval_s=1 / 30.0)
    waits = [t - p for t, trig, p, _ in ticks if trig == POSE]
    assert len(waits) == len(ticks)
    assert max(waits) <= s.max_hold_s + 1e-12
    assert 10.0 / P * 0.7 <= len(ticks) <= 10.0 / P + s.burst


def test_the_deadline_ticks_without_poses_and_never_faster_than_the_rate():
    s = TickScheduler(P, 2 * P)
    ticks = simulate(s, [0.0, 0.05], 1.0)
    starts = [t for t, *_ in ticks]
    assert starts[:2] == [0.0, 0.05]
    gaps = np.diff(starts[1:])
    assert np.allclose(gaps, 2 * P)                       # the deadline, from the last tick
    assert [trig for _, trig, *_ in ticks[2:]] == [DEADLINE] * (len(ticks) - 2)


def test_a_pose_soon_after_a_tick_is_passed_over_and_the_next_one_runs_at_once():
    s = TickScheduler(P, 2 * P)
    s.start(0.0, 0.0)
    plan = s.start(0.1, None)                             # deadline tick
    assert plan.trigger == DEADLINE and plan.late_s == pytest.approx(0.0)
    assert not s.usable(0.101)                            # would wait half a period for the gap
    assert s.due(0.101) == (pytest.approx(0.2), DEADLINE)
    assert s.usable(0.123)                                # within the short hold: waits for it
    assert s.due(0.123) == (pytest.approx(0.125), POSE)
    assert s.due(0.13) == (pytest.approx(0.13), POSE)     # after the gap: at once
    # passed over and no newer pose: it ticks once the next is overdue, not at the deadline
    assert s.due(None, passed_at=0.101, stream_interval_s=0.02) == (pytest.approx(0.131), POSE)
    assert s.due(None, passed_at=0.101, stream_interval_s=None) == (pytest.approx(0.125), POSE)
    assert s.due(None, passed_at=0.101, stream_interval_s=5.0) == (pytest.approx(0.2), POSE)


def test_a_burst_then_silence_costs_the_fallback_not_the_deadline():
    """A starved sender's poses come in bursts: the second of a pair is passed over, and with
    nothing after it, it ticks at the fallback (the stream is 20 Hz on average)."""
    s = TickScheduler(P, 2 * P)
    poses = sorted([k * 0.1 for k in range(20)] + [k * 0.1 + 0.002 for k in range(20)])
    ticks = simulate(s, poses, 2.0, stream_interval_s=P)
    assert all(trig == POSE for _, trig, *_ in ticks)
    ages = [t - p for t, _trig, p, _ in ticks]
    assert max(ages) <= 1.5 * P + 1e-9                     # never the whole deadline


def test_lateness_is_measured_from_when_the_tick_was_due():
    s = TickScheduler(P, 2 * P)
    s.start(0.0, 0.0)
    plan = s.start(0.2, 0.07)        # pose at 0.07, the loop only got round to it at 0.2
    assert plan.trigger == POSE and plan.late_s == pytest.approx(0.13)
    plan = s.start(0.5, None)        # deadline at 0.3
    assert plan.trigger == DEADLINE and plan.late_s == pytest.approx(0.2)


def test_deadline_leaves_the_loop_watchdog_a_period_and_is_never_under_one():
    assert deadline_for(P, 3 * P) == pytest.approx(1.5 * P)
    assert deadline_for(P, 10 * P) == pytest.approx(1.5 * P)
    assert deadline_for(P, 2.0 * P) == pytest.approx(P)
    assert deadline_for(P, 1.5 * P) == pytest.approx(P)
    with pytest.raises(ValueError):
        TickScheduler(P, 0.5 * P)


# --------------------------------------------------------------------------- on a real loop

class ThreadedPoses:
    """A pose source on its own thread (as NatNet / MAVSDK are): notifies at ``hz`` until stopped."""

    def __init__(self, notify, hz: float) -> None:
        self.notify, self.period = notify, 1.0 / hz
        self.sent: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self):
        self._thread.start()
        return self

    def _run(self):
        nxt = time.monotonic()
        while not self._stop.is_set():
            self.sent.append(time.monotonic())
            self.notify()
            nxt += self.period
            self._stop.wait(max(0.0, nxt - time.monotonic()))

    def stop(self):
        self._stop.set()
        self._thread.join(2.0)


async def _run_loop(sched, wake, seconds, on_tick=None):
    ticks = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        now, passed = await next_tick(sched, wake)
        at = wake.take()
        plan = sched.start(now, at, passed, wake.interval_s)
        ticks.append((now, plan.trigger, at if at is not None else passed))
        if on_tick is not None:
            on_tick(now)
    return ticks


def test_a_threaded_fast_source_is_capped_at_the_rate_and_ticks_follow_poses():
    async def main():
        wake = PoseWakeup()
        wake.attach(asyncio.get_running_loop())
        sched = TickScheduler(P, 2 * P)
        src = ThreadedPoses(wake.notify, 200.0).start()
        try:
            return await _run_loop(sched, wake, 2.0), sched
        finally:
            src.stop()

    ticks, sched = asyncio.run(main())
    starts = np.array([t for t, *_ in ticks])
    assert len(ticks) <= 2.0 / P + sched.burst + 1
    assert np.diff(starts).min() >= sched.min_gap_s - 0.003   # timers may fire a hair early
    for t, trig, at in ticks:
        if trig == POSE:
            assert at is not None and at <= t                   # never before the pose


def test_a_threaded_slow_source_wakes_the_loop_and_the_deadline_keeps_it_going_when_it_stops():
    async def main():
        wake = PoseWakeup()
        wake.attach(asyncio.get_running_loop())
        sched = TickScheduler(P, 4 * P)                     # the deadline is beyond the pose interval
        src = ThreadedPoses(wake.notify, 8.0).start()       # below the ceiling: each pose ticks
        try:
            with_poses = await _run_loop(sched, wake, 1.5)
        finally:
            src.stop()
        await asyncio.sleep(0.3)
        without = await _run_loop(sched, wake, 1.5)
        return with_poses, without, src.sent

    with_poses, without, sent = asyncio.run(main())
    on_pose = [(t, at) for t, trig, at in with_poses if trig == POSE]
    assert len(on_pose) >= len(sent) // 2                       # most poses got their own tick
    lat = sorted(t - at for t, at in on_pose)
    assert lat[len(lat) // 2] < P                                # woken by the pose, not a timer
    assert all(trig == DEADLINE for _, trig, _ in without[1:])
    gaps = np.diff([t for t, *_ in without])
    assert len(without) >= 4                                     # it keeps ticking (1.5 s / 0.2 s)
    assert gaps.min() >= 4 * P - 0.003                           # at the deadline, not faster


def test_notify_from_the_loop_thread_and_before_attach():
    async def main():
        wake = PoseWakeup()
        wake.notify()                     # before attach: remembered, no loop to wake
        assert wake.pending_since is not None
        wake.take()
        wake.attach(asyncio.get_running_loop())
        loop = asyncio.get_running_loop()
        loop.call_later(0.05, wake.notify)   # on the loop's own thread
        t0 = time.monotonic()
        await wake.wait(5.0)
        return time.monotonic() - t0, wake.take()

    waited, at = asyncio.run(main())
    assert at is not None and waited < 4.0


# --------------------------------------------------------------------------- the agent's own loop

class FakePoses:
    """A PoseSource with listen(): the test thread stores poses and calls the listener."""

    def __init__(self):
        from companion.app.ports import PoseSample

        self._Sample = PoseSample
        self._latest = None
        self.listener = None

    def open(self): pass
    def close(self): pass
    def obstacles(self): return []
    def latest(self): return self._latest

    def listen(self, callback):
        self.listener = callback

    def push(self):
        now = time.monotonic()
        self._latest = self._Sample(np.array([0.0, 0.0, 1.0]), now, t_capture=now - 0.004)
        if self.listener is not None:
            self.listener()


class FakeMesh:
    def __init__(self):
        self.published = []
    def open(self): pass
    def close(self): pass
    def publish(self, s): self.published.append(s)
    def peers(self, now=None): return []
    def alive(self): return set()
    def poll_commands(self): return []


def test_the_agent_loop_ticks_on_each_pose_and_publishes_its_capture_time():
    from .test_sensing_journal import _agent

    agent = _agent()
    poses, mesh = FakePoses(), FakeMesh()
    agent.pose, agent.mesh = poses, mesh
    agent.phase = agent.phase.READY

    async def main():
        agent.wakeup.attach(asyncio.get_running_loop())
        poses.listen(agent.wakeup.notify)
        task = asyncio.create_task(agent._control_loop())
        src = threading.Thread(target=lambda: [(poses.push(), time.sleep(0.1)) for _ in range(15)], daemon=True)
        src.start()
        await asyncio.sleep(1.6)
        src.join(2.0)
        await asyncio.sleep(0.5)        # no more poses: deadline ticks
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task

    asyncio.run(main())
    assert agent.stats.ticks >= 10
    assert agent.stats.deadline_ticks >= 2                 # it went on without poses
    assert agent.stats.ticks <= (1.6 + 0.5) / agent.cfg.period_s + 3   # under the ceiling
    assert mesh.published, "the agent published no state"
    last = mesh.published[-1]
    assert last.t_sample == pytest.approx(poses.latest().t_capture)   # the capture time, not the receipt
