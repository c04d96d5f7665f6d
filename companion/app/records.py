"""Flight records: one MCAP file per flight, one message per control tick.

MCAP because Foxglove, ``mcap`` CLI and ROS 2 tooling read it directly; the channels are JSON
with a JSON Schema, so Foxglove plots every field without a plug-in. Topics:

- ``/agent/tick`` (schema ``companion.AgentTick``): what the thesis' data saving kept (3.1):
  position, J, J_q, gradient and whether it was valid, each obstacle's mode and frame, the
  formation / gradient / avoidance / safety terms, commanded and measured velocity, neighbour
  count, the age of their data and those left out (by reason), the own pose's age and the
  pose -> setpoint time, plus the failsafe action and loop timing (what woke the tick).
- ``/agent/event`` (schema ``companion.AgentEvent``): phase changes, failsafes, journal lines.
- ``/agent/transform`` (Foxglove's ``foxglove.FrameTransform``): the agent's frame
  ``agent<id>`` in the frame ``world`` at each tick, which Foxglove's 3D panel draws.
- ``/agent/log`` (``foxglove.Log``): each event again, for Foxglove's Log panel.

Writing happens on a writer thread fed by a bounded queue, so a slow SD card never delays the
control loop: ``record()`` only enqueues (a full queue drops the tick and counts it). Chunks
are small (32 KiB at most) and the one in progress is closed and written every second, so a
crash or a power cut loses at most that second. Such a file has no summary or footer, which
the standard MCAP reader starts from: :func:`read_records` reads it up to its last complete
chunk, and :func:`repair_record` (``companion records repair``, which the swarm launcher runs
on every record it collects) rewrites it so that any MCAP reader opens it.
Vectors are lists in the world frame (x, y [, z]) [m] or [m/s]; times in seconds.
"""

from __future__ import annotations

import json
import math
import os
import queue
import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

TICK_SCHEMA: dict[str, Any] = {
    "title": "companion.AgentTick",
    "description": "One control tick of one agent. World frame (x, y horizontal, z up), metres, seconds.",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "seconds since mission start"},
        "agent": {"type": "integer"},
        "phase": {"type": "string"},
        "action": {"type": "string", "description": "FLY | HOLD | LAND | STOP"},
        "reasons": {"type": "array", "items": {"type": "string"}},
        "position": {"type": "array", "items": {"type": "number"}, "description": "[m, world] x, y, z"},
        "J": {"type": "number"},
        "J_q": {"type": "number"},
        "gradient": {"type": "array", "items": {"type": "number"}},
        "gradient_valid": {"type": "boolean"},
        "avoiding": {"type": "boolean"},
        "obstacles": {"type": "array", "items": {"type": "object", "properties": {
            "id": {"type": "integer"}, "mode": {"type": "string"}, "frame_rad": {"type": "number"}}}},
        "terms": {"type": "object", "additionalProperties": {"type": "array", "items": {"type": "number"}},
                  "description": "velocity terms [m/s, world]: formation, gradient, avoidance, safety"},
        "v_cmd": {"type": "array", "items": {"type": "number"}, "description": "commanded [m/s, world]"},
        "v_meas": {"type": "array", "items": {"type": "number"}, "description": "measured [m/s, world]"},
        "neighbours": {"type": "integer"},
        "neighbour_age_s": {"type": "number",
                            "description": "oldest neighbour position used: its sample's age on our clock [s]"},
        "neighbour_ages_s": {"type": "array", "items": {"type": "number"},
                             "description": "each used neighbour's sample age, by slot [s]"},
        "neighbour_horizon_s": {"type": "number",
                                "description": "longest prediction of a neighbour to the tick's time [s]"},
        "neighbours_dropped": {"type": "object", "additionalProperties": {"type": "integer"},
                               "description": "neighbours left out this tick, by reason (stale, not_member, ...)"},
        "pose_age_s": {"type": "number", "description": "own pose's age at tick start, from its capture [s]"},
        "pose_to_setpoint_s": {"type": "number",
                               "description": "pose reached this process -> setpoint handed to MAVSDK [s]"},
        "pose_fresh": {"type": "boolean", "description": "the pose is a new sample (no earlier tick used it)"},
        "trigger": {"type": "string", "description": "pose (a new pose) | deadline (none within the deadline)"},
        "late_s": {"type": "number", "description": "how long after it was due the tick started [s]"},
        "loop_dt_s": {"type": "number", "description": "time since the previous tick [s]"},
        "compute_s": {"type": "number", "description": "time spent in this tick [s]"},
        "overruns": {"type": "integer", "description": "ticks so far that started over a period after due"},
        "deadline_ticks": {"type": "integer", "description": "ticks so far that ran without a new pose"},
    },
}

