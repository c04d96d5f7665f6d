"""Asyncio NatNet client: rigid-body poses from OptiTrack Motive (or the SITL stub's
virtual OptiTrack), mapped to the world frame.

Sockets (all UDP, on the configured local interface address):

- command socket, bound to ``(local_address, 0)``: sends connect (message 0) and a
  model-definitions request (4) to ``server_address:command_port``; receives server
  info (1: NatNet version, clock rate), model definitions (5: names -> ids) and, in
  unicast mode, the frames themselves (the server sends them to the address that
  connected; we send a keep-alive every second so it keeps doing so);
- data socket (multicast mode): bound to ``multicast_group:data_port`` and joined to
  the group with IP_ADD_MEMBERSHIP on ``local_address``.

Every datagram goes through :mod:`companion.mocap.natnet`; a truncated or garbage
packet is counted in :attr:`NatNetClient.stats` and dropped, never raised. A datagram
whose sender IP is not ``server_address`` is dropped unread (``dropped["foreign_sender"]``):
only the configured Motive may move a drone's pose.

Staleness is the caller's call: each pose carries ``received_at`` (this process'
``time.monotonic()``), Motive's frame number and timestamp, and Motive's own latency;
``latest()`` returns the last pose Motive marked as tracked, so its age grows while a
body is occluded.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import socket
import struct
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from companion.frames import MOTIVE_Y_UP, MotiveAxes, Quaternion
from companion.mocap import natnet as nn

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class NatNetConfig:
    """Where the NatNet server is and how its axes sit in the world.

    server_address: Motive's IP; local_address: this machine's address on the
    mocap network (the interface multicast is joined on); multicast_group None means
    unicast. natnet_version None: take it from the server's reply to connect (4.1 if
    it never replies). axes: Motive -> world mapping (``frames.motive_axes(up_axis)``).
    """

    server_address: str = "127.0.0.1"
    local_address: str = "127.0.0.1"
    multicast_group: str | None = nn.DEFAULT_MULTICAST_GROUP
    command_port: int = nn.DEFAULT_COMMAND_PORT
    data_port: int = nn.DEFAULT_DATA_PORT
    axes: MotiveAxes = MOTIVE_Y_UP
    natnet_version: nn.NatNetVersion | None = None
    request_model_definitions: bool = True
    connect_timeout_s: float = 2.0
    keepalive_s: float = 1.0


@dataclass(frozen=True)
class RigidBodyPose:
    """A rigid body's pose in the world frame.

    position (3,) [m; world]; orientation: body -> world (the body's axes remapped the
    same way as positions, so a body defined level in Motive is level here);
    mean_error [m]: Motive's mean marker residual; frame_number, timestamp [s;
    Motive's clock]; motive_latency_s: camera mid-exposure -> transmit, by Motive's
    clock (None if the server does not fill it); received_at [s; time.monotonic()].
    """

    id: int
    name: str | None
    position: np.ndarray
    orientation: Quaternion
    tracking_valid: bool
    mean_error: float
    frame_number: int
    timestamp: float
    motive_latency_s: float | None
    received_at: float

    def age_s(self, now: float | None = None) -> float:
        return (time.monotonic() if now is None else now) - self.received_at


@dataclass
class NatNetStats:
    """Counters since start. ``dropped`` is by reason (parse error kind)."""

    packets: int = 0
    frames: int = 0
    bodies_untracked: int = 0
    dropped: Counter = field(default_factory=Counter)
    last_error: str = ""


class _Receiver(asyncio.DatagramProtocol):
    def __init__(self, client: "NatNetClient", name: str):
        self.client = client
        self.name = name

    def datagram_received(self, data: bytes, addr) -> None:
        self.client._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        self.client.stats.dropped["socket_error"] += 1
        self.client.stats.last_error = f"{self.name} socket: {exc}"


class NatNetClient:
    """``async with NatNetClient(cfg) as mocap: pose = mocap.latest("RP1")``.

    on_frame(poses, received_at): called in the client's loop after each frame of data is
    stored, with that frame's bodies (every finite one, tracked or not) by streaming id;
    an exception in it is counted (``dropped["on_frame_error"]``) and logged, never raised.
    """

    def __init__(self, config: NatNetConfig,
                 on_frame: Callable[[dict[int, "RigidBodyPose"], float], None] | None = None):
        self.config = config
        self.on_frame = on_frame
        self._server_ip: str | None = None
        self.stats = NatNetStats()
        self.server_info: nn.ServerInfo | None = None
        self.model_definitions: nn.ModelDefinitions | None = None
        self._names: dict[str, int] = {}
        self._ids_to_names: dict[int, str] = {}
        self._valid: dict[int, RigidBodyPose] = {}
        self._raw: dict[int, RigidBodyPose] = {}
        self._transports: list[asyncio.DatagramTransport] = []
        self._command: asyncio.DatagramTransport | None = None
        self._server_info_event: asyncio.Event | None = None
        self._models_event: asyncio.Event | None = None
        self._frame_event: asyncio.Event | None = None
        self._keepalive_task: asyncio.Task | None = None
        self._handshake_task: asyncio.Task | None = None
        self._last_model_request = 0.0

    # ------------------------------------------------------------------ lifecycle

    async def start(self, *, wait: bool = True) -> "NatNetClient":
        """Open sockets, connect, wait (up to connect_timeout_s) for server info and names.

        A server that does not answer connect is not fatal (a multicast stream may still
        flow): the version falls back to the configured one or 4.1, and it is logged.
        Raises OSError naming the address when a socket cannot be opened (or
        ``server_address`` does not resolve). wait=False: return once the sockets are open;
        the connect / model-definitions exchange goes on in a task of this loop.
        """
        loop = asyncio.get_running_loop()
        cfg = self.config
        try:
            self._server_ip = socket.gethostbyname(cfg.server_address)
        except OSError as e:
            raise OSError(f"mocap: cannot resolve the NatNet server_address {cfg.server_address!r}: {e}") from e
        self._server_info_event = asyncio.Event()
        self._models_event = asyncio.Event()
        self._frame_event = asyncio.Event()
        try:
            cmd_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            cmd_sock.bind((cfg.local_address, 0))
            cmd_sock.setblocking(False)
        except OSError as e:
            raise OSError(f"mocap: cannot open the NatNet command socket on {cfg.local_address}: {e}") from e
        transport, _ = await loop.create_datagram_endpoint(lambda: _Receiver(self, "command"), sock=cmd_sock)
        self._command = transport
        self._transports.append(transport)
        if cfg.multicast_group:
            data_sock = _multicast_socket(cfg.multicast_group, cfg.data_port, cfg.local_address)
            transport, _ = await loop.create_datagram_endpoint(lambda: _Receiver(self, "data"), sock=data_sock)
            self._transports.append(transport)
        if not cfg.multicast_group:
            self._keepalive_task = asyncio.create_task(self._keepalive(), name="natnet-keepalive")
        initial_done = asyncio.Event()
        self._handshake_task = asyncio.create_task(self._handshake(initial_done), name="natnet-handshake")
        if wait:
            await initial_done.wait()
        return self

    async def _handshake(self, initial_done: asyncio.Event) -> None:
        """Connect, then ask for names; a lost reply is asked again every connect_timeout_s
        (at least 1 s) until names arrive, so a body configured by name is found later."""
        cfg = self.config
        self._send(nn.encode_connect("companion", cfg.natnet_version or nn.NATNET_4_1))
        try:
            await asyncio.wait_for(self._server_info_event.wait(), cfg.connect_timeout_s)
        except asyncio.TimeoutError:
            log.warning("mocap: no server info from %s:%d within %.1f s; assuming NatNet %s",
                        cfg.server_address, cfg.command_port, cfg.connect_timeout_s, self.version)
        if cfg.request_model_definitions:
            self.request_model_definitions()
            try:
                await asyncio.wait_for(self._models_event.wait(), cfg.connect_timeout_s)
            except asyncio.TimeoutError:
                log.warning("mocap: no model definitions from %s:%d: rigid bodies are known by id only "
                            "(asking again)", cfg.server_address, cfg.command_port)
        initial_done.set()
        while cfg.request_model_definitions and not self._models_event.is_set():
            await asyncio.sleep(max(1.0, cfg.connect_timeout_s))
            if not self._models_event.is_set():
                self.request_model_definitions()

    async def stop(self) -> None:
        for task in (self._handshake_task, self._keepalive_task):
            if task is not None:
                task.cancel()
                try:
                    await task
                except asyncio.CancelledError:
                    pass
        self._handshake_task = None
        self._keepalive_task = None
        for t in self._transports:
            t.close()
        self._transports.clear()
        self._command = None

    async def __aenter__(self) -> "NatNetClient":
        return await self.start()

    async def __aexit__(self, *exc) -> None:
        await self.stop()

    # ------------------------------------------------------------------ queries

    @property
    def version(self) -> nn.NatNetVersion:
        if self.config.natnet_version is not None:
            return self.config.natnet_version
        if self.server_info is not None and self.server_info.natnet_version.major:
            return self.server_info.natnet_version
        return nn.NATNET_4_1

    def body_id(self, body: str | int) -> int | None:
        """A rigid body's streaming id from its Motive name (or the id itself)."""
        if isinstance(body, int):
            return body
        return self._names.get(body)

    def latest(self, body: str | int, *, tracked_only: bool = True) -> RigidBodyPose | None:
        """The body's latest pose (by Motive name or streaming id), world frame.

        tracked_only (default): the latest pose Motive marked tracking-valid, so an
        occluded body's pose ages instead of repeating a stale value as fresh.
        """
        rid = self.body_id(body)
        if rid is None:
            return None
        pose = (self._valid if tracked_only else self._raw).get(rid)
        if pose is not None and pose.name is None and rid in self._ids_to_names:
            # a frame that came before the model definitions: it is named now
            pose = dataclasses.replace(pose, name=self._ids_to_names[rid])
        return pose

    def bodies(self, *, tracked_only: bool = True) -> dict[int, RigidBodyPose]:
        return dict(self._valid if tracked_only else self._raw)

    async def wait_for_body(self, body: str | int, timeout_s: float) -> RigidBodyPose:
        """Wait until a tracked pose of ``body`` has arrived; TimeoutError says what was seen."""
        deadline = time.monotonic() + timeout_s
        while True:
            pose = self.latest(body)
            if pose is not None:
                return pose
            left = deadline - time.monotonic()
            if left <= 0:
                seen = sorted(f"{self._ids_to_names.get(i, '?')}({i})" for i in self._raw)
                raise TimeoutError(
                    f"mocap: no tracked pose of rigid body {body!r} within {timeout_s:g} s "
                    f"(frames received {self.stats.frames}, bodies seen: {', '.join(seen) or 'none'}, "
                    f"names known: {sorted(self._names) or 'none'})"
                )
            self._frame_event.clear()
            try:
                await asyncio.wait_for(self._frame_event.wait(), min(left, 0.2))
            except asyncio.TimeoutError:
                pass

    def request_model_definitions(self) -> None:
        self._last_model_request = time.monotonic()
        self._send(nn.encode_request_model_definitions())

    # ------------------------------------------------------------------ internals

    def _send(self, packet: bytes) -> None:
        if self._command is not None:
            self._command.sendto(packet, (self.config.server_address, self.config.command_port))

    async def _keepalive(self) -> None:
        while True:
            await asyncio.sleep(self.config.keepalive_s)
            self._send(nn.encode_keepalive())

    def _on_datagram(self, data: bytes, addr) -> None:
        now = time.monotonic()
        self.stats.packets += 1
        if addr is None or addr[0] != self._server_ip:
            self.stats.dropped["foreign_sender"] += 1
            if self.stats.dropped["foreign_sender"] in (1, 10, 100, 1000):
                log.warning("mocap: dropped a packet from %s, not the server %s (%d so far)", addr,
                            self._server_ip, self.stats.dropped["foreign_sender"])
            return
        try:
            pkt = nn.split_packet(data)
            if pkt.message_id == nn.MSG_FRAME_OF_DATA:
                self._on_frame(nn.parse_frame_of_data(pkt.payload, self.version), now)
            elif pkt.message_id == nn.MSG_SERVER_INFO:
                self.server_info = nn.parse_server_info(pkt.payload)
                log.info("mocap: %s %s, NatNet %s", self.server_info.app_name, self.server_info.app_version,
                         self.server_info.natnet_version)
                if self._server_info_event is not None:
                    self._server_info_event.set()
            elif pkt.message_id == nn.MSG_MODEL_DEFS:
                self._on_models(nn.parse_model_definitions(pkt.payload, self.version))
            else:
                self.stats.dropped[f"message_{pkt.message_id}"] += 1
        except nn.NatNetParseError as e:
            self.stats.dropped["parse_error"] += 1
            self.stats.last_error = str(e)
            if self.stats.dropped["parse_error"] in (1, 10, 100, 1000):
                log.warning("mocap: dropped a bad packet from %s (%d so far): %s", addr,
                            self.stats.dropped["parse_error"], e)

    def _on_models(self, defs: nn.ModelDefinitions) -> None:
        self.model_definitions = defs
        self._names = defs.rigid_body_ids()
        self._ids_to_names = {v: k for k, v in self._names.items()}
        if self._models_event is not None:
            self._models_event.set()

    def _on_frame(self, frame: nn.FrameOfData, now: float) -> None:
        self.stats.frames += 1
        clock = self.server_info.clock_hz if self.server_info else None
        latency = frame.latency_s(clock)
        axes = self.config.axes
        poses: dict[int, RigidBodyPose] = {}
        for rb in frame.rigid_bodies:
            if not nn.is_finite_sample(rb) or rb.orientation.norm() < 1e-6:
                self.stats.dropped["non_finite_body"] += 1
                continue
            pose = RigidBodyPose(
                id=rb.id,
                name=self._ids_to_names.get(rb.id),
                position=axes.to_world(rb.position),
                orientation=axes.quat_to_world(rb.orientation.normalized()),
                tracking_valid=rb.tracking_valid,
                mean_error=rb.mean_error,
                frame_number=frame.frame_number,
                timestamp=frame.timestamp,
                motive_latency_s=latency,
                received_at=now,
            )
            self._raw[rb.id] = pose
            poses[rb.id] = pose
            if rb.tracking_valid:
                self._valid[rb.id] = pose
            else:
                self.stats.bodies_untracked += 1
        if frame.tracked_models_changed and self.config.request_model_definitions and now - self._last_model_request > 1.0:
            self.request_model_definitions()
        if self._frame_event is not None:
            self._frame_event.set()
        if self.on_frame is not None:
            try:
                self.on_frame(poses, now)
            except Exception as e:  # a consumer's bug must not stop the stream
                self.stats.dropped["on_frame_error"] += 1
                self.stats.last_error = f"on_frame: {e!r}"
                if self.stats.dropped["on_frame_error"] in (1, 10, 100, 1000):
                    log.warning("mocap: on_frame callback failed (%d so far): %r",
                                self.stats.dropped["on_frame_error"], e)


def _multicast_socket(group: str, port: int, interface: str) -> socket.socket:
    """A UDP socket receiving ``group:port`` on the interface with address ``interface``."""
    try:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if hasattr(socket, "SO_REUSEPORT"):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        sock.bind((group, port))  # Linux: only this group's datagrams on this port
        mreq = struct.pack("4s4s", socket.inet_aton(group), socket.inet_aton(interface))
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
        sock.setblocking(False)
        return sock
    except OSError as e:
        raise OSError(
            f"mocap: cannot join multicast {group}:{port} on interface {interface}: {e} "
            f"(is {interface} an address of this machine, with multicast enabled?)"
        ) from e
