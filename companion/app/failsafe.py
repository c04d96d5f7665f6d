"""The agent's failsafes as pure state machines: no clocks, no I/O, no asyncio.

Each monitor takes the time ``now`` [s, monotonic] and what the agent observed, and returns a
verdict; :class:`FailsafeSupervisor` combines them into one :class:`Decision` per control tick,
by priority. The agent loop (``companion.app.agent``) feeds them and acts; the tests drive them
with made-up times. What each failsafe does:

- stale pose: no fresh pose for ``pose_stale_hold_s`` (of time our loop was awake, as every
  age here: see :class:`AwakeAge`) -> HOLD (zero velocity); for ``pose_stale_land_s`` -> LAND (latched: a pose that comes back does not undo a landing).
- autopilot link: no telemetry, or MAVSDK reporting disconnected, for ``link_lost_s`` of time
  our own loop was awake -> STOP commanding (nothing reaches PX4 anyway; its own offboard-loss
  failsafe takes over) and say so. A late packet after our loop was starved is not a loss.
- offboard guard: once in offboard, a mode we did not ask for means the pilot (or PX4's own
  failsafe) took the vehicle: stop commanding and never start offboard again (latched).
- neighbours: a swarm with peers that sees none for ``neighbours_lost_hold_s`` -> HOLD until
  one comes back (the gradient estimate needs them). A swarm of one holds from the start
  (``hold_when_alone``): with no neighbour the gradient rests on the agent's own samples alone,
  and an estimator's noise (PX4's EKF) spreads those into a gradient that is not the signal's.
- stalled loop: :class:`StallDetector` runs in the watchdog thread (companion.flight.watchdog).
- start barrier: :class:`StartBarrier` waits for the expected members' liveliness, with a timeout.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field


class Action(enum.IntEnum):
    """What the agent does this tick, in increasing priority (max wins)."""

    FLY = 0      # send the controller's velocity
    HOLD = 1     # send zero velocity, stay in offboard, resume when the cause clears
    LAND = 2     # leave offboard through PX4's LAND, then exit
    STOP = 3     # send nothing: the autopilot is not ours (link lost, pilot took over)


class PoseVerdict(enum.Enum):
    OK = "ok"
    HOLD = "hold"
    LAND = "land"


@dataclass
class PoseStaleness:
    """Stale pose -> hold, longer -> land. ``last_pose_t`` None = never had a pose."""

    hold_after_s: float
    land_after_s: float
    _landing: bool = False
    _age: "AwakeAge" = field(default_factory=lambda: AwakeAge())

    def update(self, now: float, last_pose_t: float | None) -> PoseVerdict:
        """``now`` and ``last_pose_t`` on one clock; the age counts only time our loop was
        awake (:class:`AwakeAge`): a pose that waited for a starved loop is not stale."""
        age = self._age.update(now, last_pose_t)
        if self._landing:
            return PoseVerdict.LAND
        if age is None:
            return PoseVerdict.HOLD
        if age >= self.land_after_s:
            self._landing = True
            return PoseVerdict.LAND
        if age >= self.hold_after_s:
            return PoseVerdict.HOLD
        return PoseVerdict.OK


# A tick interval up to this long is counted in full in a datum's age; a longer one (our own
# loop or process was not running) only this much: a packet that waited for us is late, not lost.
AWAKE_CREDIT_S = 0.1


@dataclass
class AwakeAge:
    """The age of the latest datum on a clock that runs only while our loop is awake.

    Each update advances the clock by the time since the previous update, counted up to
    :data:`AWAKE_CREDIT_S`. When the agent's loop (or its whole process) was starved, what it
    did not see meanwhile was waiting in a socket or a queue: that gap is ours, and it must
    not make a datum look old. A source that is really silent ages while we are awake, and a
    monitor trips after its limit of that (later only when we ourselves are badly starved).
    """

    _prev_now: float | None = None
    _clock: float = 0.0
    _seen_t: float | None = None
    _at: float | None = None

    def update(self, now: float, t: float | None) -> float | None:
        """Age [s] of the datum stamped ``t`` [s, same clock as ``now``]; None before any."""
        first = self._prev_now is None
        step = 0.0 if first else min(max(now - self._prev_now, 0.0), AWAKE_CREDIT_S)
        self._prev_now = now
        self._clock += step
        if t is not None and t != self._seen_t:
            self._seen_t = t
            real = max(now - t, 0.0)
            # It arrived since the previous update: at most that long ago on this clock.
            self._at = self._clock - (real if first else min(real, step))
        return None if self._at is None else self._clock - self._at


@dataclass
class LinkMonitor:
    """Autopilot link: lost when telemetry has been silent, or MAVSDK has said disconnected,
    for ``lost_after_s`` of time our loop was awake (:class:`AwakeAge`). MAVSDK's
    "disconnected" is its own heartbeat timeout, judged by a thread that a busy machine
    delays just as much: it counts only while it lasts, on the same clock."""

    lost_after_s: float
    lost: bool = False
    _telemetry: AwakeAge = field(default_factory=AwakeAge)
    _connection: AwakeAge = field(default_factory=AwakeAge)

    def update(self, now: float, last_telemetry_t: float | None, connected: bool) -> bool:
        """Returns True while the link is lost."""
        silent = self._telemetry.update(now, last_telemetry_t)
        # "connected" is a datum stamped now whenever MAVSDK says so.
        disconnected = self._connection.update(now, now if connected else None)
        self.lost = (silent is None or silent >= self.lost_after_s
                     or disconnected is None or disconnected >= self.lost_after_s)
        return self.lost


class OffboardState(enum.Enum):
    NOT_ENGAGED = "not_engaged"   # before offboard start
    ENGAGED = "engaged"           # the autopilot reports OFFBOARD and we command it
    RELEASED = "released"         # we left offboard ourselves (hold / land)
    TAKEN_OVER = "taken_over"     # somebody else changed the mode: latched


@dataclass
class OffboardGuard:
    """The pilot wins: after we engaged offboard, a mode change we did not ask for is final."""

    state: OffboardState = OffboardState.NOT_ENGAGED
    taken_over_mode: str | None = None

    def engaged(self) -> None:
        """The autopilot confirmed OFFBOARD after our start()."""
        if self.state is not OffboardState.TAKEN_OVER:
            self.state = OffboardState.ENGAGED

    def released(self) -> None:
        """We ourselves leave offboard (land, hold): later mode changes are expected."""
        if self.state is OffboardState.ENGAGED:
            self.state = OffboardState.RELEASED

    def update(self, mode: str | None) -> OffboardState:
        if self.state is OffboardState.ENGAGED and mode is not None and mode != "OFFBOARD":
            self.state = OffboardState.TAKEN_OVER
            self.taken_over_mode = mode
        return self.state

    def may_start_offboard(self) -> bool:
        """Never re-enter offboard after a take-over (or after we released it)."""
        return self.state is OffboardState.NOT_ENGAGED

    def may_command(self) -> bool:
        return self.state is OffboardState.ENGAGED


@dataclass
class NeighbourTimeout:
    """No neighbour for ``hold_after_s`` -> hold, until one is back. A swarm of one holds
    throughout when ``hold_when_alone``."""

    hold_after_s: float
    hold_when_alone: bool = True
    _last_seen_t: float | None = None

    def update(self, now: float, neighbour_count: int, expects_peers: bool) -> bool:
        """Returns True while the agent should hold for lack of neighbours."""
        if not expects_peers:
            return self.hold_when_alone
        # The clock starts at the first tick: a swarm that never saw anyone holds too.
        if neighbour_count > 0 or self._last_seen_t is None:
            self._last_seen_t = now
        return neighbour_count == 0 and (now - self._last_seen_t) >= self.hold_after_s


@dataclass
class StallDetector:
    """The event loop beats at each tick; silent for ``timeout_s`` -> stalled (watchdog thread).

    ``update`` returns "stall" once per stall (on the transition), "escalate" once when the
    stall has lasted ``escalate_after_s``, "recovered" on the first beat after a stall, else None.
    """

    timeout_s: float
    escalate_after_s: float | None = None
    stalled: bool = False
    escalated: bool = False
    _beat_seen_at_stall: float | None = None

    def update(self, now: float, last_beat_t: float) -> str | None:
        age = now - last_beat_t
        if not self.stalled:
            if age >= self.timeout_s:
                self.stalled = True
                self._beat_seen_at_stall = last_beat_t
                return "stall"
            return None
        if last_beat_t != self._beat_seen_at_stall:
            self.stalled = False
            return "recovered"
        if self.escalate_after_s is not None and not self.escalated and age >= self.escalate_after_s:
            self.escalated = True
            return "escalate"
        return None


class BarrierVerdict(enum.Enum):
    WAITING = "waiting"
    PASSED = "passed"
    TIMED_OUT = "timed_out"


@dataclass
class StartBarrier:
    """Wait until every expected member is alive (mesh liveliness), at most ``timeout_s``."""

    expected: frozenset[int]
    timeout_s: float
    started_t: float | None = None
    verdict: BarrierVerdict = BarrierVerdict.WAITING

    def missing(self, alive: set[int] | frozenset[int]) -> list[int]:
        return sorted(self.expected - set(alive))

    def update(self, now: float, alive: set[int] | frozenset[int]) -> BarrierVerdict:
        if self.verdict is not BarrierVerdict.WAITING:
            return self.verdict
        if self.started_t is None:
            self.started_t = now
        if not self.missing(alive):
            self.verdict = BarrierVerdict.PASSED
        elif now - self.started_t >= self.timeout_s:
            self.verdict = BarrierVerdict.TIMED_OUT
        return self.verdict


@dataclass(frozen=True)
class TickInputs:
    """What the supervisor looks at each tick (times in seconds, monotonic)."""

    now: float
    last_pose_t: float | None
    last_telemetry_t: float | None
    connected: bool
    flight_mode: str | None
    neighbour_count: int
    expects_peers: bool
    stop_requested: bool = False      # mission `stop`: hold until `start`
    land_requested: bool = False      # mission `land`, SIGTERM with on_sigterm land, mission timeout
    watchdog_tripped: bool = False    # the loop stalled earlier: do not trust it, land


@dataclass(frozen=True)
class Decision:
    action: Action
    reasons: tuple[str, ...] = ()


@dataclass
class FailsafeSupervisor:
    """All flight-time failsafes combined; the highest-priority action wins."""

    pose: PoseStaleness
    link: LinkMonitor
    offboard: OffboardGuard
    neighbours: NeighbourTimeout
    _last: Decision = field(default_factory=lambda: Decision(Action.HOLD, ("not started",)))

    @classmethod
    def from_settings(cls, fs) -> "FailsafeSupervisor":
        """``fs``: companion.config.FailsafeSettings."""
        return cls(
            pose=PoseStaleness(fs.pose_stale_hold_s, fs.pose_stale_land_s),
            link=LinkMonitor(fs.link_lost_s),
            offboard=OffboardGuard(),
            neighbours=NeighbourTimeout(fs.neighbours_lost_hold_s, getattr(fs, "hold_when_alone", True)),
        )

    def step(self, x: TickInputs) -> Decision:
        actions: list[tuple[Action, str]] = []
        if self.link.update(x.now, x.last_telemetry_t, x.connected):
            actions.append((Action.STOP, "autopilot link lost"))
        state = self.offboard.update(x.flight_mode if not self.link.lost else None)
        if state is OffboardState.TAKEN_OVER:
            actions.append((Action.STOP, f"offboard left for {self.offboard.taken_over_mode}: the pilot has it"))
        verdict = self.pose.update(x.now, x.last_pose_t)
        if verdict is PoseVerdict.LAND:
            actions.append((Action.LAND, "pose stale too long"))
        elif verdict is PoseVerdict.HOLD:
            actions.append((Action.HOLD, "pose stale"))
        if x.watchdog_tripped:
            actions.append((Action.LAND, "control loop stalled"))
        if x.land_requested:
            actions.append((Action.LAND, "land requested"))
        if self.neighbours.update(x.now, x.neighbour_count, x.expects_peers):
            actions.append((Action.HOLD, "no neighbours" if x.expects_peers
                            else "alone: no neighbours to estimate the gradient with"))
        if x.stop_requested:
            actions.append((Action.HOLD, "stop requested"))
        if not actions:
            self._last = Decision(Action.FLY)
        else:
            top = max(a for a, _ in actions)
            self._last = Decision(top, tuple(r for a, r in actions if a == top))
        return self._last