EVENT_SCHEMA: dict[str, Any] = {
    "title": "companion.AgentEvent",
    "type": "object",
    "properties": {"t": {"type": "number"}, "agent": {"type": "integer"}, "level": {"type": "string"},
                   "text": {"type": "string"}},
}


# Foxglove's well-known schemas (foxglove-sdk, schemas/jsonschema): a channel whose schema has
# this name and the jsonschema encoding is drawn by Foxglove's own panels (3D, Log). Only the
# fields we write are spelled out; the names and required fields are Foxglove's.
_TIME = {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                          "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_XYZ = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}, "required": list("xyz")}
_XYZW = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}, "required": list("xyzw")}
FRAME_TRANSFORM_SCHEMA: dict[str, Any] = {
    "title": "foxglove.FrameTransform",
    "description": "Where the agent is: its frame in the world frame (x, y horizontal, z up) [m]",
    "type": "object",
    "properties": {"timestamp": _TIME, "parent_frame_id": {"type": "string"},
                   "child_frame_id": {"type": "string"},
                   "translation": {**_XYZ, "title": "foxglove.Vector3"},
                   "rotation": {**_XYZW, "title": "foxglove.Quaternion"}},
    "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
}
LOG_SCHEMA: dict[str, Any] = {
    "title": "foxglove.Log",
    "description": "A journal line of the agent",
    "type": "object",
    "properties": {"timestamp": _TIME,
                   "level": {"type": "integer", "description": "1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
                   "message": {"type": "string"}, "name": {"type": "string"},
                   "file": {"type": "string"}, "line": {"type": "integer", "minimum": 0}},
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}
WORLD_FRAME = "world"
# foxglove.LogLevel by the journal's level names
_LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "critical": 5}


