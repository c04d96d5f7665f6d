"""NatNet wire format (OptiTrack Motive streaming), pure: bytes in, dataclasses out.

Written from the published packet layout (NatNet SDK PacketClient description), not
from OptiTrack's EULA-covered sample code. All integers little-endian.

Every packet: ``uint16 message_id, uint16 payload_bytes, payload``.
Message ids: 0 connect, 1 server info, 2 request, 3 response, 4 request model
definitions, 5 model definitions, 6 request frame, 7 frame of data, 8 message string,
9 disconnect, 10 keep-alive, 100 unrecognised request.

Frame of data (NatNet >= 3.0; from 4.1 every block count is followed by an int32
byte size of the block, and an asset block sits after skeletons):

    int32 frame_number
    marker sets      count [size] { cstr name, int32 n, n * float3 }
    legacy markers   count [size] { float3 }
    rigid bodies     count [size] { int32 id, float3 pos, float4 qx qy qz qw,
                                    float mean_error, int16 params (bit0 tracking valid) }
    skeletons        count [size] { int32 id, int32 n, n * rigid body }
    assets (>=4.1)   count  size  { int32 id, int32 n_rb, n_rb * rigid body,
                                    int32 n_m, n_m * (int32 id, float3, float size,
                                    int16 params, float residual) }
    labeled markers  count [size] { int32 id, float3 pos, float size, int16 params,
                                    float residual }
    force plates     count [size] { int32 id, int32 n_ch, n_ch * (int32 n_f, n_f * float) }
    devices          count [size] { same as force plates }
    suffix: uint32 timecode, uint32 timecode_sub, double timestamp [s],
            uint64 camera_mid_exposure, uint64 camera_data_received, uint64 transmit
            [high-resolution clock ticks], (>=4.1) uint32 precision_s, uint32
            precision_frac, int16 params (bit0 recording, bit1 tracked models changed),
            then Motive appends an int32 end-of-data tag (0), which readers ignore

Positions are in Motive's frame (metres, Y-up unless the server is set Z-up); map them
to the world frame with :mod:`companion.frames`, never here.

Anything malformed raises :class:`NatNetParseError` (a ``ValueError``) with what and
where; callers count and drop. Nothing else escapes the parser.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Callable

from companion.frames import Quaternion

MSG_CONNECT = 0
MSG_SERVER_INFO = 1
MSG_REQUEST = 2
MSG_RESPONSE = 3
MSG_REQUEST_MODEL_DEFS = 4
MSG_MODEL_DEFS = 5
MSG_REQUEST_FRAME = 6
MSG_FRAME_OF_DATA = 7
MSG_MESSAGE_STRING = 8
MSG_DISCONNECT = 9
MSG_KEEPALIVE = 10
MSG_UNRECOGNIZED_REQUEST = 100

DEFAULT_COMMAND_PORT = 1510
DEFAULT_DATA_PORT = 1511
DEFAULT_MULTICAST_GROUP = "239.255.42.99"
MAX_NAME_LENGTH = 256  # fixed-size name field in connect / server info
HEADER = struct.Struct("<HH")
RIGID_BODY = struct.Struct("<i3f4ffh")  # 38 bytes
LABELED_MARKER = struct.Struct("<i3ffhf")  # 26 bytes

# model definition data-set types
DATASET_MARKER_SET = 0
DATASET_RIGID_BODY = 1
DATASET_SKELETON = 2
DATASET_FORCE_PLATE = 3
DATASET_DEVICE = 4
DATASET_CAMERA = 5
DATASET_ASSET = 6


class NatNetParseError(ValueError):
    """A packet that does not follow the NatNet layout (truncated, garbage, unsupported)."""


@dataclass(frozen=True, order=True)
class NatNetVersion:
    major: int
    minor: int = 0
    build: int = 0
    revision: int = 0

    def at_least(self, major: int, minor: int = 0) -> bool:
        return (self.major, self.minor) >= (major, minor)

    @property
    def has_block_sizes(self) -> bool:
        """From 4.1 each frame block's count is followed by the block's byte size."""
        return self.at_least(4, 1)

    def __str__(self) -> str:
        return f"{self.major}.{self.minor}.{self.build}.{self.revision}"


NATNET_4_1 = NatNetVersion(4, 1)


# --------------------------------------------------------------------------- messages


@dataclass(frozen=True)
class ServerInfo:
    """Server description (message 1), the reply to connect."""

    app_name: str
    app_version: NatNetVersion
    natnet_version: NatNetVersion
    clock_hz: int  # high-resolution clock ticks per second (for latency)
    data_port: int
    multicast: bool
    multicast_group: str


@dataclass(frozen=True)
class RigidBodySample:
    """One rigid body in one frame, in Motive's frame.

    position [m; Motive frame], orientation body -> Motive, mean_error [m] (mean
    marker residual), tracking_valid: Motive solved it this frame (when False the pose
    is the last one and must not be trusted).
    """

    id: int
    position: tuple[float, float, float]
    orientation: Quaternion
    mean_error: float
    tracking_valid: bool


@dataclass(frozen=True)
class Skeleton:
    id: int
    bones: tuple[RigidBodySample, ...]


@dataclass(frozen=True)
class LabeledMarker:
    id: int  # (model id << 16) | marker id
    position: tuple[float, float, float]
    size: float
    params: int
    residual: float


@dataclass(frozen=True)
class FrameOfData:
    """A frame of mocap data (message 7).

    timestamp [s] is Motive's own clock; camera_mid_exposure, camera_data_received
    and transmit are ticks of the server's high-resolution clock (see
    :attr:`ServerInfo.clock_hz`); they are 0 from servers that do not fill them.
    """

    frame_number: int
    rigid_bodies: tuple[RigidBodySample, ...]
    skeletons: tuple[Skeleton, ...] = ()
    labeled_markers: tuple[LabeledMarker, ...] = ()
    marker_set_names: tuple[str, ...] = ()
    legacy_marker_count: int = 0
    asset_count: int = 0
    force_plate_count: int = 0
    device_count: int = 0
    timecode: int = 0
    timecode_sub: int = 0
    timestamp: float = 0.0
    camera_mid_exposure: int = 0
    camera_data_received: int = 0
    transmit: int = 0
    precision_timestamp_s: int = 0
    precision_timestamp_frac: int = 0
    recording: bool = False
    tracked_models_changed: bool = False

    def latency_s(self, clock_hz: int | None) -> float | None:
        """Motive's own latency, camera mid-exposure -> transmit [s]; None if unknown."""
        if not clock_hz or clock_hz <= 0 or self.camera_mid_exposure <= 0:
            return None
        if self.transmit < self.camera_mid_exposure:
            return None
        return (self.transmit - self.camera_mid_exposure) / clock_hz


