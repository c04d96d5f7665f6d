"""The flight agent of one drone: asyncio tasks with one owner each.

Tasks (all created and cancelled by :meth:`Agent.run`):

- ``control``: the event-driven loop (companion.app.scheduler): a tick runs as soon as the
  pose source signals a new pose, never faster than ``rate_hz`` (a ceiling), and at a deadline
  without one, on the last pose. Every tick, in every phase: beat the watchdog, send systemd
  WATCHDOG=1, drain swarm commands, read pose and neighbours (aged on our clock, predicted to
  the tick, too-old ones left out and counted); while flying offboard: run the failsafe
  supervisor, sense (J at own position, obstacles within kappa), call the control core's
  ``AgentController`` (the same code the simulator runs), send the velocity, write the flight
  record; then publish own state.
- ``mission``: the sequence connect -> position -> start barrier -> wait for ``start`` ->
  arm -> take off -> zero setpoint -> offboard -> (fly) -> land -> disarm. It changes
  ``phase``; the control task reads it.
- the flight edge's telemetry followers (owned by ``MavsdkFlight``).

Failures: an exception in any task -> zero velocity, land, exit 1. SIGTERM -> land (or PX4
Hold, by config), exit 0. A stalled loop -> the watchdog thread zeroes the velocity (then lands
if it lasts). Exit codes: 0 clean, 1 failsafe / error / barrier timeout (2 is the CLI's, bad
config).
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
import os
import signal
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.app.failsafe import Action, BarrierVerdict, Decision, FailsafeSupervisor, StartBarrier, TickInputs
from companion.app.neighbours import (
    BAD_SLOT,
    DUPLICATE_SLOT,
    MAX_HORIZON_S,
    NOT_MEMBER,
    AgeWindow,
    fresh_and_predicted,
)
from companion.app.ports import MeshPort, OwnState, Peer, PoseSample, PoseSource
from companion.app.records import FlightRecorder
from companion.app.scheduler import DEADLINE, PoseWakeup, TickPlan, TickScheduler, deadline_for, next_tick
from companion.app.sdnotify import SystemdNotifier
from companion.app.watchdog import LoopWatchdog
from companion.config import DroneConfig

log = logging.getLogger("companion.agent")

STATUS_PERIOD_S = 10.0   # loop health line in the journal and in `systemctl status`
LANDED_STATE_WAIT_S = 5.0  # how long to wait at start for the autopilot to say whether it is flying


class Phase(str, enum.Enum):
    CONNECTING = "connecting"
    BARRIER = "barrier"
    READY = "ready"            # waiting for the swarm's start, on the ground
    TAKEOFF = "takeoff"
    OFFBOARD = "offboard"      # flying the control law (or holding for a failsafe)
    LANDING = "landing"
    LANDED = "landed"
    RELEASED = "released"      # the pilot / PX4 has the vehicle; we only watch
    DONE = "done"


class MissionEnd(Exception):
    """Raised inside the mission sequence to end it with an exit code and a reason."""

    def __init__(self, code: int, reason: str) -> None:
        super().__init__(reason)
        self.code = code


@dataclass
class LoopStats:
    ticks: int = 0
    overruns: int = 0           # ticks that started more than one period after they were due
    deadline_ticks: int = 0     # ticks that ran at the deadline, without a new pose
    max_compute_s: float = 0.0
    last_dt_s: float = 0.0      # interval since the previous tick [s]
    last_late_s: float = 0.0    # how long after it was due the last tick started [s]


@dataclass
class TickView:
    """What one tick knows, read once at its start (the sense phase)."""

    now: float                       # tick start [s, monotonic]
    plan: TickPlan | None            # why it ran and how late
    pose: PoseSample | None
    pose_age_s: float | None         # since the pose was captured [s]
    pose_fresh: bool                 # not used by an earlier tick (a new sample)
    peers: list[Peer]                # usable by the law: fresh, predicted to ``now``
    dropped: Counter                 # neighbours left out this tick, by reason


@dataclass
class TickResult:
    """What one offboard tick did (the act phase)."""

    decision: Decision
    cmd: Any = None                                   # the controller's output (None: it did not run)
    v_cmd: np.ndarray = field(default_factory=lambda: np.zeros(2))  # commanded [m/s, world]
    setpoint_t: float | None = None                   # when MAVSDK took the setpoint [s, monotonic]


class StatusWindow:
    """What the status line summarises since the last one: pose and neighbour ages, ticks
    without a new pose, neighbours left out by reason."""

    def __init__(self) -> None:
        self.pose_age = AgeWindow()
        self.neighbour_age = AgeWindow()
        self.dropped: Counter = Counter()
        self.deadline_ticks = 0

    def add(self, view: TickView, result: TickResult | None) -> None:
        self.pose_age.add(view.pose_age_s)
        self.neighbour_age.extend(p.age_s for p in view.peers)
        self.dropped.update(view.dropped)
        if view.plan is not None and view.plan.trigger == DEADLINE:
            self.deadline_ticks += 1


def _p50_max_ms(summary: tuple[float, float] | None) -> str:
    return "n/a" if summary is None else f"p50 {summary[0] * 1e3:.1f} / max {summary[1] * 1e3:.1f} ms"


def _finite2(v) -> np.ndarray | None:
    """A (2,) finite vector, or None: what the mesh may carry as an optional field."""
    if v is None:
        return None
    a = np.asarray(v, dtype=float).reshape(-1)[:2]
    return a if a.shape == (2,) and np.all(np.isfinite(a)) else None


@dataclass
class Sensing:
    """The world as this drone senses it (thesis 3.1: signal and obstacles from the world file).

    ``signal(p)`` is J at position p (2,) [m, world]; obstacles within ``kappa`` are returned
    with their scenario index as id; mocap obstacle bodies get ids 1000 + their index.
    """

    scenario: Any
    kappa: float
    _signal: Any = None

    def __post_init__(self) -> None:
        from companion.sim.world import Signal

        self._signal = Signal.from_spec(self.scenario.signal)
        self._obstacles = self.scenario.obstacle_positions()
        self._radii = np.asarray([o.radius for o in self.scenario.obstacles], dtype=float)

    def J(self, p2: np.ndarray) -> float:
        """J at one position (2,) [m, world]: the signal's own equation on the point itself
        (its (N, 2) form reshapes and copies for the batch the simulator passes)."""
        return float(self._signal.value_xy(np.asarray(p2, dtype=float)))

    def obstacles_near(self, p2: np.ndarray, extra: list[tuple[int, np.ndarray]] = ()) -> tuple[np.ndarray, np.ndarray]:
        pos = self._obstacles
        ids = np.arange(len(pos), dtype=int)
        if extra:
            pos = np.vstack([pos, np.asarray([e[1] for e in extra], dtype=float).reshape(-1, 2)])
            ids = np.concatenate([ids, np.asarray([e[0] for e in extra], dtype=int)])
        if len(pos) == 0:
            return np.zeros((0, 2)), np.zeros(0, dtype=int)
        near = np.linalg.norm(pos - p2, axis=1) <= self.kappa
        return pos[near], ids[near]

    def hit(self, p2: np.ndarray, agent_radius: float) -> int | None:
        """Index of an obstacle this position collides with (closer than radius + agent radius)."""
        if len(self._obstacles) == 0:
            return None
        d = np.linalg.norm(self._obstacles - p2, axis=1)
        idx = np.nonzero(d < self._radii + agent_radius)[0]
        return int(idx[0]) if len(idx) else None


@dataclass
class Agent:
    cfg: DroneConfig
    scenario: Any
    flight: Any                   # companion.flight.MavsdkFlight or a loopback with its interface
    mesh: MeshPort
    pose: PoseSource
    notifier: SystemdNotifier = field(default_factory=SystemdNotifier)
    recorder: FlightRecorder | None = None

    def __post_init__(self) -> None:
        from companion.control import AgentController, NeighbourObs

        self._NeighbourObs = NeighbourObs
        params = self.scenario.control_params(agent=self.cfg.slot)
        # the command history of the delay compensation must hold ticks at up to twice the
        # ceiling (a passed-over pose ticks at once)
        self.controller = AgentController(params, self.scenario.formation_offsets(), self.cfg.slot,
                                          min_period_s=0.5 * self.cfg.period_s)
        self.margins = self.scenario.delay_margins(period_s=self.cfg.period_s)
        self.sensing = Sensing(self.scenario, float(params.kappa))
        self.supervisor = FailsafeSupervisor.from_settings(self.cfg.failsafe)
        self.phase = Phase.CONNECTING
        self.stats = LoopStats()
        self.exit_code: int | None = None
        self.start_requested = asyncio.Event()
        self.stop_requested = False
        self.land_requested: str | None = None
        self.sigterm = False
        self.mission_t0: float | None = None
        self.last_action: Action | None = None
        self.last_command_v = np.zeros(2)
        self._located_logged = False
        self._hit_logged: set[int] = set()
        self._end = asyncio.Event()
        self._end_reason = ""
        period = self.cfg.period_s
        self.watchdog = LoopWatchdog(
            timeout_s=self.cfg.failsafe.watchdog_periods * period,
            on_stall=lambda age: self.flight.watchdog_zero(f"control loop silent {age:.3f} s"),
            on_escalate=lambda age: self.flight.watchdog_land(f"control loop silent {age:.1f} s"),
            escalate_after_s=self.cfg.failsafe.pose_stale_land_s,
        )
        self._inject_crash = False
        self._peer_warnings: set[str] = set()
        self._stall_land = False
        self._wd_interval = SystemdNotifier.watchdog_interval_s()
        self._wd_last = 0.0
        self._status_t = time.monotonic()
        self._status_ticks = 0
        self.loop_hz: float | None = None
        self._dt_avg: float | None = None
        watchdog_s = self.cfg.failsafe.watchdog_periods * period
        self.scheduler = TickScheduler(period, deadline_for(period, watchdog_s))
        self.wakeup = PoseWakeup()
        self._window = StatusWindow()
        self._last_pose_rx: float | None = None

    # ------------------------------------------------------------------ journal

    def say(self, text: str, level: int = logging.INFO) -> None:
        """A journal line on stdout and an event in the flight record."""
        log.log(level, "%s", text)
        if self.recorder is not None:
            self.recorder.event(text, self._t(), logging.getLevelName(level).lower())

    def _t(self) -> float:
        return 0.0 if self.mission_t0 is None else time.monotonic() - self.mission_t0

    # ------------------------------------------------------------------ entry point

    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        self._install_signals(loop)
        self.wakeup.attach(loop)
        listen = getattr(self.pose, "listen", None)
        if listen is not None:
            listen(self.wakeup.notify)
        else:   # a source that cannot say when a pose is new is read once a period, as a timer would
            self.scheduler = TickScheduler(self.cfg.period_s, self.cfg.period_s)
        try:
            self.mesh.open()
            self.pose.open()
        except Exception as e:  # before the autopilot is touched: say why, exit 1
            self.say(f"cannot start: {e}", logging.ERROR)
            with contextlib.suppress(Exception):
                self.mesh.close()
            return 1
        self.watchdog.start()
        control = asyncio.create_task(self._control_loop(), name="control")
        mission = asyncio.create_task(self._mission(), name="mission")
        tasks = {control, mission}
        finished: set[asyncio.Task] = set()
        try:
            while True:
                # re-read every half second: the telemetry followers appear once connected
                watched = (tasks | set(self.flight.telemetry_tasks())) - finished
                done, _ = await asyncio.wait(watched, timeout=0.5, return_when=asyncio.FIRST_COMPLETED)
                if mission in done:
                    break
                broken = [t for t in done if not t.cancelled() and (t.exception() is not None or t is control)]
                if broken:
                    task = broken[0]
                    self.say(f"task {task.get_name()} failed: {task.exception()!r}: holding, then landing", logging.ERROR)
                    mission.cancel()
                    with contextlib.suppress(BaseException):
                        await mission
                    self.exit_code = 1
                    await self._emergency_land()
                    break
                finished |= done
            if mission.done() and not mission.cancelled():
                exc = mission.exception()
                if exc is None:
                    self.exit_code = mission.result()
                else:
                    self.say(f"mission failed: {exc}: holding, then landing", logging.ERROR)
                    self.exit_code = getattr(exc, "code", 1)
                    await self._emergency_land()
        finally:
            self.notifier.stopping(f"exit {self.exit_code}")
            self.watchdog.stop()
            control.cancel()
            with contextlib.suppress(BaseException):
                await control
            with contextlib.suppress(Exception):
                self.mesh.close()
            with contextlib.suppress(Exception):
                self.pose.close()
            with contextlib.suppress(Exception):
                await self.flight.close()
            if self.recorder is not None:
                with contextlib.suppress(Exception):
                    self.recorder.close()
                log.info("flight record: %s (%d messages, %d dropped)", self.recorder.path,
                         self.recorder.written, self.recorder.dropped)
        return int(self.exit_code or 0)

    def _install_signals(self, loop: asyncio.AbstractEventLoop) -> None:
        def on_term(signame: str) -> None:
            self.sigterm = True
            action = self.cfg.failsafe.on_sigterm
            self.say(f"{signame}: {action} before exit")
            self._request_end(f"{signame}")

        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, on_term, sig.name)
        if os.environ.get("COMPANION_FAULT_INJECTION") == "1":
            freeze_s = float(os.environ.get("COMPANION_FREEZE_S", "10"))

            def freeze() -> None:
                log.warning("fault injection: blocking the event loop for %.1f s", freeze_s)
                time.sleep(freeze_s)  # deliberately inside the loop: the watchdog must catch it

            loop.add_signal_handler(signal.SIGUSR1, freeze)

            def crash() -> None:
                self._inject_crash = True  # the next control tick raises: tests the exception path

            loop.add_signal_handler(signal.SIGUSR2, crash)

    def _request_end(self, reason: str) -> None:
        if not self._end.is_set():
            self._end_reason = reason
            self._end.set()
        self.start_requested.set()  # wake a mission that waits for start

    # ------------------------------------------------------------------ mission sequence

    async def _mission(self) -> int:
        cfg = self.cfg
        f = self.flight
        self.notifier.status("connecting to the autopilot")
        self.say(f"agent {cfg.agent_id} ({cfg.name}) slot {cfg.slot}, swarm {cfg.swarm_name}, "
                 f"autopilot {cfg.autopilot_url} sysid {cfg.system_id}, pose {cfg.pose_source}, "
                 f"scenario {self.scenario.name}")
        if not await self._unless_ended(f.connect(cfg.start.connect_timeout_s)):
            return 0
        pos = await self._unless_ended(f.wait_for_position(cfg.start.connect_timeout_s))
        if pos is None:
            return 0
        self.say(f"autopilot connected, position ({pos[0]:.2f}, {pos[1]:.2f}, {pos[2]:.2f}) m")
        if self._end.is_set():
            return 0
        deadline = time.monotonic() + LANDED_STATE_WAIT_S  # EXTENDED_SYS_STATE comes at 1 Hz
        # Both the landed state and the armed state must be known: the position (on MAVSDK's own
        # thread) can arrive before the armed follower has run once, and "not armed" by default
        # would let a restarted agent take a vehicle that is flying.
        while ((f.telemetry.landed_state is None or not getattr(f.telemetry, "armed_known", True))
               and time.monotonic() < deadline and not self._end.is_set()):
            await asyncio.sleep(0.05)
        if f.telemetry.landed_state is None:
            self.say("the autopilot reports no landed state: cannot tell whether it is flying", logging.WARNING)
        if bool(f.telemetry.armed) and f.telemetry.landed_state == "IN_AIR":
            # Someone else has this vehicle: a pilot who took it over, or PX4's failsafe after an
            # earlier run of this agent died (systemd restarted us). Never take offboard back.
            self.say("vehicle already armed and in the air at start: it is not ours (a pilot or a "
                     "failsafe has it); not commanding it, exiting", logging.ERROR)
            return 0

        # Start barrier: every expected member alive, before anything is armed.
        self.phase = Phase.BARRIER
        barrier = StartBarrier(frozenset(cfg.members), cfg.start.barrier_timeout_s)
        self.notifier.ready(f"waiting for members {list(cfg.members)}")
        while True:
            alive = set(self.mesh.alive()) | {cfg.agent_id}
            verdict = barrier.update(time.monotonic(), alive)
            if verdict is BarrierVerdict.PASSED:
                self.say(f"start barrier passed: members {sorted(alive & set(cfg.members))} alive")
                break
            if verdict is BarrierVerdict.TIMED_OUT:
                self.say(f"start barrier timed out after {cfg.start.barrier_timeout_s:.0f} s: "
                         f"missing {barrier.missing(alive)}; nothing armed", logging.ERROR)
                return 1
            if self._end.is_set():
                return 0
            await asyncio.sleep(0.1)

        # Wait for the swarm's start (or start at once) on the ground.
        self.phase = Phase.READY
        if cfg.start.wait_for_command:
            self.notifier.status("ready: waiting for the swarm's start")
            self.say("ready: waiting for `companion mission start`")
            await self.start_requested.wait()
        if self._end.is_set():
            return 0

        # The pose the law flies on must exist before anything is armed (a mocap stream that
        # never arrives would otherwise mean hovering in HOLD until the mission timeout).
        deadline = time.monotonic() + cfg.start.connect_timeout_s
        while self.pose.latest() is None:
            if time.monotonic() > deadline:
                self.say(f"no pose from {cfg.pose_source} within {cfg.start.connect_timeout_s:.0f} s: "
                         "nothing armed", logging.ERROR)
                return 1
            if self._end.is_set():
                return 0
            await asyncio.sleep(0.05)

        problem = self._latency_problem()
        if problem is not None:
            self.say(f"not arming: {problem}", logging.ERROR)
            return 1

        self.phase = Phase.TAKEOFF
        self.notifier.status("arming and taking off")
        await f.arm()
        self.say("armed")
        if self._end.is_set():  # SIGTERM or land while arming: do not climb first
            await f.disarm()
            self.say("ended while arming: disarmed on the ground")
            return 0
        await f.takeoff(cfg.altitude_m, cfg.start.takeoff_timeout_s)
        rel = getattr(f.telemetry, "relative_alt_m", None)
        self.say(f"at altitude {rel:.2f} m above home" if rel is not None
                 else f"at altitude {f.telemetry.position[2]:.2f} m")
        if self._end.is_set():
            return await self._finish(0)

        # Offboard: zero setpoint first, then the mode; only once per flight.
        if not self.supervisor.offboard.may_start_offboard():
            raise MissionEnd(1, "offboard was left earlier: not re-entering it")
        await f.start_offboard()
        self.supervisor.offboard.engaged()
        self.mission_t0 = time.monotonic()
        self.phase = Phase.OFFBOARD
        self.watchdog.arm()
        self.notifier.status("flying offboard")
        self.say("offboard: flying the control law")

        timeout = cfg.mission_timeout_s
        try:
            await asyncio.wait_for(self._end.wait(), timeout)
        except asyncio.TimeoutError:
            self._end_reason = f"mission timeout {timeout:.0f} s"
        self.watchdog.disarm()
        reason = self._end_reason
        code = 1 if reason.startswith("failsafe") or self._stall_land else 0
        if self.phase is Phase.RELEASED:
            self.say(f"not commanding any more ({reason}); the vehicle is the pilot's", logging.WARNING)
            return 1
        return await self._finish(code, reason)

    def _latency_problem(self) -> str | None:
        """The latency this drone flies with, configured (flight.latency_s) or measured now (the
        pose's age), against the delay margin of the law that flies; None when it fits."""
        pose = self.pose.latest()
        measured = pose.age_s(time.monotonic()) if pose is not None else 0.0
        latency = max(self.cfg.latency_s or 0.0, measured)
        return self.margins.problem(latency)

    async def _unless_ended(self, coro):
        """Run ``coro`` unless SIGTERM / land arrives first (then cancel it and return None).
        Only for steps before arming: nothing in the air is abandoned this way."""
        task = asyncio.ensure_future(coro)
        ender = asyncio.ensure_future(self._end.wait())
        try:
            done, _ = await asyncio.wait({task, ender}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            ender.cancel()
        if task in done:
            result = task.result()
            return True if result is None else result
        task.cancel()
        with contextlib.suppress(BaseException):
            await task
        return None

    async def _finish(self, code: int, reason: str = "") -> int:
        """Leave the air: land (or PX4 Hold on SIGTERM with on_sigterm: hold), disarm."""
        f = self.flight
        if self.sigterm and self.cfg.failsafe.on_sigterm == "hold":
            self.say("SIGTERM with on_sigterm hold: leaving the vehicle in PX4 Hold")
            self.supervisor.offboard.released()
            await f.hold_mode()
            self.phase = Phase.DONE
            return code
        self.phase = Phase.LANDING
        self.supervisor.offboard.released()
        self.notifier.status(f"landing ({reason})" if reason else "landing")
        self.say(f"landing ({reason})" if reason else "landing")
        await f.land(self.cfg.failsafe.land_timeout_s)
        await f.disarm()
        self.phase = Phase.LANDED
        self.say("landed and disarmed")
        return code

    async def _emergency_land(self) -> None:
        """After an internal error: zero velocity, then land; never raises."""
        self.watchdog.disarm()  # the control loop may be gone: landing is explicit from here
        with contextlib.suppress(Exception):
            self.flight.hold_velocity()
        if self.phase in (Phase.OFFBOARD, Phase.TAKEOFF) or getattr(self.flight.telemetry, "armed", False):
            # Only the control loop feeds systemd's watchdog; if it is the task that failed,
            # systemd would kill us mid-landing. The landing is bounded by land_timeout_s.
            keeper = asyncio.ensure_future(self._feed_systemd_watchdog())
            try:
                await self._finish(1, "internal error")
            except Exception as e:
                self.say(f"emergency landing failed: {e!r}", logging.CRITICAL)
            finally:
                keeper.cancel()

    async def _feed_systemd_watchdog(self) -> None:
        if self._wd_interval is None:
            return
        while True:
            self.notifier.watchdog()
            await asyncio.sleep(self._wd_interval)

    # ------------------------------------------------------------------ control loop
    #
    # One tick, in named phases: wait (on a pose, under the rate ceiling, or at the deadline),
    # keep alive (watchdogs), commands, sense (pose, neighbours aged and predicted), and while
    # offboard: supervise (failsafes), act (the law and the setpoint), record (a row built from
    # what the tick saw and did, after the decisions); then publish our state.

    async def _control_loop(self) -> None:
        while True:
            now, passed = await next_tick(self.scheduler, self.wakeup)
            plan = self.scheduler.start(now, self.wakeup.take(), passed, self.wakeup.interval_s)
            self._account_start(now, plan)
            self._keep_alive(now)
            self._tick(now, plan)
            compute = time.monotonic() - now
            self.stats.ticks += 1
            self.stats.max_compute_s = max(self.stats.max_compute_s, compute)
            if now - self._status_t >= STATUS_PERIOD_S:
                self._status(now)

    def _account_start(self, now: float, plan: TickPlan) -> None:
        """Deadline accounting and the published rate, at a tick's start."""
        if plan.late_s > self.cfg.period_s:
            # Started more than a period after it was due (the loop was starved): count it, and
            # do not try to catch up (the scheduler never bursts).
            self.stats.overruns += 1
        if plan.trigger == DEADLINE and self.stats.ticks:
            self.stats.deadline_ticks += 1
        self.stats.last_dt_s = plan.interval_s
        self.stats.last_late_s = plan.late_s
        if self.stats.ticks:   # published rate: 1 / (moving average of the tick interval)
            dt = plan.interval_s
            self._dt_avg = dt if self._dt_avg is None else 0.9 * self._dt_avg + 0.1 * dt
            self.loop_hz = 1.0 / self._dt_avg if self._dt_avg > 0 else None

    def _keep_alive(self, now: float) -> None:
        self.watchdog.beat()
        if self._wd_interval is not None and now - self._wd_last >= self._wd_interval:
            self.notifier.watchdog()
            self._wd_last = now

    def _status(self, now: float) -> None:
        """Every STATUS_PERIOD_S: one journal line and systemd's STATUS (loop health at a glance)."""
        dt = now - self._status_t
        rate = (self.stats.ticks - self._status_ticks) / dt if dt > 0 else 0.0
        w = self._window
        text = (f"{self.phase.value} (autopilot {getattr(self.flight.telemetry, 'flight_mode', None)}): "
                f"loop {rate:.1f} Hz (ceiling {self.cfg.rate_hz:g}), "
                f"{self.stats.overruns} overruns, {w.deadline_ticks} ticks without a new pose, "
                f"max tick {self.stats.max_compute_s * 1e3:.1f} ms, "
                f"{len(self.mesh.peers(now)) if self.phase is not Phase.CONNECTING else 0} neighbours")
        text += f"; pose age {_p50_max_ms(w.pose_age.summary())}"
        delay = self.controller.delay_estimate()
        if delay is not None:
            text += (f", dead time {delay[0] * 1e3:.0f} ms, lag {delay[1] * 1e3:.0f} ms, "
                     f"model error {delay[2] * 1e3:.0f} ms (measured)")
        if w.neighbour_age.summary() is not None:
            text += f", neighbour age {_p50_max_ms(w.neighbour_age.summary())}"
        if w.dropped:
            text += ", neighbours left out: " + ", ".join(f"{k} {v}" for k, v in sorted(w.dropped.items()))
        if self.phase is Phase.OFFBOARD:
            log.info("%s", text)
        self.notifier.status(text)
        self._status_t, self._status_ticks = now, self.stats.ticks
        self.stats.max_compute_s = 0.0
        self._window = StatusWindow()

    def _drain_commands(self) -> None:
        for cmd in self.mesh.poll_commands():
            if cmd == "start":
                if self.stop_requested:
                    self.say("swarm command start: resuming")
                else:
                    self.say("swarm command start")
                self.stop_requested = False
                self.start_requested.set()
            elif cmd == "stop":
                self.say("swarm command stop: holding")
                self.stop_requested = True
            elif cmd == "land":
                self.say("swarm command land")
                self.land_requested = "swarm command land"
                self._request_end("land command")

    def _tick(self, now: float, plan: TickPlan | None = None) -> None:
        if self._inject_crash:
            raise RuntimeError("fault injection: exception in the control task")
        self._drain_commands()
        view = self._sense(now, plan)
        result = self._offboard_step(view) if self.phase is Phase.OFFBOARD else None
        if view.pose is not None:
            # After the step: the J / J_q we share belong to the position we share.
            self._publish(view, result)
        self._window.add(view, result)

    # ---- sense

    def _sense(self, now: float, plan: TickPlan | None) -> TickView:
        """What this tick knows, read once: own pose and its age, neighbours usable by the law."""
        pose = self.pose.latest()
        dropped: Counter = Counter()
        peers: list[Peer] = []
        if self.phase is not Phase.CONNECTING:
            peers = self._usable_peers(self.mesh.peers(now), dropped)
            peers = fresh_and_predicted(peers, self.cfg.mesh.neighbour_max_age_s, MAX_HORIZON_S, dropped)
        set_count = getattr(self.mesh, "set_neighbour_count", None)
        if set_count is not None:
            set_count(len(peers))
        fresh = pose is not None and pose.t_rx != self._last_pose_rx
        if pose is not None:
            self._last_pose_rx = pose.t_rx
        return TickView(now=now, plan=plan, pose=pose,
                        pose_age_s=pose.age_s(now) if pose is not None else None,
                        pose_fresh=fresh, peers=peers, dropped=dropped)

    def _usable_peers(self, peers, dropped: Counter | None = None) -> list:
        """Neighbours the control law may use: members of this swarm, a slot of the formation
        other than ours, one per slot (the freshest). Anything else is dropped with one warning
        per offender (a misconfigured drone must not make every controller raise) and counted
        under its reason in ``dropped``."""
        by_slot: dict[int, Any] = {}
        dropped = Counter() if dropped is None else dropped
        for p in peers:
            problem = None
            if p.agent_id not in self.cfg.members:
                problem = f"agent {p.agent_id} is not in swarm.members {list(self.cfg.members)}"
                dropped[NOT_MEMBER] += 1
            elif not 0 <= p.slot < self.scenario.agents.count or p.slot == self.cfg.slot:
                problem = f"agent {p.agent_id} claims slot {p.slot} (ours is {self.cfg.slot}, formation 0..{self.scenario.agents.count - 1})"
                dropped[BAD_SLOT] += 1
            elif p.slot in by_slot and by_slot[p.slot].agent_id != p.agent_id:
                other = by_slot[p.slot]
                problem = f"agents {other.agent_id} and {p.agent_id} both claim slot {p.slot}"
                dropped[DUPLICATE_SLOT] += 1
                if p.age_s < other.age_s:
                    by_slot[p.slot] = p
            else:
                by_slot[p.slot] = p
            if problem is not None and problem not in self._peer_warnings:
                self._peer_warnings.add(problem)
                self.say(f"ignoring a neighbour: {problem}", logging.WARNING)
        return [by_slot[k] for k in sorted(by_slot)]

    # ---- offboard: supervise, act, record

    def _offboard_step(self, view: TickView) -> TickResult:
        """One offboard tick: failsafes, then the law and the setpoint, then the record row."""
        self._check_stall(view.now)
        decision = self._supervise(view)
        result = self._act(view, decision)
        self.last_command_v = result.v_cmd
        if self.recorder is not None:
            self.recorder.record(self._record_row(view, result))
        return result

    def _check_stall(self, now: float) -> None:
        """After the watchdog caught a stalled loop: resume after a short stall, land after a long
        one. ``now``: this tick's time [s, monotonic]."""
        f = self.flight
        if self.watchdog.detector.escalated:
            # The watchdog landed the vehicle from its thread while we were stuck: that LAND is ours.
            self.supervisor.offboard.released()
            self._stall_land = True
        elif f.gate.tripped and not self._stall_land:
            # The loop is back after a stall the watchdog caught (it zeroed the velocity). A short
            # one (a scheduling hiccup) is survivable: resume. A long one means the loop cannot be
            # trusted: land.
            # Judged on the watchdog's awake clock: time the whole process was not scheduled
            # is the machine's lateness, not a loop that cannot be trusted.
            stall = min(self.stats.last_dt_s, self.watchdog.stall_awake_s)
            # the watchdog's zero went out during the stall: the law predicts from it
            # (when it went out is only known to within a check of the watchdog: never after this
            # tick, whose own command is recorded at its time)
            zero_at = (now - self.stats.last_dt_s
                       + self.cfg.failsafe.watchdog_periods * self.cfg.period_s)
            self.controller.record_command(self._mission_time(min(zero_at, now)), np.zeros(2))
            if stall < self.cfg.failsafe.stall_resume_s:
                self.say(f"control loop stalled {stall:.2f} s (watchdog sent zero velocity): resuming",
                         logging.WARNING)
                f.gate.reopen()
            else:
                self.say(f"control loop stalled {stall:.2f} s (over {self.cfg.failsafe.stall_resume_s:.1f} s): landing",
                         logging.ERROR)
                self._stall_land = True

    def _supervise(self, view: TickView) -> Decision:
        """The failsafe supervisor's verdict for this tick (announced when it changes)."""
        tel = self.flight.telemetry
        pose = view.pose
        decision = self.supervisor.step(TickInputs(
            now=view.now, last_pose_t=pose.captured_at if pose is not None else None,
            last_telemetry_t=tel.last_rx_t, connected=tel.connected, flight_mode=tel.flight_mode,
            neighbour_count=len(view.peers), expects_peers=len(self.cfg.members) > 1,
            stop_requested=self.stop_requested, land_requested=self.land_requested is not None,
            watchdog_tripped=self._stall_land,
        ))
        if decision.action != self.last_action:
            self.say(f"failsafe: {decision.action.name}" + (f" ({'; '.join(decision.reasons)})" if decision.reasons else ""),
                     logging.WARNING if decision.action is not Action.FLY else logging.INFO)
            self.last_action = decision.action
        return decision

    def _act(self, view: TickView, decision: Decision) -> TickResult:
        """Do what the decision says: stop commanding, hold, land, or fly the law's velocity."""
        f = self.flight
        result = TickResult(decision=decision)
        if decision.action is Action.STOP:
            f.stop_commanding()
            self.phase = Phase.RELEASED
            self._request_end("failsafe: " + "; ".join(decision.reasons))
        elif decision.action is Action.LAND:
            f.hold_velocity()
            if decision.reasons == ("land requested",):
                self._request_end(self.land_requested or "land requested")
            else:
                self._request_end("failsafe: " + "; ".join(decision.reasons))
        elif view.pose is None:
            f.hold_velocity()
        else:
            # The setpoint goes out as soon as the law has its velocity; what the next tick
            # needs from this one (the controller's memory, the record, our state on the mesh)
            # is stored after it.
            v = self._run_law(view)
            sent = False
            try:
                if decision.action is Action.FLY:
                    sent = f.set_velocity_world(v)
                    if sent:
                        result.setpoint_t = time.monotonic()   # MAVSDK has it: pose -> setpoint ends here
                else:
                    f.hold_velocity()
            finally:
                # the law's velocity did not go out: the delay compensation predicts from the
                # zero that did
                result.v_cmd = np.array(v, dtype=float) if sent else np.zeros(2)
                result.cmd = self.controller.finish(None if sent else result.v_cmd)
            self._journal_events(view.pose.position[:2], view.peers)
        return result

    def _run_law(self, view: TickView) -> np.ndarray:
        """The control core's velocity on this tick's pose and neighbours: the agent's one call
        of ``AgentController.command`` (the same code the simulator runs; ``finish`` follows
        once the setpoint is out). ``view`` carries what a
        delay-aware law needs besides: the pose's age, each neighbour's age, velocity,
        commanded velocity and prediction (companion.app.ports.Peer)."""
        p2 = view.pose.position[:2]
        J = self.sensing.J(p2)
        obs_pos, obs_ids = self.sensing.obstacles_near(p2, self.pose.obstacles())
        peers = view.peers
        compensated = self.controller.params.compensation.enabled
        # The gradient pairs each neighbour's signal with where it was sampled; with delay
        # compensation, formation and safety use the neighbour's own prediction instead (moved
        # on by the law over the message's age); without it, the position carried to now.
        sampled = [p.sampled_position if p.sampled_position is not None else p.position for p in peers]
        positions = np.asarray(sampled if compensated else [p.position for p in peers],
                               dtype=float).reshape(-1, 2)
        signal = np.asarray([p.signal for p in peers], dtype=float)
        slots = np.asarray([p.slot for p in peers], dtype=int)
        if compensated and peers:
            nb = self._NeighbourObs(
                positions=positions, signal=signal, slots=slots,
                predicted=np.asarray([p.predicted if p.predicted is not None else s
                                      for p, s in zip(peers, sampled)], dtype=float).reshape(-1, 2),
                v_cmd=np.asarray([p.v_cmd if p.v_cmd is not None else (0.0, 0.0) for p in peers],
                                 dtype=float).reshape(-1, 2),
                age_s=np.asarray([p.age_s for p in peers], dtype=float))
        else:
            nb = self._NeighbourObs(positions=positions, signal=signal, slots=slots)
        vel = view.pose.velocity if view.pose.velocity is not None else self.flight.telemetry.velocity
        measured = None if vel is None else np.asarray(vel, dtype=float)[:2]
        return self.controller.command(self._mission_time(view.now), p2, J, nb, obs_pos, obs_ids,
                                       measured_velocity=measured if view.pose_fresh else None)

    def _mission_time(self, now: float) -> float:
        return now - (self.mission_t0 or now)

    def _record_row(self, view: TickView, result: TickResult) -> dict[str, Any]:
        """The flight record row of one offboard tick, from what it saw and did (no decisions here)."""
        tel = self.flight.telemetry
        pose, cmd, decision = view.pose, result.cmd, result.decision
        row: dict[str, Any] = {"t": self._mission_time(view.now), "agent": self.cfg.agent_id,
                               "phase": self.phase.value, "action": decision.action.name,
                               "reasons": list(decision.reasons)}
        if cmd is not None:
            row.update({
                "J": cmd.J, "J_q": cmd.J_q, "gradient": list(np.asarray(cmd.gradient, dtype=float)),
                "gradient_valid": bool(cmd.gradient_valid), "avoiding": bool(cmd.avoiding),
                "obstacles": [{"id": int(i), "mode": {1: "mode1", 2: "mode2"}.get(int(m), str(m)), "frame_rad": float(a)}
                              for i, m, a in cmd.modes],
                "terms": {k: list(np.asarray(v, dtype=float)) for k, v in cmd.terms.items()},
            })
        ages = [p.age_s for p in view.peers]
        plan = view.plan
        row.update({
            "position": list(pose.position) if pose is not None else None,
            "v_cmd": list(result.v_cmd),
            "v_meas": list(tel.velocity) if tel.velocity is not None else None,
            "neighbours": len(view.peers),
            "neighbour_age_s": max(ages, default=0.0),
            "neighbour_ages_s": ages,
            "neighbour_horizon_s": max((p.horizon_s for p in view.peers), default=0.0),
            "neighbours_dropped": dict(view.dropped),
            "pose_age_s": view.pose_age_s,
            "delay_estimate_s": cmd.delay_s if cmd is not None else None,
            "lag_estimate_s": cmd.lag_s if cmd is not None else None,
            "model_error_s": cmd.model_error_s if cmd is not None else None,
            "predicted": list(cmd.predicted) if cmd is not None and cmd.predicted is not None else None,
            "pose_to_setpoint_s": (result.setpoint_t - pose.t_rx
                                   if result.setpoint_t is not None and pose is not None else None),
            "pose_fresh": view.pose_fresh,
            "trigger": plan.trigger if plan is not None else None,
            "late_s": plan.late_s if plan is not None else None,
            "loop_dt_s": self.stats.last_dt_s, "compute_s": time.monotonic() - view.now,
            "overruns": self.stats.overruns, "deadline_ticks": self.stats.deadline_ticks,
        })
        return row

    # ---- publish

    def _publish(self, view: TickView, result: TickResult | None) -> None:
        """Own state on the mesh: position (with when it was captured), measured velocity, J at
        that position (with the controller's J_q / shared signal when it ran on this very pose
        this tick), and while commanding, the commanded velocity (and the law's own prediction
        of where we will be, when it makes one)."""
        pose = view.pose
        cmd = result.cmd if result is not None else None
        J = cmd.J if cmd is not None else self.sensing.J(pose.position[:2])
        vel = self.flight.telemetry.velocity
        predicted = cmd.predicted if cmd is not None else None
        self.mesh.publish(OwnState(
            agent_id=self.cfg.agent_id, slot=self.cfg.slot, position=np.asarray(pose.position, dtype=float),
            velocity=np.asarray(vel if vel is not None else np.zeros(3), dtype=float),
            J=float(J), J_q=float(cmd.J_q if cmd is not None else J),
            shared_signal=float(cmd.shared_signal if cmd is not None else J),
            avoiding=bool(cmd.avoiding) if cmd is not None else False,
            phase="holding" if self.phase is Phase.OFFBOARD and self.last_action is Action.HOLD else self.phase.value,
            loop_hz=self.loop_hz,
            t_sample=pose.captured_at,
            v_cmd=result.v_cmd if result is not None else None,
            predicted=_finite2(predicted),
        ))

    def _journal_events(self, p2: np.ndarray, peers) -> None:
        """The thesis' console lines (Appendix A, Figure 49)."""
        hit = self.sensing.hit(p2, self.scenario.agents.agent_radius)
        if hit is not None and hit not in self._hit_logged:
            self._hit_logged.add(hit)
            self.say(f"obstacle hit at ({p2[0]:.2f}, {p2[1]:.2f}) m (obstacle {hit})", logging.WARNING)
        if not self._located_logged:
            positions = [p2] + [p.position for p in peers]
            if len(positions) == len(self.cfg.members):
                centroid = np.mean(positions, axis=0)
                tol = self.scenario.success_tolerance()
                target = np.asarray(self.scenario.target, dtype=float)
                if np.linalg.norm(centroid - target) <= tol:
                    self._located_logged = True
                    self.say(f"target located: centroid ({centroid[0]:.2f}, {centroid[1]:.2f}) m, "
                             f"{np.linalg.norm(centroid - target):.2f} m from the target, t = {self._t():.1f} s")
