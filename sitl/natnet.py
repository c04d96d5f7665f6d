"""A virtual OptiTrack: NatNet 4.1 packets as Motive 3.x sends them, written from the
published packet layout (NatNet SDK documentation, "NatNet packet format"), not from
OptiTrack's EULA-licensed sample code.

Every packet: uint16 message id, uint16 payload byte count, payload (little-endian).

- NAT_CONNECT (0) on the command port -> NAT_SERVERINFO (1): sSender (char[256] app name,
  uint8[4] app version, uint8[4] NatNet version), uint64 high-resolution clock frequency,
  uint16 data port, uint8 is-multicast, uint8[4] multicast group.
- NAT_REQUEST_MODELDEF (4) -> NAT_MODELDEF (5): int32 dataset count; per dataset int32 type
  (1 = rigid body), int32 byte size (4.1+), then name\\0, int32 id, int32 parent id (-1),
  float[3] offset, int32 marker count (0 here).
- NAT_FRAMEOFDATA (7), streamed: int32 frame number; marker sets, legacy unlabeled markers,
  rigid bodies, skeletons, assets (4.1+), labeled markers, force plates, devices: each an
  int32 count followed (4.1+) by an int32 byte count of the block. A rigid body is int32 id,
  float x, y, z [m], float qx, qy, qz, qw, float mean marker error [m], int16 params (bit 0:
  tracked in this frame). Then the suffix: uint32 timecode, uint32 timecode sub, double
  timestamp [s], uint64 mid-exposure, data-received and transmit timestamps [clock ticks],
  uint32 precision timestamp seconds, uint32 fraction (4.1+), int16 params, int32 0.
- NAT_REQUEST (2) string commands -> NAT_RESPONSE (3) with int32 0 for the few a client sends
  at connect, NAT_UNRECOGNIZED_REQUEST (100) for others; NAT_KEEPALIVE (10) keeps a unicast
  client subscribed.

Positions are Motive's axes (Y-up by default), converted from the world by
:func:`companion.frames.world_to_motive`.
"""

from __future__ import annotations

import asyncio
import socket
import struct
import time
from dataclasses import dataclass
from typing import Callable, Iterable

__all__ = ["RigidBodySample", "RigidBodyDef", "pack_frame", "pack_server_info", "pack_model_def",
           "NatNetServer", "NAT_CONNECT", "NAT_SERVERINFO", "NAT_REQUEST", "NAT_RESPONSE",
           "NAT_REQUEST_MODELDEF", "NAT_MODELDEF", "NAT_FRAMEOFDATA", "NAT_KEEPALIVE",
           "NAT_UNRECOGNIZED_REQUEST", "MULTICAST_GROUP", "NATNET_VERSION"]

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_REQUEST_FRAMEOFDATA = 6
NAT_FRAMEOFDATA = 7
NAT_MESSAGESTRING = 8
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_UNRECOGNIZED_REQUEST = 100

MULTICAST_GROUP = "239.255.42.99"
NATNET_VERSION = (4, 1, 0, 0)
MOTIVE_VERSION = (3, 1, 0, 0)
CLOCK_HZ = 1_000_000_000  # our "high-resolution clock" ticks in nanoseconds
DATASET_RIGID_BODY = 1


@dataclass(frozen=True)
class RigidBodyDef:
    id: int
    name: str
    vehicle: int | None = None     # 0-based vehicle index, for bodies that are vehicles


@dataclass(frozen=True)
class RigidBodySample:
    """One rigid body in one frame, in Motive's axes."""

    id: int
    position: tuple[float, float, float]           # [m]
    quaternion_xyzw: tuple[float, float, float, float]
    mean_error_m: float = 0.0002
    tracked: bool = True


def _packet(message_id: int, payload: bytes) -> bytes:
    if len(payload) > 0xFFFF:
        raise ValueError(f"NatNet payload of {len(payload)} bytes does not fit a uint16 byte count")
    return struct.pack("<HH", message_id, len(payload)) + payload


def _block(count: int, body: bytes) -> bytes:
    """A data block of NatNet 4.1: int32 count, int32 byte count, body."""
    return struct.pack("<ii", count, len(body)) + body


def pack_server_info(data_port: int, multicast: bool, group: str = MULTICAST_GROUP,
                     app_name: str = "Motive") -> bytes:
    name = app_name.encode()[:255].ljust(256, b"\0")
    payload = (name + bytes(MOTIVE_VERSION) + bytes(NATNET_VERSION)
               + struct.pack("<QHB", CLOCK_HZ, data_port, 1 if multicast else 0)
               + socket.inet_aton(group))
    return _packet(NAT_SERVERINFO, payload)


def pack_model_def(bodies: Iterable[RigidBodyDef]) -> bytes:
    datasets = []
    for b in bodies:
        desc = b.name.encode() + b"\0" + struct.pack("<ii3fi", b.id, -1, 0.0, 0.0, 0.0, 0)
        datasets.append(struct.pack("<ii", DATASET_RIGID_BODY, len(desc)) + desc)
    return _packet(NAT_MODELDEF, struct.pack("<i", len(datasets)) + b"".join(datasets))