@dataclass(frozen=True)
class RigidBodyDescription:
    name: str
    id: int
    parent_id: int
    offset: tuple[float, float, float]
    marker_count: int = 0


@dataclass(frozen=True)
class ModelDefinitions:
    """Model definitions (message 5): what is needed to map names to ids."""

    rigid_bodies: tuple[RigidBodyDescription, ...]
    marker_set_names: tuple[str, ...] = ()
    skeleton_names: tuple[str, ...] = ()
    skipped: int = 0  # data sets of other types (force plates, devices, cameras, assets)
    complete: bool = True  # False if a pre-4.1 server sent a type we cannot size

    def rigid_body_ids(self) -> dict[str, int]:
        return {rb.name: rb.id for rb in self.rigid_bodies}


@dataclass(frozen=True)
class Packet:
    """Any packet: its id and the raw payload (for messages we do not decode)."""

    message_id: int
    payload: bytes


# --------------------------------------------------------------------------- reader


class _Reader:
    """Bounds-checked cursor; every read failure is a NatNetParseError naming the field."""

    __slots__ = ("buf", "pos", "end", "what")

    def __init__(self, buf: bytes, what: str, start: int = 0, end: int | None = None):
        self.buf = buf
        self.pos = start
        self.end = len(buf) if end is None else end
        self.what = what

    def remaining(self) -> int:
        return self.end - self.pos

    def need(self, n: int, field_name: str) -> None:
        if n < 0 or self.pos + n > self.end:
            raise NatNetParseError(
                f"{self.what}: truncated at byte {self.pos} reading {field_name} "
                f"({n} bytes needed, {self.remaining()} left)"
            )

    def unpack(self, st: struct.Struct, field_name: str) -> tuple:
        self.need(st.size, field_name)
        out = st.unpack_from(self.buf, self.pos)
        self.pos += st.size
        return out

    def i32(self, field_name: str) -> int:
        return self.unpack(_I32, field_name)[0]

    def count(self, field_name: str, min_item_bytes: int) -> int:
        """A non-negative item count that can fit in what is left."""
        n = self.i32(field_name)
        if n < 0 or n * max(min_item_bytes, 1) > self.remaining():
            raise NatNetParseError(
                f"{self.what}: implausible {field_name} {n} at byte {self.pos - 4} "
                f"({self.remaining()} bytes left)"
            )
        return n

    def cstr(self, field_name: str) -> str:
        nul = self.buf.find(b"\0", self.pos, self.end)
        if nul < 0:
            raise NatNetParseError(f"{self.what}: unterminated string {field_name} at byte {self.pos}")
        raw = self.buf[self.pos : nul]
        self.pos = nul + 1
        return raw.decode("utf-8", errors="replace")

    def fixed_str(self, n: int, field_name: str) -> str:
        self.need(n, field_name)
        raw = self.buf[self.pos : self.pos + n]
        self.pos += n
        return raw.split(b"\0", 1)[0].decode("utf-8", errors="replace")

    def skip(self, n: int, field_name: str) -> None:
        self.need(n, field_name)
        self.pos += n


