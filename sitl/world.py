"""The world process: fixed-step real-time physics for every vehicle, one MAVLink UDP
endpoint per vehicle, the virtual OptiTrack, and the fault-injection control port.

Vehicle i sends MAVLink 2 (system id i+1, component 1) to 127.0.0.1:base_port+i, like PX4's
multi-vehicle SITL (instance N -> 14540+N), from its own socket; it also answers any other
address that sends to that socket (a ground station on udpout). One asyncio loop owns
everything; :meth:`World.run` runs until cancelled.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import socket
import sys
import time
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from companion import frames

from .faults import FaultState, parse_request
from .layout import Layout
from .natnet import NatNetServer, RigidBodyDef, RigidBodySample
from .px4 import NavState
from .vehicle import Vehicle

__all__ = ["World", "WorldOptions", "NatNetOptions"]

PEER_TTL_S = 10.0
MAX_CATCH_UP_S = 1.0       # physics backlog replayed after a late wake-up [s]; longer: skipped
MAX_STEP_S = 0.05          # longest physics step when catching up [s]
AIRBORNE_Z_M = 0.3         # truth height above which a vehicle counts as flying (separation) [m]
BUSY_BUDGET = 0.5          # share of the wall clock the world may use before streams thin out
MAX_RATE_SCALE = 4.0       # unrequested streams slow down at most this much
RATE_ADAPT_S = 2.0         # time constant of that adaptation [s]
SOCKET_BUFFER_BYTES = 4 * 1024 * 1024   # asked for each vehicle socket, both ways (the kernel may cap it)
DRAIN_LIMIT = 1024         # datagrams read from one socket per wake-up before telemetry


@dataclass(frozen=True)
class NatNetOptions:
    command_port: int = 1510
    data_port: int = 1511
    multicast: bool = True
    rate_hz: float = 120.0


@dataclass(frozen=True)
class WorldOptions:
    base_port: int = 14540
    physics_hz: float = 100.0
    control_port: int = 0          # 0: any free port (printed in the ready line)
    natnet: NatNetOptions | None = None
    bind_port_base: int = 0        # local port of vehicle i's socket: bind_port_base+i (0: any)
    gcs_port: int | None = None    # every vehicle also sends to 127.0.0.1:gcs_port (QGroundControl)


class _Writer:
    """pymavlink's MAVLink(file=...) target: hands each encoded packet to the endpoint."""

    def __init__(self, endpoint: "MavlinkEndpoint") -> None:
        self.endpoint = endpoint

    def write(self, buf: bytes) -> None:
        self.endpoint.send(bytes(buf))