def pack_frame(frame_number: int, bodies: Iterable[RigidBodySample], timestamp_s: float,
               clock_ticks: int | None = None) -> bytes:
    """One NAT_FRAMEOFDATA packet with the given rigid bodies (no markers, skeletons, devices)."""
    rb = []
    for b in bodies:
        rb.append(struct.pack("<i3f4ffh", b.id, *b.position, *b.quaternion_xyzw, b.mean_error_m,
                              1 if b.tracked else 0))
    ticks = clock_ticks if clock_ticks is not None else time.monotonic_ns()
    wall = time.time()
    payload = b"".join([
        struct.pack("<i", frame_number),
        _block(0, b""),                      # marker sets
        _block(0, b""),                      # legacy unlabeled markers
        _block(len(rb), b"".join(rb)),       # rigid bodies
        _block(0, b""),                      # skeletons
        _block(0, b""),                      # assets (4.1+)
        _block(0, b""),                      # labeled markers
        _block(0, b""),                      # force plates
        _block(0, b""),                      # devices
        struct.pack("<IId", 0, 0, timestamp_s),
        struct.pack("<QQQ", ticks, ticks, ticks),
        struct.pack("<II", int(wall), int((wall % 1.0) * 2**32) & 0xFFFFFFFF),
        struct.pack("<hi", 0, 0),
    ])
    return _packet(NAT_FRAMEOFDATA, payload)


class _CommandProtocol(asyncio.DatagramProtocol):
    def __init__(self, server: "NatNetServer") -> None:
        self.server = server
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        self.server._on_command(data, addr)


class NatNetServer:
    """Command port (server info, model definitions) and a frame stream at ``rate_hz``.

    ``bodies()`` is called for every frame and returns the rigid bodies to send; the
    definitions for NAT_MODELDEF come from ``definitions()``. Multicast goes to
    ``group:data_port`` out of 127.0.0.1 (IP_MULTICAST_IF); unicast goes to every client that
    sent NAT_CONNECT or NAT_KEEPALIVE to the command port in the last ``unicast_ttl_s``.
    """

    def __init__(self, definitions: Callable[[], list[RigidBodyDef]],
                 bodies: Callable[[], list[RigidBodySample]], *, command_port: int = 1510,
                 data_port: int = 1511, multicast: bool = True, group: str = MULTICAST_GROUP,
                 rate_hz: float = 120.0, unicast_ttl_s: float = 10.0) -> None:
        self.definitions = definitions
        self.bodies = bodies
        self.command_port = command_port
        self.data_port = data_port
        self.multicast = multicast
        self.group = group
        self.rate_hz = rate_hz
        self.unicast_ttl_s = unicast_ttl_s
        self.frame_number = 0
        self._clients: dict[tuple[str, int], float] = {}
        self._cmd: asyncio.DatagramTransport | None = None
        self._data_sock: socket.socket | None = None
        self._task: asyncio.Task | None = None
        self._t0 = time.monotonic()

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._cmd, _ = await loop.create_datagram_endpoint(
            lambda: _CommandProtocol(self), local_addr=("127.0.0.1", self.command_port))
        self.command_port = self._cmd.get_extra_info("sockname")[1]
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setblocking(False)
        if self.multicast:
            s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
            s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
            s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        s.bind(("127.0.0.1", 0))
        self._data_sock = s
        self._task = asyncio.create_task(self._stream(), name="natnet-stream")

    async def stop(self) -> None:
        if self._task:
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
        if self._cmd:
            self._cmd.close()
        if self._data_sock:
            self._data_sock.close()

    def info(self) -> dict:
        return {"command_port": self.command_port, "data_port": self.data_port,
                "multicast_group": self.group if self.multicast else None,
                "rate_hz": self.rate_hz, "natnet_version": ".".join(map(str, NATNET_VERSION)),
                "up_axis": "y",
                "rigid_bodies": [{"id": d.id, "name": d.name, "vehicle": d.vehicle} for d in self.definitions()]}

    def _on_command(self, data: bytes, addr) -> None:
        if len(data) < 4 or self._cmd is None:
            return
        message_id, _n = struct.unpack_from("<HH", data)
        now = time.monotonic()
        if message_id == NAT_CONNECT:
            self._clients[addr] = now
            self._cmd.sendto(pack_server_info(self.data_port, self.multicast, self.group), addr)
        elif message_id == NAT_REQUEST_MODELDEF:
            self._cmd.sendto(pack_model_def(self.definitions()), addr)
        elif message_id == NAT_KEEPALIVE:
            self._clients[addr] = now
        elif message_id == NAT_DISCONNECT:
            self._clients.pop(addr, None)
        elif message_id == NAT_REQUEST_FRAMEOFDATA:
            self._cmd.sendto(self._frame(), addr)
        elif message_id == NAT_REQUEST:
            text = data[4:].split(b"\0", 1)[0].decode("ascii", "replace")
            if text.split(",")[0] in ("Ping", "TimelinePlay", "TimelineStop", "FrameRate", "SetPlaybackTakeName"):
                self._cmd.sendto(_packet(NAT_RESPONSE, struct.pack("<i", 0)), addr)
            else:
                self._cmd.sendto(_packet(NAT_UNRECOGNIZED_REQUEST, b""), addr)
        else:
            self._cmd.sendto(_packet(NAT_UNRECOGNIZED_REQUEST, b""), addr)

    def _frame(self) -> bytes:
        self.frame_number += 1
        return pack_frame(self.frame_number, self.bodies(), time.monotonic() - self._t0)

    async def _stream(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        while True:
            next_t += period
            pkt = self._frame()
            assert self._data_sock is not None
            try:
                if self.multicast:
                    self._data_sock.sendto(pkt, (self.group, self.data_port))
                now = time.monotonic()
                for addr, seen in list(self._clients.items()):
                    if now - seen > self.unicast_ttl_s:
                        del self._clients[addr]
                    elif not self.multicast and self._cmd is not None:
                        self._cmd.sendto(pkt, addr)   # unicast: to the client's command socket
            except OSError:
                pass  # a full socket buffer or no route drops this frame, like a lossy network
            delay = next_t - time.monotonic()
            if delay < -1.0:
                next_t = time.monotonic()
            await asyncio.sleep(max(0.0, delay))