_I32 = struct.Struct("<i")
_F3 = struct.Struct("<3f")
_SUFFIX_30 = struct.Struct("<IIdQQQ")
_SUFFIX_41 = struct.Struct("<II")
_I16 = struct.Struct("<h")


def split_packet(data: bytes) -> Packet:
    """Header check: returns the message id and exactly the declared payload."""
    if len(data) < HEADER.size:
        raise NatNetParseError(f"packet of {len(data)} bytes is shorter than the 4-byte header")
    message_id, size = HEADER.unpack_from(data, 0)
    if HEADER.size + size > len(data):
        raise NatNetParseError(
            f"packet (message {message_id}) declares {size} payload bytes but carries {len(data) - HEADER.size}"
        )
    return Packet(message_id, bytes(data[HEADER.size : HEADER.size + size]))


def _rigid_body(r: _Reader) -> RigidBodySample:
    rid, x, y, z, qx, qy, qz, qw, err, params = r.unpack(RIGID_BODY, "rigid body")
    return RigidBodySample(
        rid, (x, y, z), Quaternion.from_xyzw(qx, qy, qz, qw), err, bool(params & 0x01)
    )


def _block(r: _Reader, version: NatNetVersion, name: str, min_item: int, parse_item: Callable[[_Reader], object]):
    """A frame block: count, (4.1+) byte size, items. Returns the list of items."""
    n = r.count(f"{name} count", min_item)
    if not version.has_block_sizes:
        return [parse_item(r) for _ in range(n)]
    size = r.i32(f"{name} byte size")
    r.need(size, f"{name} block")
    start = r.pos
    sub = _Reader(r.buf, r.what, start, start + size)
    items = [parse_item(sub) for _ in range(n)]
    if sub.pos != start + size:
        raise NatNetParseError(
            f"{r.what}: {name} block declares {size} bytes but its {n} items take {sub.pos - start}"
        )
    r.pos = start + size
    return items


def _skip_block(r: _Reader, version: NatNetVersion, name: str, min_item: int, parse_item) -> int:
    """Blocks we only step over: with 4.1 sizes jump, before that parse to find the end."""
    if version.has_block_sizes:
        n = r.count(f"{name} count", 0)
        size = r.i32(f"{name} byte size")
        r.skip(size, f"{name} block")
        return n
    return len(_block(r, version, name, min_item, parse_item))


def _marker_set(r: _Reader) -> str:
    name = r.cstr("marker set name")
    n = r.count("marker set marker count", 12)
    r.skip(12 * n, "marker set markers")
    return name


def _legacy_marker(r: _Reader) -> None:
    r.skip(12, "legacy marker")


def _skeleton(r: _Reader) -> Skeleton:
    sid = r.i32("skeleton id")
    n = r.count("skeleton bone count", RIGID_BODY.size)
    return Skeleton(sid, tuple(_rigid_body(r) for _ in range(n)))