class MavlinkEndpoint(asyncio.DatagramProtocol):
    """One vehicle's UDP socket, with its fault switches (drop, delay, freeze, kill)."""

    def __init__(self, world: "World", index: int, targets: tuple[tuple[str, int], ...]) -> None:
        self.world = world
        self.index = index
        self.targets = targets
        self.peers: dict[tuple[str, int], float] = {}
        self.transport: asyncio.DatagramTransport | None = None
        self.sock: socket.socket | None = None   # the transport's socket, read directly by drain()
        self.mav = mavlink2.MAVLink(_Writer(self), srcSystem=index + 1, srcComponent=1)
        self.mav.robust_parsing = True
        self.rx = mavlink2.MAVLink(None)
        self.rx.robust_parsing = True
        self.sent = 0
        self.received = 0
        self.errors = 0
        self._sender: tuple[str, int] | None = None   # who sent the message being handled

    @property
    def faults(self) -> FaultState:
        return self.world.faults[self.index]

    def connection_made(self, transport) -> None:
        self.transport = transport

    def _blocked(self) -> bool:
        f = self.faults
        return f.drop_link or f.frozen or f.killed

    def send(self, buf: bytes) -> None:
        if self._blocked() or self.transport is None:
            return
        if self.faults.delay_s > 0:
            self.world.loop.call_later(self.faults.delay_s, self._sendto_all, buf)
        else:
            self._sendto_all(buf)

    def reply_to_sender(self, msg) -> None:
        """Send msg only to the address whose message is being handled (PX4 answers a command
        on the link it came from); outside a handler, as :meth:`send` to everyone."""
        if self._sender is None:
            self.mav.send(msg)
            return
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        if self._blocked() or self.transport is None:
            return
        dest = self._sender
        if self.faults.delay_s > 0:
            self.world.loop.call_later(self.faults.delay_s, self._sendto, buf, (dest,))
        else:
            self._sendto(buf, (dest,))

    def _sendto_all(self, buf: bytes) -> None:
        if self.transport is None or self.faults.killed:
            return
        now = time.monotonic()
        dests = set(self.targets)
        for addr, seen in list(self.peers.items()):
            if now - seen > PEER_TTL_S:
                del self.peers[addr]
            else:
                dests.add(addr)
        self._sendto(buf, dests)

    def _sendto(self, buf: bytes, dests) -> None:
        if self.transport is None or self.faults.killed:
            return
        for addr in dests:
            try:
                self.transport.sendto(buf, addr)
                self.sent += 1
            except OSError:
                pass  # nobody listening on loopback is not an error for UDP

    def datagram_received(self, data: bytes, addr) -> None:
        if self._blocked():
            return
        if self.faults.delay_s > 0:
            self.world.loop.call_later(self.faults.delay_s, self._deliver, data, addr)
        else:
            self._deliver(data, addr)

    def drain(self) -> int:
        """Handle every datagram waiting in the socket now; returns how many.

        The event loop's datagram transport reads one datagram per socket per loop
        iteration, and the world's physics wake-up (telemetry for every vehicle) runs as one
        callback: a command that arrived just before a wake-up would wait behind all of it.
        The world drains every socket first, so commands are handled and acknowledged
        before the telemetry of that wake-up is built."""
        n = 0
        while n < DRAIN_LIMIT and self.sock is not None and self.transport is not None:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break   # ICMP errors surface here on some systems; nothing to handle
            n += 1
            self.datagram_received(data, addr)
        return n

    def error_received(self, exc) -> None:
        pass  # ICMP port unreachable while no client listens yet

    def _deliver(self, data: bytes, addr) -> None:
        if self._blocked():
            return
        self.peers[addr] = time.monotonic()
        try:
            msgs = self.rx.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed input even when robust
            return
        vehicle = self.world.vehicles[self.index]
        now = time.monotonic()
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                continue
            self.received += 1
            self._sender = addr
            try:
                vehicle.handle(msg, now)
            except Exception as e:   # a message we cannot use must not stop the vehicle
                self.errors += 1
                if self.errors <= 5:
                    print(f"sitl: vehicle {self.index}: {msg.get_type()} not handled: {e!r}", file=sys.stderr)
            finally:
                self._sender = None


