"""The Zenoh peer session of one agent (or of an observer such as the swarm launcher).

Key space, under one swarm name::

    swarm/<name>/agent/<id>/state   an agent's StateMessage, every control tick
    swarm/<name>/alive/<id>         its liveliness token (presence)
    swarm/<name>/command            SwarmCommand: start / stop / land

Threading: zenoh-python has no asyncio API; its callbacks run on Zenoh's own threads.
Ours only decode, validate and store under a lock (microseconds, never blocking); the
agent's loop reads the lock-guarded tables (``neighbours``, ``alive``,
``poll_commands``), and if a loop was attached a command also wakes ``next_command``
through ``loop.call_soon_threadsafe``.

Freshness for the TTL is judged by local receive time (``time.monotonic``) and sequence,
never by the sender's clock alone: within one boot of a sender, a seq not above the last accepted one
is dropped; a new boot id (the sender restarted) is accepted and starts over. A peer
whose last state is older than ``ttl_s`` is not a neighbour. Liveliness says who is
up; with the lease shortened (``lease_s``) a crashed peer's token goes within about
a lease, but the TTL on states is what the controller must trust.

Ages on one clock: each accepted state that carries its send time updates that peer's
:class:`~companion.mesh.clock.ClockOffset` (reset when its boot changes), and the
:class:`PeerState` keeps the offset of the moment, so ``sample_age_s`` is the age of the
position the peer sampled, on our clock (see companion.mesh.clock for the assumptions).
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
from collections import Counter, OrderedDict, deque
from dataclasses import dataclass, field

from companion.mesh import messages as m
from companion.mesh.clock import ClockOffset
from companion.mesh.messages import Rejected, StateMessage, SwarmCommand

log = logging.getLogger(__name__)

_KEY_SEGMENT_OK = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-")


def state_key(swarm: str, agent_id: int | str) -> str:
    return f"swarm/{swarm}/agent/{agent_id}/state"


def alive_key(swarm: str, agent_id: int | str) -> str:
    return f"swarm/{swarm}/alive/{agent_id}"


def command_key(swarm: str) -> str:
    return f"swarm/{swarm}/command"


@dataclass(frozen=True)
class MeshConfig:
    """How to join the mesh.

    swarm: the swarm name (a key segment: letters, digits, _ and -).
    agent_id: this agent's id, or None with ``observer=True`` (subscribe to every
    state, publish none, declare no liveliness: the launcher, the mission CLI).
    listen / connect: Zenoh endpoints such as ``tcp/127.0.0.1:7447``. Scouting is
    off unless asked: a virtual swarm and every test use explicit loopback endpoints.
    ttl_s: a neighbour's state older than this [s, local receive time] is stale.
    lease_s: Zenoh link lease [s]; a dead peer's liveliness token lingers about this
    long (Zenoh's default is 10 s).
    """

    swarm: str
    agent_id: int | None = None
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip_scouting: bool = False
    ttl_s: float = 1.0
    lease_s: float = 3.0
    observer: bool = False

    def __post_init__(self) -> None:
        if not self.swarm or not set(self.swarm) <= _KEY_SEGMENT_OK:
            raise ValueError(f"swarm name {self.swarm!r}: use letters, digits, _ and - only (it is a Zenoh key segment)")
        if not self.observer and self.agent_id is None:
            raise ValueError("an agent's mesh session needs agent_id (or observer=True)")
        if self.agent_id is not None and not 0 <= self.agent_id <= m.MAX_AGENT_ID:
            raise ValueError(f"agent_id {self.agent_id} outside [0, {m.MAX_AGENT_ID}]")
        if not (self.ttl_s > 0 and self.lease_s > 0):
            raise ValueError("ttl_s and lease_s must be positive [s]")

    def zenoh_config(self):
        import zenoh

        c = zenoh.Config()
        c.insert_json5("mode", json.dumps("peer"))
        c.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        c.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        c.insert_json5("scouting/multicast/enabled", json.dumps(bool(self.multicast_scouting)))
        c.insert_json5("scouting/gossip/enabled", json.dumps(bool(self.gossip_scouting)))
        c.insert_json5("transport/link/tx/lease", json.dumps(max(100, int(self.lease_s * 1000))))
        c.insert_json5("transport/link/tx/keep_alive", json.dumps(4))
        return c


@dataclass(frozen=True)
class PeerState:
    """A peer's latest accepted state, when it arrived [s, this process' monotonic], and the
    peer's clock offset as estimated then (our clock minus its clock; None while unknown)."""

    state: StateMessage
    received_at: float
    clock_offset: float | None = None

    @property
    def agent_id(self) -> int:
        return self.state.agent_id

    def age_s(self, now: float | None = None) -> float:
        """Since we received it [s]."""
        return (time.monotonic() if now is None else now) - self.received_at

    @property
    def sampled_at(self) -> float:
        """When the peer sampled the position it sent, on our clock [s]; the receive time when
        the message has no sample time or the offset is not known yet."""
        ts, off = self.state.t_sample, self.clock_offset
        if ts is None or off is None:
            return self.received_at
        # never later than we got it: a sample cannot come from the future
        return min(ts + off, self.received_at)

    def sample_age_s(self, now: float | None = None) -> float:
        """Age of the peer's position sample on our clock [s]."""
        return (time.monotonic() if now is None else now) - self.sampled_at