def _asset(r: _Reader) -> None:
    r.i32("asset id")
    n_rb = r.count("asset rigid body count", RIGID_BODY.size)
    r.skip(RIGID_BODY.size * n_rb, "asset rigid bodies")
    n_m = r.count("asset marker count", LABELED_MARKER.size)
    r.skip(LABELED_MARKER.size * n_m, "asset markers")


def _labeled_marker(r: _Reader) -> LabeledMarker:
    mid, x, y, z, size, params, residual = r.unpack(LABELED_MARKER, "labeled marker")
    return LabeledMarker(mid, (x, y, z), size, params, residual)


def _analog(r: _Reader) -> None:
    r.i32("analog id")
    n_ch = r.count("channel count", 4)
    for _ in range(n_ch):
        n_f = r.count("channel frame count", 4)
        r.skip(4 * n_f, "channel frames")


def parse_frame_of_data(payload: bytes, version: NatNetVersion = NATNET_4_1) -> FrameOfData:
    """Decode a frame-of-data payload (after the 4-byte header) for a server of ``version``."""
    if not version.at_least(3, 0):
        raise NatNetParseError(f"NatNet {version} frames are not supported (need 3.0 or later: Motive 2.0+)")
    r = _Reader(payload, f"NatNet {version.major}.{version.minor} frame")
    frame_number = r.i32("frame number")
    marker_sets = _block(r, version, "marker set", 5, _marker_set)
    legacy = _skip_block(r, version, "legacy marker", 12, _legacy_marker)
    rigid_bodies = _block(r, version, "rigid body", RIGID_BODY.size, _rigid_body)
    skeletons = _block(r, version, "skeleton", 8, _skeleton)
    assets = _skip_block(r, version, "asset", 12, _asset) if version.has_block_sizes else 0
    labeled = _block(r, version, "labeled marker", LABELED_MARKER.size, _labeled_marker)
    force_plates = _skip_block(r, version, "force plate", 8, _analog)
    devices = _skip_block(r, version, "device", 8, _analog)
    timecode, timecode_sub, timestamp, mid, received, transmit = r.unpack(_SUFFIX_30, "frame suffix")
    precision_s = precision_frac = 0
    if version.has_block_sizes:
        precision_s, precision_frac = r.unpack(_SUFFIX_41, "precision timestamp")
    (params,) = r.unpack(_I16, "frame params")
    return FrameOfData(
        frame_number=frame_number,
        rigid_bodies=tuple(rigid_bodies),
        skeletons=tuple(skeletons),
        labeled_markers=tuple(labeled),
        marker_set_names=tuple(marker_sets),
        legacy_marker_count=legacy,
        asset_count=assets,
        force_plate_count=force_plates,
        device_count=devices,
        timecode=timecode,
        timecode_sub=timecode_sub,
        timestamp=timestamp,
        camera_mid_exposure=mid,
        camera_data_received=received,
        transmit=transmit,
        precision_timestamp_s=precision_s,
        precision_timestamp_frac=precision_frac,
        recording=bool(params & 0x01),
        tracked_models_changed=bool(params & 0x02),
    )


_SERVER_INFO_TAIL = struct.Struct("<4B4BQHB4B")


def parse_server_info(payload: bytes) -> ServerInfo:
    """Decode a server-info payload (reply to connect)."""
    r = _Reader(payload, "NatNet server info")
    name = r.fixed_str(MAX_NAME_LENGTH, "app name")
    if r.remaining() < 8:
        raise NatNetParseError("NatNet server info: truncated before the version fields")
    a0, a1, a2, a3, n0, n1, n2, n3 = struct.unpack_from("<8B", payload, r.pos)
    r.pos += 8
    clock_hz, data_port, multicast, group = 0, DEFAULT_DATA_PORT, True, DEFAULT_MULTICAST_GROUP
    if r.remaining() >= 15:  # NatNet 3.0+: clock and connection info
        clock_hz, data_port, mc, g0, g1, g2, g3 = struct.unpack_from("<QHB4B", payload, r.pos)
        multicast, group = bool(mc), f"{g0}.{g1}.{g2}.{g3}"
    return ServerInfo(
        name, NatNetVersion(a0, a1, a2, a3), NatNetVersion(n0, n1, n2, n3), clock_hz, data_port, multicast, group
    )


