"""What agents say to each other on the mesh, and the checks every received message passes.

Pure: bytes in, typed dataclasses out, no Zenoh, no clocks. A message that fails any
check raises :class:`Rejected` with a short ``reason`` (the counter it is counted under)
and a human ``detail``; the session counts it and drops it.

Encoding: compact JSON (UTF-8, no spaces), schema version ``v``. Why JSON: a state
message is ~300 bytes (measured in tests/mesh), 20 Hz x a dozen agents is < 100 kB/s on
a lab network, parsing takes ~10 us, it is readable with any Zenoh tool
(``z_sub -k 'swarm/**'``), and a version field lets the schema grow. A binary struct
would save ~200 bytes a message and nothing we need.

State message v2 (all numbers finite; frames: world, metres, m/s)::

    {"v":2, "id":3, "seq":1234, "boot":2868838400,
     "p":[x,y,z], "vel":[vx,vy,vz], "J":0.42, "Jq":0.40, "s":0.40,
     "slot":2, "avoid":false, "phase":"flying", "fl":"offboard",
     "modes":[[7,1],[9,2]], "hz":20.0, "nb":5, "ack":"9f0c2a1b3d4e5f60",
     "ts":8123.4561, "tx":8123.4572, "vc":[vx,vy], "pr":[x,y]}

v2 adds optional timing and intent, each absent (or null) when unknown: ``ts`` when the
position was sampled and ``tx`` when the message was sent, both on the SENDER's monotonic
clock [s] (clocks are not synchronised: a receiver learns the offset from the exchange, see
companion.mesh.clock), ``vc`` the velocity the sender commanded [m/s, world] and ``pr`` the
position it predicts for itself [m, world]. A v1 message (no such keys) is still accepted: its
ages fall back to the receive time. A v1-only build drops v2 under the ``version`` counter,
which says what is wrong instead of a vague schema error.

Command v1: ``{"v":1, "cmd":"start"|"stop"|"land", "cid":"<hex id>", "to":null|id, "by":"..."}``.
"""

from __future__ import annotations

import json
import math
import re
import secrets
from dataclasses import dataclass, field

SCHEMA_VERSION = 1         # commands
STATE_VERSION = 2          # states (what we send)
STATE_VERSIONS = (1, 2)    # states we accept
MAX_STATE_BYTES = 2048     # a state is a few hundred bytes; anything far larger is not ours
MAX_COMMAND_BYTES = 512
MAX_AGENT_ID = 65535
MAX_SLOT = 1023
MAX_SEQ = 2**53            # exact in a JSON double
MAX_POSITION_M = 1000.0    # |x|, |y|, |z|: no lab or field test is a kilometre wide
MAX_SPEED_MPS = 50.0       # per component
MAX_SIGNAL = 1e12
MAX_MODES = 64
MAX_NEIGHBOURS = 4096
MAX_LOOP_HZ = 10000.0
MAX_CLOCK_S = 1e10         # a monotonic clock reading [s]: centuries of uptime is not a clock
_NAME = re.compile(r"^[a-z][a-z0-9_]{0,23}$")   # phase and flight status words
_CID = re.compile(r"^[0-9a-f]{8,32}$")

COMMAND_KINDS = ("start", "stop", "land")

# Drop reasons (counter names). Keep them stable: tests and the launcher read them.
TOO_LARGE = "too_large"
NOT_JSON = "not_json"
SCHEMA = "schema"
VERSION = "version"
TYPE = "type"
NOT_FINITE = "not_finite"
OUT_OF_RANGE = "out_of_range"
ID_MISMATCH = "id_mismatch"
BAD_KEY = "bad_key"
STALE_SEQ = "stale_seq"
DUPLICATE_ID = "duplicate_id"  # another session publishes with our id (misconfigured twin?)
DUPLICATE_COMMAND = "duplicate_command"
NOT_FOR_ME = "not_for_me"


