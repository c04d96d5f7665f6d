"""Pose sources of the agent: where "my position" comes from.

- :class:`AutopilotPose`: the autopilot's own LOCAL_POSITION_NED (virtual drones on the SITL
  stub, or a drone that localises itself). World frame via companion.frames in the flight edge.
- :class:`MocapPose`: this drone's OptiTrack rigid body (NatNet), Motive axes mapped to the world
  by configuration; each frame is forwarded to PX4 as a vision estimate when configured, and
  the rigid bodies named in ``sensing.obstacles_from_mocap`` become sensed obstacles.
"""

from __future__ import annotations

import logging

import numpy as np

from companion.app.ports import PoseSample

log = logging.getLogger("companion.pose")

MOCAP_OBSTACLE_ID_BASE = 1000  # obstacle ids of mocap bodies: 1000 + index in the config list
VISION_PERIOD_S = 0.02         # forward at most 50 Hz to EKF2 (Motive streams 120-240 Hz)


class AutopilotPose:
    """Position from the flight edge's telemetry (``flight.telemetry.position``, world [m])."""

    def __init__(self, flight) -> None:
        self._flight = flight

    def open(self) -> None:
        pass

    def close(self) -> None:
        pass

    def latest(self) -> PoseSample | None:
        tel = self._flight.telemetry
        if tel.position is None or tel.position_t is None:
            return None
        return PoseSample(np.asarray(tel.position, dtype=float).copy(), tel.position_t)

    def obstacles(self) -> list[tuple[int, np.ndarray]]:
        return []


class MocapPose:
    """This drone's pose from OptiTrack NatNet (multicast or unicast), on a receiver thread.

    Uses H4's packet parser (companion.mocap.natnet). At open: CONNECT and REQUEST_MODEL_DEFS
    to the server's command port (names -> ids); frames arrive on the multicast data port (group
    joined on ``local_address``) or, in unicast, on our command socket (kept alive every 2 s).
    A frame whose body is not ``tracking_valid`` is ignored, so the pose goes stale and the
    stale-pose failsafe acts. Motive axes -> world by ``up_axis`` (companion.frames). With
    ``forward_to_autopilot`` each pose goes to PX4 as a vision estimate (MAVSDK's plugin call is
    thread-safe: see companion.flight.mavsdk_link).
    """

    def __init__(self, cfg, flight) -> None:
        from companion import frames

        self._m = cfg.mocap
        self._flight = flight
        self._axes = frames.motive_axes(self._m.up_axis)
        self._obstacle_names = tuple(cfg.obstacles_from_mocap)
        self._ids: dict[str, int] = {}
        self._latest: PoseSample | None = None
        self._obstacles: dict[int, np.ndarray] = {}
        self._stop = None
        self._threads = []
        self.frames = 0
        self.vision_errors = 0
        self._last_vision_t = 0.0

    def open(self) -> None:
        import socket
        import threading
        import time

        from companion.mocap import natnet

        m = self._m
        self._stop = threading.Event()
        self._cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._cmd.bind((m.local_address, 0))
        self._cmd.settimeout(0.2)
        self._server = (m.server_address, m.command_port)
        self._data = None
        if m.multicast_group:
            d = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            d.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            d.bind(("", m.data_port))
            mreq = socket.inet_aton(m.multicast_group) + socket.inet_aton(m.local_address)
            d.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
            d.settimeout(0.2)
            self._data = d
        self._cmd.sendto(natnet.encode_connect(), self._server)
        self._cmd.sendto(natnet.encode_request_model_definitions(), self._server)
        self._version = natnet.NATNET_4_1

        def receive(sock, keepalive: bool) -> None:
            last_ka = time.monotonic()
            while not self._stop.is_set():
                if keepalive and time.monotonic() - last_ka > 2.0:
                    last_ka = time.monotonic()
                    try:
                        self._cmd.sendto(natnet.encode_keepalive(), self._server)
                        if not self._ids:
                            self._cmd.sendto(natnet.encode_request_model_definitions(), self._server)
                    except OSError:
                        pass
                try:
                    data, _ = sock.recvfrom(65536)
                except (TimeoutError, OSError):
                    continue
                try:
                    self._on_packet(natnet, data)
                except Exception as e:  # a bad packet is dropped, never a crash
                    log.debug("NatNet packet dropped: %s", e)

        self._threads = [threading.Thread(target=receive, args=(self._cmd, True), name="natnet-cmd", daemon=True)]
        if self._data is not None:
            self._threads.append(threading.Thread(target=receive, args=(self._data, False), name="natnet-data", daemon=True))
        for t in self._threads:
            t.start()

    def _on_packet(self, natnet, data: bytes) -> None:
        import time

        pkt = natnet.split_packet(data)
        if pkt.message_id == natnet.MSG_SERVER_INFO:
            info = natnet.parse_server_info(pkt.payload)
            self._version = getattr(info, "natnet_version", self._version)
        elif pkt.message_id == natnet.MSG_MODEL_DEFS:
            self._ids = natnet.parse_model_definitions(pkt.payload, self._version).rigid_body_ids()
        elif pkt.message_id == natnet.MSG_FRAME_OF_DATA:
            frame = natnet.parse_frame_of_data(pkt.payload, self._version)
            now = time.monotonic()
            own = self._m.rigid_body_id if self._m.rigid_body_id is not None else self._ids.get(self._m.rigid_body_name or "")
            obstacle_ids = {self._ids.get(n): k for k, n in enumerate(self._obstacle_names)}
            self.frames += 1
            for rb in frame.rigid_bodies:
                if not rb.tracking_valid:
                    continue
                p = self._axes.to_world(rb.position)
                if not np.all(np.isfinite(p)):
                    continue
                if own is not None and rb.id == own:
                    q = self._axes.quat_to_world(rb.orientation)
                    self._latest = PoseSample(np.asarray(p, dtype=float), now, q.as_wxyz())
                    if (self._m.forward_to_autopilot and getattr(self._flight, "_mocap", None) is not None
                            and now - self._last_vision_t >= VISION_PERIOD_S):
                        self._last_vision_t = now
                        try:
                            self._flight.send_vision(p, q, int(time.time() * 1e6))
                        except Exception:
                            self.vision_errors += 1
                elif rb.id in obstacle_ids:
                    self._obstacles[MOCAP_OBSTACLE_ID_BASE + obstacle_ids[rb.id]] = np.asarray(p[:2], dtype=float)

    def close(self) -> None:
        if self._stop is not None:
            self._stop.set()
        for t in self._threads:
            t.join(1.0)
        for s in (getattr(self, "_cmd", None), getattr(self, "_data", None)):
            if s is not None:
                s.close()

    def latest(self) -> PoseSample | None:
        return self._latest

    def obstacles(self) -> list[tuple[int, np.ndarray]]:
        return list(self._obstacles.items())