def _rigid_body_description(r: _Reader, version: NatNetVersion) -> RigidBodyDescription:
    name = r.cstr("rigid body name")
    rid = r.i32("rigid body id")
    parent = r.i32("rigid body parent id")
    ox, oy, oz = r.unpack(_F3, "rigid body offset")
    n = 0
    if version.at_least(3, 0):
        n = r.count("rigid body marker count", 16)
        r.skip(16 * n, "rigid body marker positions and labels")
        if version.at_least(4, 0):
            for _ in range(n):
                r.cstr("rigid body marker name")
    return RigidBodyDescription(name, rid, parent, (ox, oy, oz), n)


def parse_model_definitions(payload: bytes, version: NatNetVersion = NATNET_4_1) -> ModelDefinitions:
    """Decode model definitions: rigid bodies (names and ids), marker sets, skeletons.

    With 4.1 byte sizes every other type is stepped over; an older server's force
    plates, devices or assets end the walk (``complete=False``), since their length is
    not known without decoding them and we never need them.
    """
    if not version.at_least(3, 0):
        raise NatNetParseError(f"NatNet {version} model definitions are not supported (need 3.0 or later)")
    r = _Reader(payload, f"NatNet {version.major}.{version.minor} model definitions")
    n = r.count("data set count", 4)
    bodies: list[RigidBodyDescription] = []
    marker_sets: list[str] = []
    skeletons: list[str] = []
    skipped = 0
    for _ in range(n):
        kind = r.i32("data set type")
        if version.has_block_sizes:
            size = r.i32("data set byte size")
            r.need(size, "data set")
            sub = _Reader(r.buf, r.what, r.pos, r.pos + size)
            r.pos += size
        else:
            sub = r
        if kind == DATASET_MARKER_SET:
            marker_sets.append(sub.cstr("marker set name"))
            m = sub.count("marker set marker count", 1)
            for _ in range(m):
                sub.cstr("marker name")
        elif kind == DATASET_RIGID_BODY:
            bodies.append(_rigid_body_description(sub, version))
        elif kind == DATASET_SKELETON:
            skeletons.append(sub.cstr("skeleton name"))
            sub.i32("skeleton id")
            m = sub.count("skeleton bone count", 1)
            for _ in range(m):
                _rigid_body_description(sub, version)
        elif version.has_block_sizes:
            skipped += 1
        else:
            return ModelDefinitions(tuple(bodies), tuple(marker_sets), tuple(skeletons), skipped + 1, False)
    return ModelDefinitions(tuple(bodies), tuple(marker_sets), tuple(skeletons), skipped, True)


# --------------------------------------------------------------------------- writer
# Used by the client (requests) and by the virtual OptiTrack of the SITL stub (server side).


def encode_packet(message_id: int, payload: bytes = b"") -> bytes:
    if len(payload) > 0xFFFF:
        raise ValueError(f"NatNet payload of {len(payload)} bytes exceeds the 16-bit size field")
    return HEADER.pack(message_id, len(payload)) + payload


def _sender(name: str, app_version: NatNetVersion, natnet_version: NatNetVersion) -> bytes:
    raw = name.encode("utf-8")[: MAX_NAME_LENGTH - 1]
    return (
        raw.ljust(MAX_NAME_LENGTH, b"\0")
        + bytes([app_version.major, app_version.minor, app_version.build, app_version.revision])
        + bytes([natnet_version.major, natnet_version.minor, natnet_version.build, natnet_version.revision])
    )


def encode_connect(client_name: str = "companion", natnet_version: NatNetVersion = NATNET_4_1) -> bytes:
    """Connect request (message 0): a sender description naming the wanted NatNet version."""
    return encode_packet(MSG_CONNECT, _sender(client_name, NatNetVersion(0), natnet_version))


def encode_request_model_definitions() -> bytes:
    return encode_packet(MSG_REQUEST_MODEL_DEFS)


def encode_keepalive() -> bytes:
    return encode_packet(MSG_KEEPALIVE)


def encode_server_info(info: ServerInfo) -> bytes:
    g = [int(p) for p in info.multicast_group.split(".")]
    return encode_packet(
        MSG_SERVER_INFO,
        _sender(info.app_name, info.app_version, info.natnet_version)
        + struct.pack("<QHB4B", info.clock_hz, info.data_port, int(info.multicast), *g),
    )