class World:
    """All vehicles of one ``sitl`` run. Build, then ``await run()``; see module docstring."""

    def __init__(self, layout: Layout, options: WorldOptions) -> None:
        if not layout.vehicles:
            raise ValueError("a world needs at least one vehicle")
        self.layout = layout
        self.options = options
        self.faults = [FaultState() for _ in layout.vehicles]
        self.vehicles: list[Vehicle] = []
        self.endpoints: list[MavlinkEndpoint] = []
        self.natnet: NatNetServer | None = None
        self.control_port: int | None = None
        self._control: asyncio.DatagramTransport | None = None
        self._timers: dict[tuple[int, str], asyncio.TimerHandle] = {}
        self.loop: asyncio.AbstractEventLoop | None = None
        self.ticks = 0
        self.late_steps = 0    # physics steps run to catch up after a late wake-up
        self.overruns = 0      # backlogs too long to replay (the process was stopped)
        self.wakeups = 0       # physics wake-ups (ticks - late_steps when every one stepped)
        self.busy_s = 0.0      # time spent stepping and sending telemetry [s]
        self.busy_fraction = 0.0   # smoothed share of the wall clock spent so
        self.rate_scale = 1.0      # interval multiplier of unrequested streams (see run)
        # The closest two vehicles came, in truth (not as any agent reported it): the judge of
        # agent collisions that no telemetry delay or stalled reporter can fool. In the plane,
        # between vehicles both flown in OFFBOARD (the law's 2-D world: the thesis' collision),
        # and in space between any two airborne ones (takeoff and landing are at staggered
        # altitudes, where a pass in the plane is not a collision).
        self.min_separation_m: float | None = None
        self.min_separation_pair: tuple[int, int] | None = None
        self.min_separation_3d_m: float | None = None

    # ------------------------------------------------------------------ lifecycle

    async def start(self) -> None:
        self.loop = asyncio.get_running_loop()
        now = time.monotonic()
        for cfg in self.layout.vehicles:
            targets = [("127.0.0.1", self.options.base_port + cfg.index)]
            if self.options.gcs_port:
                targets.append(("127.0.0.1", self.options.gcs_port))
            ep = MavlinkEndpoint(self, cfg.index, tuple(targets))
            local = self.options.bind_port_base + cfg.index if self.options.bind_port_base else 0
            ep.sock = _vehicle_socket(local)
            await self.loop.create_datagram_endpoint(lambda ep=ep: ep, sock=ep.sock)
            self.endpoints.append(ep)
            vehicle = Vehicle(cfg, now, ep.mav.send)
            if cfg.autopilot.acks_to_sender:
                vehicle.reply = ep.reply_to_sender
            self.vehicles.append(vehicle)
        self._control, _ = await self.loop.create_datagram_endpoint(
            lambda: _ControlProtocol(self), local_addr=("127.0.0.1", self.options.control_port))
        self.control_port = self._control.get_extra_info("sockname")[1]
        if self.options.natnet is not None:
            o = self.options.natnet
            self.natnet = NatNetServer(self._mocap_definitions, self._mocap_bodies, command_port=o.command_port,
                                       data_port=o.data_port, multicast=o.multicast, rate_hz=o.rate_hz)
            await self.natnet.start()

    async def stop(self) -> None:
        if self.natnet:
            await self.natnet.stop()
        for ep in self.endpoints:
            if ep.transport:
                ep.transport.close()
        if self._control:
            self._control.close()

    async def run(self) -> None:
        """Physics on the wall clock until cancelled, within the machine's means.

        Each wake-up advances the physics clock until it has caught up with the wall clock,
        so a tick that starts late still moves every vehicle as far as the real time that
        passed (on a busy machine a vehicle takes off, flies and lands as fast as on an idle
        one). On time, that is one step of ``1 / physics_hz``; late, the backlog is covered in
        steps of up to ``MAX_STEP_S`` (every model integrates any step exactly or stably), so
        catching up costs little more than one tick: a stub that replayed every missed tick
        would fall further behind each time. Telemetry is built once per wake-up, from the
        state at the wall clock: a late wake-up sends one fresh sample of each due stream,
        never a burst of stale ones. Between wake-ups the loop yields, so every datagram that
        arrived meanwhile is handled (and every command acknowledged).

        When the world needs more than ``BUSY_BUDGET`` of the wall clock, the streams nobody
        asked for by rate thin out (PX4's mavlink module does the same when a link's data rate
        is exceeded); heartbeats, acknowledgements, replies and requested streams never do.
        A backlog longer than ``MAX_CATCH_UP_S`` (the process was stopped, not merely late) is
        not replayed: the world resumes from now and counts an overrun.
        """
        dt = 1.0 / self.options.physics_hz
        max_step = max(dt, MAX_STEP_S)
        sim_t = time.monotonic()
        prev_wake = sim_t
        while True:
            for ep in self.endpoints:      # commands first: see MavlinkEndpoint.drain
                ep.drain()
            now = time.monotonic()
            if now - sim_t > MAX_CATCH_UP_S:
                self.overruns += 1
                sim_t = now - dt
            steps = 0
            self.wakeups += 1
            while sim_t + dt <= now:
                h = min(max_step, now - sim_t)
                sim_t += h
                for v, f in zip(self.vehicles, self.faults):
                    if not (f.killed or f.frozen):
                        v.step(h, sim_t)
                steps += 1
            if steps:
                self.ticks += steps
                self.late_steps += steps - 1
                self._track_separation()
                for v, f in zip(self.vehicles, self.faults):
                    if not (f.killed or f.frozen):
                        v.telemetry.rate_scale = self.rate_scale
                        v.send_due_telemetry(now)
            busy = time.monotonic() - now
            self.busy_s += busy
            self._adapt_rates(busy, now - prev_wake)
            prev_wake = now
            await asyncio.sleep(max(0.0, sim_t + dt - time.monotonic()))

    def _track_separation(self) -> None:
        """Update the closest approaches (see ``min_separation_m``): in the plane of two vehicles
        flown in OFFBOARD, in space of two airborne ones."""
        airborne = [i for i, (v, f) in enumerate(zip(self.vehicles, self.faults))
                    if not f.killed and v.dyn.position[2] > AIRBORNE_Z_M]
        if len(airborne) < 2:
            return
        p = np.array([self.vehicles[i].dyn.position for i in airborne])
        diff = p[:, None, :] - p[None, :, :]
        far = np.full(len(p), np.inf)
        d3 = np.sqrt((diff * diff).sum(axis=-1))
        d3[np.diag_indices(len(p))] = far
        m3 = float(d3.min())
        if self.min_separation_3d_m is None or m3 < self.min_separation_3d_m:
            self.min_separation_3d_m = m3
        flown = np.array([self.vehicles[i].nav is NavState.OFFBOARD for i in airborne])
        if flown.sum() < 2:
            return
        d2 = np.hypot(diff[..., 0], diff[..., 1])
        d2[~(flown[:, None] & flown[None, :])] = np.inf
        d2[np.diag_indices(len(p))] = far
        k = int(np.argmin(d2))
        a, b = divmod(k, len(p))
        if self.min_separation_m is None or d2[a, b] < self.min_separation_m:
            self.min_separation_m = float(d2[a, b])
            self.min_separation_pair = (airborne[a], airborne[b])

    def _adapt_rates(self, busy_s: float, period_s: float) -> None:
        """Slowly scale the unrequested streams' intervals so that the world's busy fraction
        stays near BUSY_BUDGET (1: full rate, at most MAX_RATE_SCALE)."""
        if period_s <= 0:
            return
        frac = min(busy_s / period_s, 1.0)
        k = min(period_s / RATE_ADAPT_S, 1.0)
        self.busy_fraction += k * (frac - self.busy_fraction)
        target = self.rate_scale * self.busy_fraction / BUSY_BUDGET
        self.rate_scale = min(MAX_RATE_SCALE, max(1.0, self.rate_scale + k * (target - self.rate_scale)))

    # ------------------------------------------------------------------ reporting

    def ready_event(self) -> dict:
        return {
            "event": "ready",
            "vehicles": [{"index": v.config.index, "sysid": v.sysid,
                          "mavlink_port": self.options.base_port + v.config.index,
                          "local_port": ep.transport.get_extra_info("sockname")[1] if ep.transport else None,
                          "start": [float(c) for c in v.config.start],
                          "rigid_body_name": v.config.body_name, "rigid_body_id": v.config.index + 1,
                          "dynamics": v.config.dynamics.model,
                          "autopilot": dataclasses.asdict(v.config.autopilot),
                          "position_source": ("vision" if not v.gps_is_position_source else
                                              "vision+gps" if v.vision_is_position_source else "gps")}
                         for v, ep in zip(self.vehicles, self.endpoints)],
            "natnet": self.natnet.info() if self.natnet else None,
            "control_port": self.control_port,
            "physics_hz": self.options.physics_hz,
            "gcs_port": self.options.gcs_port,
        }

    def endpoint_table(self) -> str:
        lines = [f"{'vehicle':>7} {'sysid':>5}  {'MAVLink (listen here)':<28} {'start (world x, y, z) [m]':<28} "
                 f"{'mocap body':<12} dynamics"]
        for v in self.vehicles:
            port = self.options.base_port + v.config.index
            start = "(" + ", ".join(f"{c:.2f}" for c in v.config.start) + ")"
            d = v.config.dynamics
            dyn = f"{d.model}" + (f" lag {d.lag_s:g}s" if d.model == "first_order" else "") + \
                  (f" delay {d.delay_s:g}s" if d.delay_s else "")
            lines.append(f"{v.config.index:>7} {v.sysid:>5}  udpin://127.0.0.1:{port:<11} {start:<28} "
                         f"{v.config.body_name:<12} {dyn}")
        if self.options.gcs_port:
            lines.append(f"GCS link: every vehicle also sends to 127.0.0.1:{self.options.gcs_port} (QGroundControl)")
        lines.append("MAVSDK: await mavsdk.add_any_connection('udpin://127.0.0.1:PORT'); "
                     "MAVProxy: mavproxy.py --master=udpin:127.0.0.1:PORT; QGroundControl: add a UDP link on PORT")
        if self.natnet:
            i = self.natnet.info()
            where = f"multicast {i['multicast_group']}:{i['data_port']}" if i["multicast_group"] else \
                "unicast to clients of the command port"
            lines.append(f"NatNet {i['natnet_version']} (Motive 3.x, Y-up): command port 127.0.0.1:{i['command_port']}, "
                         f"{where}, {i['rate_hz']:g} Hz, bodies "
                         + ", ".join(f"{b['id']}:{b['name']}" for b in i["rigid_bodies"]))
        lines.append(f"faults: sitl fault --control-port {self.control_port} --vehicle I KIND  (Ctrl-C stops)")
        return "\n".join(lines)

    # ------------------------------------------------------------------ mocap

    def _mocap_definitions(self) -> list[RigidBodyDef]:
        defs = [RigidBodyDef(v.config.index + 1, v.config.body_name, v.config.index)
                for v, f in zip(self.vehicles, self.faults) if not f.killed]
        base = 101
        for j, _ in enumerate(self.layout.obstacles):
            defs.append(RigidBodyDef(base + j, f"obstacle{j + 1}"))
        if self.layout.target is not None:
            defs.append(RigidBodyDef(200, "target"))
        return defs

    def _mocap_bodies(self) -> list[RigidBodySample]:
        out = []
        for v, f in zip(self.vehicles, self.faults):
            if f.killed or f.mocap == "absent":
                continue
            p = frames.world_to_motive(v.dyn.measured_position())
            # FRD body in NED (roll, pitch, yaw) -> FLU body in world -> Motive
            q_world = frames.ned_quat_to_world(frames.euler_zyx_to_quat(v.roll, v.pitch, v.yaw_ned))
            q = frames.world_quat_to_motive(q_world)
            out.append(RigidBodySample(v.config.index + 1, tuple(float(c) for c in p), (q.x, q.y, q.z, q.w),
                                       tracked=f.mocap is None))
        for j, (x, y) in enumerate(self.layout.obstacles):
            p = frames.world_to_motive(np.array([x, y, 0.0]))
            out.append(RigidBodySample(101 + j, tuple(float(c) for c in p), (0.0, 0.0, 0.0, 1.0)))
        if self.layout.target is not None:
            p = frames.world_to_motive(np.array([self.layout.target[0], self.layout.target[1], 0.0]))
            out.append(RigidBodySample(200, tuple(float(c) for c in p), (0.0, 0.0, 0.0, 1.0)))
        return out

    # ------------------------------------------------------------------ faults

    def apply_fault(self, req: dict) -> dict:
        kind = req["kind"]
        if kind == "status":
            now = time.monotonic()
            return {"ok": True, "vehicles": [{**v.summary(now), "faults": f.as_dict()}
                                             for v, f in zip(self.vehicles, self.faults)],
                    "world": {"ticks": self.ticks, "late_steps": self.late_steps, "overruns": self.overruns,
                              "wakeups": self.wakeups, "busy_s": round(self.busy_s, 3),
                              "rate_scale": round(self.rate_scale, 2),
                              "min_separation_m": (None if self.min_separation_m is None
                                                   else round(self.min_separation_m, 4)),
                              "min_separation_vehicles": self.min_separation_pair,
                              "min_separation_3d_m": (None if self.min_separation_3d_m is None
                                                      else round(self.min_separation_3d_m, 4))}}
        target = req["vehicle"]
        indices = range(len(self.vehicles)) if target == "all" else [target]
        for i in indices:
            if i >= len(self.vehicles):
                raise ValueError(f"vehicle {i} does not exist (this world has {len(self.vehicles)}, 0-based)")
        for i in indices:
            self._apply_one(i, req)
        return {"ok": True, "vehicle": target, "kind": kind,
                "faults": self.faults[target].as_dict() if target != "all" else [f.as_dict() for f in self.faults]}

    def _apply_one(self, i: int, req: dict) -> None:
        f = self.faults[i]
        kind = req["kind"]
        if f.killed and kind != "status":
            raise ValueError(f"vehicle {i} was killed; nothing more can happen to it")
        if kind == "drop_link":
            f.drop_link = True
        elif kind == "delay_link":
            f.delay_s = float(req["delay_s"])
        elif kind == "freeze":
            f.frozen = True
        elif kind == "stop_mocap":
            f.mocap = req["mode"]
        elif kind == "kill":
            f.killed = True
            ep = self.endpoints[i]
            if ep.transport:
                ep.transport.close()
                ep.transport = None
            ep.sock = None
        elif kind == "restore":
            self._clear(i, "all")
            return
        duration = req.get("duration_s")
        if duration and kind != "kill":
            key = (i, kind)
            if key in self._timers:
                self._timers[key].cancel()
            assert self.loop is not None
            self._timers[key] = self.loop.call_later(float(duration), self._clear, i, kind)

    def _clear(self, i: int, kind: str) -> None:
        f = self.faults[i]
        if kind in ("drop_link", "all"):
            f.drop_link = False
        if kind in ("delay_link", "all"):
            f.delay_s = 0.0
        if kind in ("freeze", "all"):
            f.frozen = False
        if kind in ("stop_mocap", "all"):
            f.mocap = None
        for key in [k for k in self._timers if k[0] == i and (kind == "all" or k[1] == kind)]:
            self._timers.pop(key).cancel()


def _vehicle_socket(local_port: int) -> socket.socket:
    """A vehicle's UDP socket on 127.0.0.1:local_port (0: any), non-blocking, with large
    buffers: a stub descheduled on a busy machine keeps the commands that arrive meanwhile
    instead of the kernel dropping them, and a telemetry burst never fills the send side."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for opt in (socket.SO_RCVBUF, socket.SO_SNDBUF):
            try:
                sock.setsockopt(socket.SOL_SOCKET, opt, SOCKET_BUFFER_BYTES)
            except OSError:
                pass   # the kernel's default then; not a reason to refuse to start
        sock.bind(("127.0.0.1", local_port))
        sock.setblocking(False)
    except OSError:
        sock.close()
        raise
    return sock


class _ControlProtocol(asyncio.DatagramProtocol):
    def __init__(self, world: World) -> None:
        self.world = world
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        try:
            reply = self.world.apply_fault(parse_request(data))
        except ValueError as e:
            reply = {"ok": False, "error": str(e)}
        if self.transport:
            self.transport.sendto(json.dumps(reply).encode(), addr)