@dataclass
class MeshStats:
    """Counters since open: received = accepted + sum(dropped)."""

    received: int = 0
    accepted: int = 0
    dropped: Counter = field(default_factory=Counter)
    commands_received: int = 0
    commands_accepted: int = 0
    commands_dropped: Counter = field(default_factory=Counter)
    published: int = 0

    def snapshot(self) -> dict:
        return {
            "received": self.received,
            "accepted": self.accepted,
            "dropped": dict(self.dropped),
            "commands_received": self.commands_received,
            "commands_accepted": self.commands_accepted,
            "commands_dropped": dict(self.commands_dropped),
            "published": self.published,
        }


class Mesh:
    """One Zenoh peer session on the swarm's key space. Use as a context manager or
    ``open()`` / ``close()``. Every method is safe to call from the asyncio loop."""

    def __init__(self, config: MeshConfig):
        self.config = config
        self.stats = MeshStats()
        self._lock = threading.Lock()
        self._peers: dict[int, PeerState] = {}
        self._last_seq: dict[int, tuple[int, int]] = {}  # agent -> (boot, seq)
        self._clocks: dict[int, ClockOffset] = {}          # agent -> its clock offset estimate
        self._alive: set[int] = set()
        self._commands: deque[SwarmCommand] = deque(maxlen=64)
        self._seen_commands: OrderedDict[str, None] = OrderedDict()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._command_queue: asyncio.Queue[SwarmCommand] | None = None
        self._session = None
        self._publisher = None
        self._command_publisher = None
        self._entities: list = []
        self._token = None

    # ------------------------------------------------------------------ lifecycle

    def open(self, loop: asyncio.AbstractEventLoop | None = None) -> "Mesh":
        """Open the session, subscribe, declare liveliness (not in observer mode).

        loop: the asyncio loop that ``next_command`` runs on; taken from the running
        loop when called inside one.
        """
        import zenoh

        if self._session is not None:  # already open (e.g. `with Mesh(cfg).open() as mesh`)
            return self
        if loop is None:
            try:
                loop = asyncio.get_running_loop()
            except RuntimeError:
                loop = None
        self._loop = loop
        if loop is not None:
            self._command_queue = asyncio.Queue(maxsize=64)
        cfg = self.config
        try:
            self._session = zenoh.open(cfg.zenoh_config())
        except zenoh.ZError as e:
            raise ConnectionError(
                f"mesh: cannot open the Zenoh session (listen {list(cfg.listen)}, connect {list(cfg.connect)}): {e}"
            ) from e
        s = self._session
        # REMOTE: our own publications are not echoed back to us
        self._entities.append(
            s.declare_subscriber(state_key(cfg.swarm, "*"), self._on_state, allowed_origin=zenoh.Locality.REMOTE)
        )
        self._entities.append(s.declare_subscriber(command_key(cfg.swarm), self._on_command))
        self._entities.append(
            s.liveliness().declare_subscriber(alive_key(cfg.swarm, "*"), self._on_alive, history=True)
        )
        # commands are rare and must not be dropped by a full local queue
        self._command_publisher = s.declare_publisher(
            command_key(cfg.swarm), congestion_control=zenoh.CongestionControl.BLOCK
        )
        if not cfg.observer:
            self._publisher = s.declare_publisher(state_key(cfg.swarm, cfg.agent_id))
            self._token = s.liveliness().declare_token(alive_key(cfg.swarm, cfg.agent_id))
        return self

    def close(self) -> None:
        """Undeclare everything and close the session (peers see our token go at once)."""
        session, self._session = self._session, None
        if session is None:
            return
        for ent in [self._token, self._publisher, self._command_publisher, *self._entities]:
            if ent is not None:
                try:
                    ent.undeclare()
                except Exception:  # already gone with the session: nothing to release
                    pass
        self._token = self._publisher = self._command_publisher = None
        self._entities.clear()
        session.close()

    def __enter__(self) -> "Mesh":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    async def __aenter__(self) -> "Mesh":
        return self.open(asyncio.get_running_loop())

    async def __aexit__(self, *exc) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._session is not None

    # ------------------------------------------------------------------ publishing

    def publish_state(self, msg: StateMessage) -> int:
        """Publish our state (validated first: raises ValueError rather than send what a
        peer would drop). Returns the encoded size [bytes]."""
        if self.config.observer or self._publisher is None:
            raise RuntimeError("mesh: publish_state on an observer or closed session")
        if msg.agent_id != self.config.agent_id:
            raise ValueError(f"state for agent {msg.agent_id} on agent {self.config.agent_id}'s session")
        data = msg.encode()
        self._publisher.put(data)
        self.stats.published += 1
        return len(data)

    def send_command(self, kind: str, target: int | None = None, *, repeats: int = 1,
                     command_id: str | None = None, issued_by: str = "operator") -> SwarmCommand:
        """Send start / stop / land to everyone (target None) or to one agent.

        repeats > 1 sends the same command id again (receivers act once per id), to
        survive a copy lost while routes are still forming.
        """
        if self._command_publisher is None:
            raise RuntimeError("mesh: send_command on a closed session")
        cmd = SwarmCommand(kind, target=target, issued_by=issued_by) if command_id is None else SwarmCommand(
            kind, command_id, target, issued_by
        )
        data = cmd.encode()
        for _ in range(max(1, repeats)):
            self._command_publisher.put(data)
        return cmd

    # ------------------------------------------------------------------ reading

    def neighbours(self, now: float | None = None, ttl_s: float | None = None) -> list[PeerState]:
        """Peers (not us) whose latest state is younger than the TTL, by agent id."""
        now = time.monotonic() if now is None else now
        ttl = self.config.ttl_s if ttl_s is None else ttl_s
        with self._lock:
            peers = list(self._peers.values())
        return sorted((p for p in peers if now - p.received_at <= ttl), key=lambda p: p.agent_id)

    def latest(self) -> dict[int, PeerState]:
        """Every peer's latest accepted state, stale ones included (the observer's view)."""
        with self._lock:
            return dict(self._peers)

    def alive(self) -> set[int]:
        """Agent ids whose liveliness token is present (ourselves included)."""
        with self._lock:
            out = set(self._alive)
        if not self.config.observer and self._token is not None:
            out.add(self.config.agent_id)
        return out

    def poll_commands(self) -> list[SwarmCommand]:
        """Commands for us received since the last poll (each command id once), oldest first."""
        with self._lock:
            out = list(self._commands)
            self._commands.clear()
        return out

    async def next_command(self) -> SwarmCommand:
        """Wait for the next command (needs the loop given to / running at ``open``).
        Commands read by ``next_command`` are not returned by ``poll_commands`` again."""
        if self._command_queue is None:
            raise RuntimeError("mesh: next_command needs an asyncio loop at open()")
        cmd = await self._command_queue.get()
        with self._lock:
            try:
                self._commands.remove(cmd)
            except ValueError:
                pass
        return cmd

    # ------------------------------------------------------------------ Zenoh callbacks (Zenoh threads)

    def _drop(self, reason: str, detail: str, key: str) -> None:
        with self._lock:
            self.stats.dropped[reason] += 1
        log.debug("mesh: dropped state on %s: %s: %s", key, reason, detail)

    def _on_state(self, sample) -> None:
        now = time.monotonic()
        key = str(sample.key_expr)
        try:
            with self._lock:
                self.stats.received += 1
            parts = key.split("/")
            if len(parts) != 5 or not parts[3].isdigit() or len(parts[3]) > 6:
                raise Rejected(m.BAD_KEY, f"key {key[:80]!r} is not swarm/<name>/agent/<id>/state")
            key_id = int(parts[3])
            if len(sample.payload) > m.MAX_STATE_BYTES:  # before copying a huge payload
                raise Rejected(m.TOO_LARGE, f"{len(sample.payload)} bytes > limit {m.MAX_STATE_BYTES}")
            msg = m.decode_state(sample.payload.to_bytes(), key_id)
            if not self.config.observer and msg.agent_id == self.config.agent_id:
                if not self.stats.dropped[m.DUPLICATE_ID]:
                    log.warning("mesh: another session publishes states as agent %d: two drones with the same "
                                "agent id? (dropping them)", msg.agent_id)
                raise Rejected(m.DUPLICATE_ID, "a state with our own id from another session")
            with self._lock:
                last = self._last_seq.get(msg.agent_id)
                if last is not None and last[0] == msg.boot and msg.seq <= last[1]:
                    self.stats.dropped[m.STALE_SEQ] += 1
                    return
                if last is not None and last[0] != msg.boot:
                    # A new boot id is a restart only once the old boot has gone quiet: a
                    # replayed or delayed message of another boot must not take over a live peer.
                    prev = self._peers.get(msg.agent_id)
                    if prev is not None and now - prev.received_at < self.config.ttl_s:
                        self.stats.dropped[m.STALE_SEQ] += 1
                        return
                if last is not None and last[0] != msg.boot:
                    self._clocks.pop(msg.agent_id, None)   # a restarted peer may run on another clock
                self._last_seq[msg.agent_id] = (msg.boot, msg.seq)
                offset = None
                if msg.t_send is not None:
                    clock = self._clocks.setdefault(msg.agent_id, ClockOffset())
                    clock.add(msg.t_send, now)
                    offset = clock.offset
                self._peers[msg.agent_id] = PeerState(msg, now, offset)
                self.stats.accepted += 1
        except Rejected as e:
            self._drop(e.reason, e.detail, key)
        except Exception as e:  # never let a peer's bytes kill Zenoh's thread
            self._drop("internal", repr(e)[:80], key)
            log.exception("mesh: unexpected error on a state message")

    def _on_command(self, sample) -> None:
        try:
            with self._lock:
                self.stats.commands_received += 1
            if len(sample.payload) > m.MAX_COMMAND_BYTES:
                raise Rejected(m.TOO_LARGE, f"command of {len(sample.payload)} bytes")
            cmd = m.decode_command(sample.payload.to_bytes())
            cfg = self.config
            with self._lock:
                if cmd.command_id in self._seen_commands:
                    self.stats.commands_dropped[m.DUPLICATE_COMMAND] += 1
                    return
                self._seen_commands[cmd.command_id] = None
                while len(self._seen_commands) > 1024:
                    self._seen_commands.popitem(last=False)
                if cmd.target is not None and not cfg.observer and cmd.target != cfg.agent_id:
                    self.stats.commands_dropped[m.NOT_FOR_ME] += 1
                    return
                self.stats.commands_accepted += 1
                self._commands.append(cmd)
            if self._loop is not None and self._command_queue is not None:
                try:
                    self._loop.call_soon_threadsafe(self._enqueue_command, cmd)
                except RuntimeError:  # loop closed: the poll table still has it
                    pass
        except Rejected as e:
            with self._lock:
                self.stats.commands_dropped[e.reason] += 1
        except Exception:
            with self._lock:
                self.stats.commands_dropped["internal"] += 1
            log.exception("mesh: unexpected error on a command")

    def _enqueue_command(self, cmd: SwarmCommand) -> None:
        """On the loop: queue for next_command, dropping the oldest if nobody is awaiting."""
        q = self._command_queue
        if q is None:
            return
        if q.full():
            q.get_nowait()
        q.put_nowait(cmd)

    def _on_alive(self, sample) -> None:
        import zenoh

        tail = str(sample.key_expr).rsplit("/", 1)[-1]
        if not tail.isdigit() or len(tail) > 6:
            return
        agent = int(tail)
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(agent)
            else:
                self._alive.discard(agent)
