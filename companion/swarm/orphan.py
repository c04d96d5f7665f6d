"""Landing a vehicle whose agent is gone: the launcher takes over the dead agent's autopilot link.

An agent that dies in flight (SIGKILL, a crash, or one that let go of its vehicle) leaves it in
the air: the autopilot's offboard-loss action (COM_OBL_RC_ACT, Position mode by default) holds it
there until someone lands it or the world is torn down. Nobody else in a virtual swarm will: the
others no longer see it on the mesh. So the launcher lands it, over MAVLink, on the very link the
agent flew it with (``autopilot.url`` of its drone config), which the dead process has freed:

- ``udpin://HOST:PORT`` (the stub's vehicles, PX4 instances up to 9): the autopilot sends to
  that port; we bind it and answer whoever sends from the vehicle's system id;
- ``udpout://HOST:PORT`` (PX4 instances above 9): we send to the autopilot's own port, which
  answers us.

Sequence, each step bounded: wait for the vehicle's HEARTBEAT; disarmed means it is on the
ground (nothing to do); otherwise MAV_CMD_NAV_LAND, asked again every second until the
COMMAND_ACK accepts it or the heartbeat shows PX4's AUTO.LAND; then wait for touchdown
(EXTENDED_SYS_STATE on the ground, or disarmed). Blocking: the launcher runs it in a thread.
"""

from __future__ import annotations

import socket
import time
from dataclasses import dataclass
from urllib.parse import urlsplit

from pymavlink.dialects.v20 import common as mavlink2

M = mavlink2

# Who we are on the link: a ground station (MAVLink's system ids 245-255 are GCS by convention;
# MAVSDK's companion computer takes 245 and QGroundControl 255).
LAUNCHER_SYSTEM_ID = 254
LAUNCHER_COMPONENT_ID = M.MAV_COMP_ID_MISSIONPLANNER

# PX4's custom_mode layout (px4_custom_mode.h): main mode in bits 16-23, sub mode in 24-31.
PX4_MAIN_AUTO = 4
PX4_SUB_AUTO_LAND = 6

HEARTBEAT_WAIT_S = 3.0      # autopilots send HEARTBEAT at 1 Hz
LAND_RESEND_S = 1.0         # a lost COMMAND_LONG or ACK: ask again
TOUCHDOWN_WAIT_S = 30.0     # from the land command until on the ground [s]

ON_GROUND = "on the ground"     # it was disarmed already
LANDED = "landed"
NOT_LANDED = "not landed"


@dataclass(frozen=True)
class LandingOutcome:
    """What the launcher's landing of one vehicle ended with.

    ``outcome``: ON_GROUND (disarmed when we looked), LANDED (we landed it), NOT_LANDED (see
    ``detail``); ``seconds``: from the start of the attempt to its end [s]."""

    outcome: str
    detail: str
    seconds: float

    @property
    def down(self) -> bool:
        return self.outcome in (ON_GROUND, LANDED)

    def describe(self) -> str:
        return f"{self.outcome} ({self.detail}, {self.seconds:.1f} s)"


def link_address(url: str) -> tuple[str, str, int]:
    """("udpin" | "udpout", host, port) of an agent's autopilot URL; ValueError otherwise."""
    parts = urlsplit(url)
    if parts.scheme not in ("udpin", "udpout") or not parts.hostname or parts.port is None:
        raise ValueError(f"autopilot url {url!r}: the launcher can land only over "
                         "udpin://HOST:PORT or udpout://HOST:PORT")
    return parts.scheme, parts.hostname, parts.port


def is_px4_land(custom_mode: int) -> bool:
    return ((custom_mode >> 16) & 0xFF) == PX4_MAIN_AUTO and ((custom_mode >> 24) & 0xFF) == PX4_SUB_AUTO_LAND