def _sized_block(count: int, body: bytes, version: NatNetVersion) -> bytes:
    if version.has_block_sizes:
        return struct.pack("<ii", count, len(body)) + body
    return struct.pack("<i", count) + body


def _encode_rigid_body(rb: RigidBodySample) -> bytes:
    q = rb.orientation
    return RIGID_BODY.pack(rb.id, *rb.position, q.x, q.y, q.z, q.w, rb.mean_error, 1 if rb.tracking_valid else 0)


def encode_frame_of_data(frame: FrameOfData, version: NatNetVersion = NATNET_4_1) -> bytes:
    """A frame packet (header included) with the frame's rigid bodies, skeletons and
    labeled markers; marker sets, legacy markers, assets, force plates and devices empty."""
    if not version.at_least(3, 0):
        raise ValueError("only NatNet 3.0 and later can be encoded")
    parts = [struct.pack("<i", frame.frame_number)]
    parts.append(_sized_block(0, b"", version))  # marker sets
    parts.append(_sized_block(0, b"", version))  # legacy markers
    parts.append(_sized_block(len(frame.rigid_bodies), b"".join(_encode_rigid_body(rb) for rb in frame.rigid_bodies), version))
    sk = b"".join(
        struct.pack("<ii", s.id, len(s.bones)) + b"".join(_encode_rigid_body(b) for b in s.bones) for s in frame.skeletons
    )
    parts.append(_sized_block(len(frame.skeletons), sk, version))
    if version.has_block_sizes:
        parts.append(_sized_block(0, b"", version))  # assets
    lm = b"".join(LABELED_MARKER.pack(m.id, *m.position, m.size, m.params, m.residual) for m in frame.labeled_markers)
    parts.append(_sized_block(len(frame.labeled_markers), lm, version))
    parts.append(_sized_block(0, b"", version))  # force plates
    parts.append(_sized_block(0, b"", version))  # devices
    parts.append(
        _SUFFIX_30.pack(
            frame.timecode, frame.timecode_sub, frame.timestamp,
            frame.camera_mid_exposure, frame.camera_data_received, frame.transmit,
        )
    )
    if version.has_block_sizes:
        parts.append(_SUFFIX_41.pack(frame.precision_timestamp_s, frame.precision_timestamp_frac))
    parts.append(_I16.pack((1 if frame.recording else 0) | (2 if frame.tracked_models_changed else 0)))
    parts.append(_I32.pack(0))  # end-of-data tag, as Motive sends it (readers ignore it)
    return encode_packet(MSG_FRAME_OF_DATA, b"".join(parts))


def encode_model_definitions(bodies: list[RigidBodyDescription] | tuple, version: NatNetVersion = NATNET_4_1) -> bytes:
    """Model definitions packet with rigid bodies only (no markers in each body)."""
    parts = [struct.pack("<i", len(bodies))]
    for rb in bodies:
        body = rb.name.encode("utf-8") + b"\0" + struct.pack("<ii3f", rb.id, rb.parent_id, *rb.offset)
        if version.at_least(3, 0):
            body += struct.pack("<i", 0)  # no marker list
        if version.has_block_sizes:
            parts.append(struct.pack("<ii", DATASET_RIGID_BODY, len(body)) + body)
        else:
            parts.append(struct.pack("<i", DATASET_RIGID_BODY) + body)
    return encode_packet(MSG_MODEL_DEFS, b"".join(parts))


def parse_connect(payload: bytes) -> tuple[str, NatNetVersion]:
    """Server side: the client's name and the NatNet version it asks for (default 4.1)."""
    if len(payload) < MAX_NAME_LENGTH + 8:
        return (payload.split(b"\0", 1)[0].decode("utf-8", errors="replace"), NATNET_4_1)
    r = _Reader(payload, "NatNet connect")
    name = r.fixed_str(MAX_NAME_LENGTH, "client name")
    r.skip(4, "client version")
    n = struct.unpack_from("<4B", payload, r.pos)
    v = NatNetVersion(*n)
    return name, (v if v.major else NATNET_4_1)


def is_finite_sample(rb: RigidBodySample) -> bool:
    """True if every number in the sample is finite (a garbage packet can carry NaN)."""
    return all(math.isfinite(v) for v in (*rb.position, *rb.orientation.as_wxyz(), rb.mean_error))