class Rejected(ValueError):
    """A message that fails validation. ``reason`` names the drop counter."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True)
class StateMessage:
    """One agent's state, published every control tick.

    position [m; world], velocity [m/s; world, measured], J: the agent's own signal
    sample, J_q: algorithm 1's shared value (None if the agent does not compute it),
    shared_signal: what neighbours must use in their gradient (J_q for algorithm 1,
    J for algorithm 2), slot: formation slot, avoiding: any obstacle mode active,
    phase: the agent's phase (e.g. "waiting", "flying", "holding", "landing"),
    flight: the autopilot's status word ("offboard", "hold", "landed", ...) or None,
    modes: (obstacle id, mode 1|2) per obstacle in the agent's table, loop_hz: its
    measured control rate, neighbours: how many fresh neighbours it uses.
    t_sample / t_send: when the position was sampled and when the message was sent [s, the
    sender's monotonic clock; None if unknown]. v_cmd: the velocity it commands (2,) [m/s,
    world], predicted: where it predicts itself (2,) [m, world]; None if it does not say.
    boot: a random number drawn at process start; a new value means the agent
    restarted (its seq starts again). last_command: the id of the last swarm command
    the agent acted on (None before any): how ``companion mission`` confirms delivery.
    """

    agent_id: int
    seq: int
    boot: int
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    J: float
    J_q: float | None
    shared_signal: float
    slot: int
    avoiding: bool = False
    phase: str = "idle"
    flight: str | None = None
    modes: tuple[tuple[int, int], ...] = ()
    loop_hz: float | None = None
    neighbours: int | None = None
    last_command: str | None = None
    t_sample: float | None = None
    t_send: float | None = None
    v_cmd: tuple[float, float] | None = None
    predicted: tuple[float, float] | None = None

    def encode(self) -> bytes:
        """Compact JSON; raises ValueError if the message would not pass our own checks."""
        d = {
            "v": STATE_VERSION,
            "id": self.agent_id,
            "seq": self.seq,
            "boot": self.boot,
            "p": [_num(v) for v in self.position],
            "vel": [_num(v) for v in self.velocity],
            "J": _num(self.J),
            "Jq": None if self.J_q is None else _num(self.J_q),
            "s": _num(self.shared_signal),
            "slot": self.slot,
            "avoid": bool(self.avoiding),
            "phase": self.phase,
            "fl": self.flight,
            "modes": [[int(i), int(m)] for i, m in self.modes],
            "hz": None if self.loop_hz is None else round(float(self.loop_hz), 2),
            "nb": self.neighbours,
            "ack": self.last_command,
        }
        # optional v2 keys go out only when known: a message stays as small as it needs to be
        if self.t_sample is not None:
            d["ts"] = _num(self.t_sample)
        if self.t_send is not None:
            d["tx"] = _num(self.t_send)
        if self.v_cmd is not None:
            d["vc"] = [_num(v) for v in self.v_cmd]
        if self.predicted is not None:
            d["pr"] = [_num(v) for v in self.predicted]
        data = json.dumps(d, separators=(",", ":"), allow_nan=False).encode()
        decode_state(data, self.agent_id)  # never send what a peer would drop
        return data


@dataclass(frozen=True)
class SwarmCommand:
    """An operator's command to the swarm. ``target`` None means every agent.

    ``command_id`` makes repeats idempotent: an agent acts once per id, however many
    copies arrive (the sender repeats a command to survive a lost first packet).
    """

    kind: str
    command_id: str = field(default_factory=lambda: secrets.token_hex(8))
    target: int | None = None
    issued_by: str = "operator"

    def encode(self) -> bytes:
        d = {"v": SCHEMA_VERSION, "cmd": self.kind, "cid": self.command_id, "to": self.target, "by": self.issued_by}
        data = json.dumps(d, separators=(",", ":")).encode()
        decode_command(data)
        return data


def new_boot_id() -> int:
    return secrets.randbits(32)


# --------------------------------------------------------------------------- checks


def _num(v) -> float:
    f = float(v)
    if not math.isfinite(f):
        raise ValueError(f"refusing to publish a non-finite number ({v!r})")
    return f


def _reject_constant(name: str):
    raise Rejected(NOT_FINITE, f"JSON constant {name} is not a finite number")


def _load(data: bytes, limit: int, versions: tuple[int, ...] = (SCHEMA_VERSION,)) -> dict:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise Rejected(TYPE, f"payload is {type(data).__name__}, not bytes")
    if len(data) > limit:
        raise Rejected(TOO_LARGE, f"{len(data)} bytes > limit {limit}")
    try:
        obj = json.loads(bytes(data).decode("utf-8"), parse_constant=_reject_constant)
    except Rejected:
        raise
    except (UnicodeDecodeError, ValueError, RecursionError) as e:
        raise Rejected(NOT_JSON, str(e)[:80]) from None
    if not isinstance(obj, dict):
        raise Rejected(SCHEMA, f"top level is {type(obj).__name__}, not an object")
    if "v" not in obj:
        raise Rejected(SCHEMA, "missing schema version 'v'")
    if type(obj["v"]) is not int or obj["v"] not in versions:
        spoken = " or ".join(str(v) for v in versions)
        raise Rejected(VERSION, f"schema version {obj['v']!r}, this build speaks {spoken}")
    return obj


def _int(obj: dict, key: str, lo: int, hi: int, optional: bool = False) -> int | None:
    v = obj.get(key)
    if v is None and optional:
        return None
    if type(v) is not int:  # bool is an int subclass: refuse it
        raise Rejected(TYPE, f"{key} must be an integer, got {type(v).__name__}")
    if not lo <= v <= hi:
        raise Rejected(OUT_OF_RANGE, f"{key}={v} outside [{lo}, {hi}]")
    return v


def _float(obj: dict, key: str, bound: float, optional: bool = False, lo: float | None = None) -> float | None:
    v = obj.get(key)
    if v is None and optional:
        return None
    if type(v) not in (int, float):
        raise Rejected(TYPE, f"{key} must be a number, got {type(v).__name__}")
    f = float(v)
    if not math.isfinite(f):
        raise Rejected(NOT_FINITE, f"{key} is not finite")
    low = -bound if lo is None else lo
    if not low <= f <= bound:
        raise Rejected(OUT_OF_RANGE, f"{key}={f:g} outside [{low:g}, {bound:g}]")
    return f


def _vec3(obj: dict, key: str, bound: float) -> tuple[float, float, float]:
    out = _vec(obj, key, bound, 3)
    return (out[0], out[1], out[2])


def _vec2(obj: dict, key: str, bound: float) -> tuple[float, float] | None:
    """An optional horizontal vector: absent or null is None."""
    if obj.get(key) is None:
        return None
    out = _vec(obj, key, bound, 2)
    return (out[0], out[1])


def _vec(obj: dict, key: str, bound: float, n: int) -> list[float]:
    v = obj.get(key)
    if not isinstance(v, list) or len(v) != n:
        raise Rejected(TYPE, f"{key} must be a list of {n} numbers")
    out = []
    for i, c in enumerate(v):
        if type(c) not in (int, float):
            raise Rejected(TYPE, f"{key}[{i}] must be a number, got {type(c).__name__}")
        f = float(c)
        if not math.isfinite(f):
            raise Rejected(NOT_FINITE, f"{key}[{i}] is not finite")
        if abs(f) > bound:
            raise Rejected(OUT_OF_RANGE, f"{key}[{i}]={f:g} beyond +-{bound:g}")
        out.append(f)
    return out


def _word(obj: dict, key: str, optional: bool = False) -> str | None:
    v = obj.get(key)
    if v is None and optional:
        return None
    if not isinstance(v, str) or not _NAME.match(v):
        raise Rejected(TYPE, f"{key} must be a short lower-case word, got {str(v)[:30]!r}")
    return v


def _cid(obj: dict, key: str, optional: bool = False) -> str | None:
    v = obj.get(key)
    if v is None and optional:
        return None
    if not isinstance(v, str) or not _CID.match(v):
        raise Rejected(TYPE, f"{key} must be 8-32 lower-case hex digits")
    return v


_STATE_KEYS_V1 = {"v", "id", "seq", "boot", "p", "vel", "J", "Jq", "s", "slot", "avoid", "phase", "fl", "modes",
                  "hz", "nb", "ack"}
_STATE_KEYS = {1: _STATE_KEYS_V1, 2: _STATE_KEYS_V1 | {"ts", "tx", "vc", "pr"}}
_STATE_REQUIRED = {"v", "id", "seq", "boot", "p", "vel", "J", "s", "slot"}


def decode_state(data: bytes, key_agent_id: int | None) -> StateMessage:
    """Validate and decode a state message received on ``.../agent/<key_agent_id>/state``.

    Raises :class:`Rejected` for anything we would not trust in the control law:
    wrong schema, wrong types, NaN or infinity, absurd values, an oversize payload, or
    an id in the body that is not the id in the key (one agent speaking for another).
    """
    obj = _load(data, MAX_STATE_BYTES, STATE_VERSIONS)
    extra = set(obj) - _STATE_KEYS[obj["v"]]
    missing = _STATE_REQUIRED - set(obj)
    if extra or missing:
        raise Rejected(SCHEMA, f"unknown keys {sorted(extra)}" if extra else f"missing keys {sorted(missing)}")
    agent_id = _int(obj, "id", 0, MAX_AGENT_ID)
    if key_agent_id is not None and agent_id != key_agent_id:
        raise Rejected(ID_MISMATCH, f"message claims agent {agent_id} on agent {key_agent_id}'s key")
    avoid = obj.get("avoid", False)
    if type(avoid) is not bool:
        raise Rejected(TYPE, "avoid must be true or false")
    modes_raw = obj.get("modes", [])
    if not isinstance(modes_raw, list) or len(modes_raw) > MAX_MODES:
        raise Rejected(TYPE, f"modes must be a list of at most {MAX_MODES} [id, mode] pairs")
    modes = []
    for m in modes_raw:
        if not (isinstance(m, list) and len(m) == 2 and all(type(x) is int for x in m)):
            raise Rejected(TYPE, "modes entries must be [obstacle_id, mode] integer pairs")
        if not (0 <= m[0] <= 2**31 - 1 and m[1] in (0, 1, 2)):
            raise Rejected(OUT_OF_RANGE, f"mode entry {m} (mode must be 0, 1 or 2)")
        modes.append((m[0], m[1]))
    return StateMessage(
        agent_id=agent_id,
        seq=_int(obj, "seq", 0, MAX_SEQ),
        boot=_int(obj, "boot", 0, 2**32 - 1),
        position=_vec3(obj, "p", MAX_POSITION_M),
        velocity=_vec3(obj, "vel", MAX_SPEED_MPS),
        J=_float(obj, "J", MAX_SIGNAL),
        J_q=_float(obj, "Jq", MAX_SIGNAL, optional=True),
        shared_signal=_float(obj, "s", MAX_SIGNAL),
        slot=_int(obj, "slot", 0, MAX_SLOT),
        avoiding=avoid,
        phase=_word(obj, "phase", optional=True) or "idle",
        flight=_word(obj, "fl", optional=True),
        modes=tuple(modes),
        loop_hz=_float(obj, "hz", MAX_LOOP_HZ, optional=True, lo=0.0),
        neighbours=_int(obj, "nb", 0, MAX_NEIGHBOURS, optional=True),
        last_command=_cid(obj, "ack", optional=True),
        t_sample=_float(obj, "ts", MAX_CLOCK_S, optional=True),
        t_send=_float(obj, "tx", MAX_CLOCK_S, optional=True),
        v_cmd=_vec2(obj, "vc", MAX_SPEED_MPS),
        predicted=_vec2(obj, "pr", MAX_POSITION_M),
    )


_COMMAND_KEYS = {"v", "cmd", "cid", "to", "by"}


def decode_command(data: bytes) -> SwarmCommand:
    """Validate and decode a swarm command."""
    obj = _load(data, MAX_COMMAND_BYTES)
    if set(obj) - _COMMAND_KEYS or not {"cmd", "cid"} <= set(obj):
        raise Rejected(SCHEMA, f"command keys {sorted(obj)}")
    kind = obj["cmd"]
    if kind not in COMMAND_KINDS:
        raise Rejected(SCHEMA, f"unknown command {str(kind)[:20]!r} (one of {', '.join(COMMAND_KINDS)})")
    cid = _cid(obj, "cid")
    target = _int(obj, "to", 0, MAX_AGENT_ID, optional=True)
    by = obj.get("by", "operator")
    if not isinstance(by, str) or len(by) > 64:
        raise Rejected(TYPE, "by must be a string of at most 64 characters")
    return SwarmCommand(kind, cid, target, by)