class _Link:
    """One UDP MAVLink link to one autopilot, from the launcher."""

    def __init__(self, url: str) -> None:
        kind, host, port = link_address(url)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if kind == "udpin":
                self.sock.bind((host, port))   # the dead agent's port: free once it is gone
                self.peer: tuple[str, int] | None = None
            else:
                self.sock.bind((host, 0))
                self.peer = (host, port)
        except OSError:
            self.sock.close()
            raise
        self.sock.settimeout(0.1)
        self.mav = M.MAVLink(None, srcSystem=LAUNCHER_SYSTEM_ID, srcComponent=LAUNCHER_COMPONENT_ID)
        self.mav.robust_parsing = True

    def close(self) -> None:
        self.sock.close()

    def send(self, msg) -> None:
        if self.peer is not None:
            self.sock.sendto(msg.pack(self.mav), self.peer)

    def receive(self, system_id: int) -> list:
        """Messages from the autopilot of ``system_id`` that arrive within one timeout; the
        first of them also tells an udpin link where to answer."""
        try:
            data, addr = self.sock.recvfrom(65535)
        except (socket.timeout, BlockingIOError):
            return []
        out = []
        for msg in self.mav.parse_buffer(data) or []:
            if msg.get_srcSystem() == system_id and msg.get_srcComponent() == M.MAV_COMP_ID_AUTOPILOT1:
                out.append(msg)
                if self.peer is None:
                    self.peer = addr
        return out


def land_vehicle(url: str, system_id: int, *, heartbeat_wait_s: float = HEARTBEAT_WAIT_S,
                 touchdown_wait_s: float = TOUCHDOWN_WAIT_S) -> LandingOutcome:
    """Land the vehicle of ``system_id`` on ``url`` and wait until it is on the ground. Never
    raises: every failure is a NOT_LANDED outcome that says why."""
    t0 = time.monotonic()

    def done(outcome: str, detail: str) -> LandingOutcome:
        return LandingOutcome(outcome, detail, time.monotonic() - t0)

    try:
        link = _Link(url)
    except (OSError, ValueError) as e:
        return done(NOT_LANDED, f"cannot open {url}: {e}")
    try:
        return _land(link, system_id, heartbeat_wait_s, touchdown_wait_s, done)
    except OSError as e:
        return done(NOT_LANDED, f"link {url} failed: {e}")
    finally:
        link.close()


def _land(link: _Link, system_id: int, heartbeat_wait_s: float, touchdown_wait_s: float, done) -> LandingOutcome:
    heartbeat = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3)
    land = M.MAVLink_command_long_message(system_id, M.MAV_COMP_ID_AUTOPILOT1, M.MAV_CMD_NAV_LAND, 0,
                                          0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan"))
    armed: bool | None = None
    landing = False            # the autopilot took the land: an ACK accepted it or its mode shows it
    on_ground = False
    rejected = ""
    t_start = time.monotonic()
    t_land: float | None = None
    last_heartbeat_sent = last_land_sent = -1e9
    while True:
        now = time.monotonic()
        if now - last_heartbeat_sent >= 1.0:
            link.send(heartbeat)           # an udpout link is silent until we talk
            last_heartbeat_sent = now
        for msg in link.receive(system_id):
            kind = msg.get_type()
            if kind == "HEARTBEAT":
                armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                landing = landing or (armed and is_px4_land(msg.custom_mode))
            elif kind == "EXTENDED_SYS_STATE":
                on_ground = msg.landed_state == M.MAV_LANDED_STATE_ON_GROUND
            elif kind == "COMMAND_ACK" and msg.command == M.MAV_CMD_NAV_LAND:
                if msg.result in (M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_IN_PROGRESS):
                    landing = True
                else:
                    rejected = f"LAND answered with MAV_RESULT {msg.result}"
        now = time.monotonic()
        if armed is None:
            if now - t_start > heartbeat_wait_s:
                return done(NOT_LANDED, f"no heartbeat from system {system_id} within {heartbeat_wait_s:.0f} s")
            continue
        if t_land is None:
            if not armed:
                return done(ON_GROUND, "disarmed")
            t_land = now
        elif not armed or (landing and on_ground):
            return done(LANDED, "disarmed" if not armed else "on the ground")
        if not landing and now - last_land_sent >= LAND_RESEND_S:
            link.send(land)
            last_land_sent = now
        if now - t_land > touchdown_wait_s:
            why = "LAND accepted" if landing else (rejected or "LAND not acknowledged")
            return done(NOT_LANDED, f"{why}, not on the ground after {touchdown_wait_s:.0f} s")