def _foxglove_time(t_ns: int) -> dict[str, int]:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def frame_transform(agent_id: int, position, t_ns: int) -> dict[str, Any] | None:
    """The agent's frame in the world frame at ``t_ns`` (its pose for Foxglove's 3D panel), or
    None without a finite position. The record has no attitude: the rotation is the identity."""
    if position is None or len(position) < 3:
        return None
    x, y, z = (float(v) for v in position[:3])
    if not all(math.isfinite(v) for v in (x, y, z)):
        return None
    return {"timestamp": _foxglove_time(t_ns), "parent_frame_id": WORLD_FRAME,
            "child_frame_id": f"agent{agent_id}", "translation": {"x": x, "y": y, "z": z},
            "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def log_entry(agent_id: int, event: dict[str, Any], t_ns: int) -> dict[str, Any]:
    """A journal event as a foxglove.Log (what Foxglove's Log panel lists)."""
    return {"timestamp": _foxglove_time(t_ns), "level": _LOG_LEVELS.get(str(event.get("level")), 0),
            "message": str(event.get("text", "")), "name": f"agent{agent_id}", "file": "", "line": 0}


def _clean(value: Any) -> Any:
    """JSON has no NaN: non-finite numbers become null (a reader sees 'unknown', not a crash)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if hasattr(value, "tolist"):
        return _clean(value.tolist())
    if hasattr(value, "item"):
        return _clean(value.item())
    return value


class FlightRecorder:
    """Writes ``<directory>/<swarm>-agent<id>-<UTC time>.mcap`` from its own thread."""

    def __init__(self, directory: Path, swarm: str, agent_id: int, *, max_queue: int = 2000,
                 metadata: dict[str, str] | None = None) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        self.path = directory / f"{swarm}-agent{agent_id}-{stamp}.mcap"
        n = 1
        while self.path.exists():
            n += 1
            self.path = directory / f"{swarm}-agent{agent_id}-{stamp}-{n}.mcap"
        self.agent_id = agent_id
        self.dropped = 0
        self.written = 0
        self._queue: queue.Queue = queue.Queue(maxsize=max_queue)
        self._metadata = dict(metadata or {})
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="flight-recorder", daemon=True)
        self._thread.start()

    def record(self, tick: dict[str, Any]) -> None:
        """Enqueue one tick (never blocks)."""
        self._put(("tick", time.time_ns(), tick))

    def event(self, text: str, t: float, level: str = "info") -> None:
        self._put(("event", time.time_ns(), {"t": t, "agent": self.agent_id, "level": level, "text": text}))

    def _put(self, item) -> None:
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    def close(self, timeout_s: float = 5.0) -> None:
        """Flush and finish the file (MCAP summary and index written)."""
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join(timeout_s)
        if self._error is not None:
            raise RuntimeError(f"flight record {self.path} failed: {self._error}") from self._error

    def _run(self) -> None:
        from mcap.writer import Writer

        from companion.priority import yield_priority

        yield_priority()   # a record that is written late is fine; a control tick that is late is not
        try:
            with open(self.path, "wb") as f:
                w = Writer(f, chunk_size=32 * 1024)
                w.start(profile="", library="companion")
                tick_schema = w.register_schema("companion.AgentTick", "jsonschema", json.dumps(TICK_SCHEMA).encode())
                event_schema = w.register_schema("companion.AgentEvent", "jsonschema", json.dumps(EVENT_SCHEMA).encode())
                transform_schema = w.register_schema("foxglove.FrameTransform", "jsonschema",
                                                     json.dumps(FRAME_TRANSFORM_SCHEMA).encode())
                log_schema = w.register_schema("foxglove.Log", "jsonschema", json.dumps(LOG_SCHEMA).encode())
                channels = {
                    "tick": w.register_channel("/agent/tick", "json", tick_schema),
                    "event": w.register_channel("/agent/event", "json", event_schema),
                    "transform": w.register_channel("/agent/transform", "json", transform_schema),
                    "log": w.register_channel("/agent/log", "json", log_schema),
                }
                if self._metadata:
                    w.add_metadata("companion", self._metadata)
                seq = 0
                last_flush = time.monotonic()
                while True:
                    try:
                        item = self._queue.get(timeout=0.5)
                    except queue.Empty:
                        item = ()
                    if time.monotonic() - last_flush >= 1.0:
                        # the chunk in progress is closed and written: a killed agent's record
                        # loses at most this second, not a whole chunk
                        if hasattr(w, "flush"):
                            w.flush()
                        else:   # an mcap older than 1.6 cannot close a chunk early
                            f.flush()
                        last_flush = time.monotonic()
                    if item is None:
                        break
                    if item == ():
                        continue
                    kind, t_ns, payload = item
                    # beside each row, what Foxglove's own panels draw: the pose, the journal line
                    extra = (frame_transform(self.agent_id, payload.get("position"), t_ns) if kind == "tick"
                             else log_entry(self.agent_id, payload, t_ns))
                    for channel, data in ((kind, payload), ("transform" if kind == "tick" else "log", extra)):
                        if data is None:
                            continue
                        seq += 1
                        w.add_message(channels[channel], log_time=t_ns, publish_time=t_ns, sequence=seq,
                                      data=json.dumps(_clean(data), separators=(",", ":")).encode())
                    self.written += 1
                w.finish()
        except BaseException as e:  # reported by close(); the flight goes on without a record
            self._error = e


def read_records(path: str | Path) -> Iterator[tuple[str, dict[str, Any]]]:
    """Yield (topic, message) from a flight record, in log-time order."""
    from mcap.exceptions import McapError
    from mcap.reader import SeekingReader

    with open(path, "rb") as f:
        try:
            reader = SeekingReader(f)
            reader.get_summary()
            messages = [(channel.topic, message) for _s, channel, message in reader.iter_messages(log_time_order=True)]
        except (McapError, EOFError, ValueError):
            messages = _read_unfinished(f)
        for topic, message in messages:
            yield topic, json.loads(message.data)


def _read_unfinished(f) -> list:
    """A record whose writer was killed (no footer): every message up to the first broken record."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    f.seek(0)
    channels: dict[int, str] = {}
    out = []
    try:
        for record in StreamReader(f, skip_magic=False).records:
            if isinstance(record, Channel):
                channels[record.id] = record.topic
            elif isinstance(record, Message) and record.channel_id in channels:
                out.append((channels[record.channel_id], record))
    except Exception:  # the torn end of the file
        pass
    out.sort(key=lambda tm: tm[1].log_time)
    return out


# ---------------------------------------------------------------------------- repair

COMPLETE = "complete"       # the standard reader opens it as it is
REPAIRED = "repaired"       # its writer never finished it; rewritten with every complete message
UNREADABLE = "unreadable"   # not even an MCAP header


@dataclass(frozen=True)
class RepairOutcome:
    """What :func:`repair_record` found and did: the state, the messages the file now holds."""

    path: Path
    state: str      # COMPLETE | REPAIRED | UNREADABLE
    messages: int
    detail: str = ""

    def describe(self) -> str:
        text = f"{self.path}: {self.state}, {self.messages} messages"
        return f"{text} ({self.detail})" if self.detail else text


def _summary_messages(path: Path) -> int | None:
    """The message count of a finished record (its summary, as the standard reader finds it),
    or None when the standard reader cannot open it."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:   # a torn end parses as any record, or as none: the reader's errors vary
        return None
    if summary is None or summary.statistics is None:
        return 0
    return int(summary.statistics.message_count)


def _read_contents(path: Path):
    """(header, schemas by id, channels by id, metadata and messages in file order, how it
    ended) of a record, finished or not: every complete record up to the first broken one."""
    from mcap.records import Channel, Header, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    header = None
    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    records: list = []
    end = "the file ends"
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Header):
                    header = record
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, (Metadata, Message)):
                    records.append(record)
        except Exception as e:
            end = f"torn end: {type(e).__name__}"
    return header, schemas, channels, records, end


def repair_record(path: str | Path) -> RepairOutcome:
    """Make a flight record readable by the standard MCAP reader (``mcap.reader.make_reader``).

    A record whose agent was killed (SIGKILL, a crash, a power cut) ends in the middle of a
    chunk, without the summary and footer the standard reader starts from. Its complete
    records are read in order (header, schemas, channels, metadata, messages) up to the first
    broken one, and the file is rewritten with them and a summary, through a temporary file
    and an atomic rename: an interrupted repair leaves the original. What the torn chunk held
    is lost either way: no reader can tell its messages from its noise. A finished record is
    left untouched."""
    from mcap.records import Metadata
    from mcap.writer import Writer

    path = Path(path)
    count = _summary_messages(path)
    if count is not None:
        return RepairOutcome(path, COMPLETE, count)
    header, schemas, channels, records, end = _read_contents(path)
    if header is None:
        return RepairOutcome(path, UNREADABLE, 0, "no MCAP header")
    tmp = path.with_name(path.name + ".repairing")
    kept = 0
    with open(tmp, "wb") as out:
        w = Writer(out, chunk_size=32 * 1024)
        w.start(profile=header.profile, library=header.library)
        schema_ids = {old: w.register_schema(s.name, s.encoding, s.data) for old, s in schemas.items()}
        channel_ids = {old: w.register_channel(c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0),
                                               dict(c.metadata))
                       for old, c in channels.items() if c.schema_id == 0 or c.schema_id in schema_ids}
        for r in records:
            if isinstance(r, Metadata):
                w.add_metadata(r.name, dict(r.metadata))
            elif r.channel_id in channel_ids:
                w.add_message(channel_ids[r.channel_id], log_time=r.log_time, publish_time=r.publish_time,
                              sequence=r.sequence, data=r.data)
                kept += 1
        w.add_metadata("companion.repaired", {
            "why": "the writer ended without finishing the file (killed, crashed or lost power)",
            "messages_kept": str(kept), "end": end})
        w.finish()
    os.replace(tmp, path)
    return RepairOutcome(path, REPAIRED, kept, f"{end}; every complete message kept")


def records_in(paths: list[str | Path]) -> list[Path]:
    """The ``.mcap`` files named, and those under the directories named (sorted)."""
    out: list[Path] = []
    for p in map(Path, paths):
        out.extend(sorted(p.rglob("*.mcap")) if p.is_dir() else [p])
    return out


# ---------------------------------------------------------------------------- one swarm

SCENE_UPDATE_SCHEMA: dict[str, Any] = {
    "title": "foxglove.SceneUpdate",
    "description": "The scenario's obstacles and target, in the world frame",
    "type": "object",
    "properties": {"deletions": {"type": "array"}, "entities": {"type": "array", "items": {
        "title": "foxglove.SceneEntity", "type": "object",
        "required": ["timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata", "arrows",
                     "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"]}}},
    "required": ["deletions", "entities"],
}
_AGENT_IN_NAME = re.compile(r"-agent(\d+)-")


def _sphere(x: float, y: float, z: float, diameter: float, rgba: tuple[float, float, float, float]) -> dict:
    return {"pose": {"position": {"x": x, "y": y, "z": z}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
            "size": {"x": diameter, "y": diameter, "z": diameter},
            "color": dict(zip("rgba", rgba))}


def scene_update(scenario, t_ns: int, altitude_m: float = 1.0) -> dict[str, Any]:
    """The scenario's obstacles (red, their collision radius) and target (green) as one
    foxglove.SceneUpdate, drawn at ``altitude_m`` (obstacles are points in the plane)."""
    def entity(eid: str, spheres: list[dict]) -> dict:
        return {"timestamp": _foxglove_time(t_ns), "frame_id": WORLD_FRAME, "id": eid,
                "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": [],
                "arrows": [], "cubes": [], "spheres": spheres, "cylinders": [], "lines": [],
                "triangles": [], "texts": [], "models": []}

    obstacles = [_sphere(float(o.at[0]), float(o.at[1]), altitude_m, 2.0 * float(o.radius), (0.9, 0.2, 0.2, 0.8))
                 for o in scenario.obstacles]
    tx, ty = (float(v) for v in scenario.target[:2])
    return {"deletions": [], "entities": [entity("obstacles", obstacles),
                                          entity("target", [_sphere(tx, ty, altitude_m, 0.3, (0.2, 0.8, 0.2, 0.9))])]}


def merge_records(paths: list[str | Path], out: str | Path, scenario=None) -> int:
    """One record of the whole swarm, on one time axis (the agents' log times: one machine's
    clock, or clocks kept together by NTP): each agent's rows and events under
    ``/agent<id>/...``, every agent's pose on ``/swarm/transform`` (frames ``agent<id>``) and
    journal on ``/swarm/log``, and with ``scenario`` its obstacles and target on
    ``/swarm/scene``. Unfinished inputs are read up to their last complete chunk and left as
    they are. Returns the number of messages written."""
    from mcap.records import Message
    from mcap.writer import Writer

    out = Path(out)
    shared = {"foxglove.FrameTransform": "/swarm/transform", "foxglove.Log": "/swarm/log"}
    messages: list[tuple[int, str, Any]] = []       # (log time, topic, message)
    topic_schema: dict[str, Any] = {}
    for n, path in enumerate(map(Path, paths), start=1):
        _header, schemas, channels, records, _end = _read_contents(path)
        m = _AGENT_IN_NAME.search(path.name)
        agent = int(m.group(1)) if m else n
        for r in records:
            if not isinstance(r, Message) or r.channel_id not in channels:
                continue
            channel = channels[r.channel_id]
            schema = schemas.get(channel.schema_id)
            name = schema.name if schema is not None else ""
            topic = shared.get(name) or "/agent%d/%s" % (agent, channel.topic.rsplit("/", 1)[-1])
            topic_schema.setdefault(topic, schema)
            messages.append((r.log_time, topic, r))
    messages.sort(key=lambda m: m[0])
    tmp = out.with_name(out.name + ".writing")
    with open(tmp, "wb") as f:
        w = Writer(f, chunk_size=256 * 1024)
        w.start(profile="", library="companion")
        schema_ids: dict[str, int] = {}
        channel_ids: dict[str, int] = {}
        for topic, schema in sorted(topic_schema.items()):
            sid = 0
            if schema is not None:
                if schema.name not in schema_ids:
                    schema_ids[schema.name] = w.register_schema(schema.name, schema.encoding, schema.data)
                sid = schema_ids[schema.name]
            channel_ids[topic] = w.register_channel(topic, "json", sid)
        written = 0
        if scenario is not None and messages:
            sid = w.register_schema("foxglove.SceneUpdate", "jsonschema", json.dumps(SCENE_UPDATE_SCHEMA).encode())
            cid = w.register_channel("/swarm/scene", "json", sid)
            t0 = messages[0][0]
            w.add_message(cid, log_time=t0, publish_time=t0, sequence=0,
                          data=json.dumps(scene_update(scenario, t0)).encode())
            written += 1
        for seq, (t_ns, topic, r) in enumerate(messages, start=1):
            w.add_message(channel_ids[topic], log_time=t_ns, publish_time=r.publish_time, sequence=seq, data=r.data)
            written += 1
        w.add_metadata("companion.merged", {"records": json.dumps([str(p) for p in paths])})
        w.finish()
    os.replace(tmp, out)
    return written


def record_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """The metadata records of a record (finished or not), by name."""
    from mcap.records import Metadata

    return {r.name: dict(r.metadata) for r in _read_contents(Path(path))[3] if isinstance(r, Metadata)}
