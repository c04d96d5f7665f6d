"""Side by side: one command sequence flown on a ``sitl`` stub vehicle and on a real PX4 SITL.

``scripts/px4-vs-stub --px4 DIR`` (or ``COMPANION_PX4_DIR``) starts one stub vehicle and one
PX4 SIH instance (DIR holds ``bin/px4`` and ``etc/``, as PX4's ``build/px4_sitl_default``),
flies both with the client the agent uses (MAVSDK ``mavsdk.asyncio``) and judges the raw
MAVLink on the way with pymavlink, then prints each fact with the stub's and PX4's values:
``same`` or ``DIFF``, ranges over ``--runs``. ``--table`` prints the same as a Markdown
table (``sitl/README.md`` holds one).

Every datagram between the vehicle and MAVSDK passes a :class:`Tap`: it times each message
(so a timing is when the vehicle said it, not when MAVSDK noticed), counts the API link's
traffic by message id, sends the few raw requests MAVSDK cannot (GPS_GLOBAL_ORIGIN,
HOME_POSITION), and stops the setpoints on the way to the vehicle to trigger the
offboard-loss failsafe as a dead sender would. A second socket listens where the vehicle's
GCS link sends (PX4: 14550, fixed; run this inside ``scripts/netns-run`` so that it is free).

The sequence: discover, ground facts (local z, home, origin), arm, take off to 2.5 m,
OFFBOARD with a zero velocity, 1 m/s north for 3 s, zero, stop the setpoints, LAND, wait for
the disarm and the mode after it.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import select
import shlex
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from dataclasses import dataclass
from typing import Callable

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["main", "Tap", "run_sequence", "METRICS", "judge", "format_lines", "format_table"]

M = mavlink2
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PX4_GCS_PORT = 14550          # where every PX4 SITL instance's GCS link sends
PX4_API_BASE = 14540          # instance N's API link sends to 14540+N (see px4_api_port)
TAKEOFF_ALT_M = 2.5           # MIS_TAKEOFF_ALT's default on both
LEG_SPEED_MPS = 1.0
LEG_S = 3.0
TAP_SYSID, TAP_COMPID = 250, 190
LENGTH_TOL_M = 0.1            # lengths and speeds this close count as the same
NOISE_FLOOR_M = 0.05          # a value that varies less than this over runs is exact, not noisy
EXTRA_BEAT_GAP_S = 0.4        # a heartbeat this soon after the one before is an extra one (a loaded
                              # machine delays a regular one by less; the stub's extra ones come at
                              # any phase, so one of a flight's changes comes this soon)


@dataclass
class Heard:
    """One message the vehicle sent, as the tap saw it."""

    t: float        # time.monotonic() at arrival
    msg: object     # pymavlink message
    size: int       # bytes on the wire


class Tap:
    """A UDP relay between a vehicle's API link and a MAVSDK client that times every message.

    The vehicle sends to ``api_port`` (bound here); MAVSDK listens on ``client_port`` and its
    replies come back to this relay, which passes them to the vehicle's address. With
    ``drop_setpoints`` set, SET_POSITION_TARGET_* and SET_ATTITUDE_TARGET from the client go
    nowhere. A second socket (``gcs_port``, optional) records what the GCS link carries.
    """

    def __init__(self, api_port: int, gcs_port: int | None = None) -> None:
        self.api = _udp(api_port)
        self.client = _udp(0)                 # talks to MAVSDK, which listens on client_port
        self.client_port = _free_port()
        self.gcs = None
        self.gcs_error = ""
        if gcs_port is not None:
            try:
                self.gcs = _udp(gcs_port)
            except OSError as e:
                self.gcs_error = f"cannot listen on {gcs_port}: {e}"
        self.vehicle_addr: tuple[str, int] | None = None
        self.mavsdk_addr = ("127.0.0.1", self.client_port)
        self.heard: list[Heard] = []
        self.gcs_heard: list[Heard] = []
        self.drop_setpoints = False
        self.dropped = 0
        self._rx_api = M.MAVLink(None)
        self._rx_api.robust_parsing = True
        self._rx_client = M.MAVLink(None)
        self._rx_client.robust_parsing = True
        self._rx_gcs = M.MAVLink(None)
        self._rx_gcs.robust_parsing = True
        self._tx = M.MAVLink(None, srcSystem=TAP_SYSID, srcComponent=TAP_COMPID)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="tap", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        for s in (self.api, self.client, self.gcs):
            if s is not None:
                s.close()

    # -------------------------------------------------------------- relay thread

    def _run(self) -> None:
        socks = [s for s in (self.api, self.client, self.gcs) if s is not None]
        while not self._stop.is_set():
            ready, _, _ = select.select(socks, [], [], 0.1)
            now = time.monotonic()
            for s in ready:
                try:
                    data, addr = s.recvfrom(65535)
                except OSError:
                    continue
                if s is self.api:
                    self.vehicle_addr = addr
                    self._record(self._rx_api, data, now, self.heard)
                    self.client.sendto(data, self.mavsdk_addr)
                elif s is self.client:
                    if self.vehicle_addr is not None and not self._blocked(data):
                        self.api.sendto(data, self.vehicle_addr)
                else:
                    self._record(self._rx_gcs, data, now, self.gcs_heard)

    def _record(self, parser, data: bytes, now: float, into: list) -> None:
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:
            return
        with self._lock:
            for m in msgs:
                if m.get_type() != "BAD_DATA":
                    into.append(Heard(now, m, len(m.get_msgbuf())))

    def _blocked(self, data: bytes) -> bool:
        if not self.drop_setpoints:
            return False
        try:
            msgs = self._rx_client.parse_buffer(data) or []
        except Exception:
            return False
        if any(m.get_type() in ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT",
                                "SET_ATTITUDE_TARGET") for m in msgs):
            self.dropped += 1
            return True
        return False

    # -------------------------------------------------------------- queries

    def send(self, msg) -> None:
        if self.vehicle_addr is not None:
            self.api.sendto(msg.pack(self._tx), self.vehicle_addr)

    def since(self, t: float, kind: str | None = None, where: list | None = None) -> list[Heard]:
        with self._lock:
            src = list(self.heard if where is None else where)
        return [h for h in src if h.t >= t and (kind is None or h.msg.get_type() == kind)]

    async def first(self, pred: Callable[[object], bool], after: float, timeout_s: float,
                    kind: str | None = None) -> Heard | None:
        """The first message since ``after`` for which pred holds, waiting up to timeout_s."""
        deadline = time.monotonic() + timeout_s
        seen = 0
        while True:
            hs = self.since(after, kind)
            for h in hs[seen:]:
                if pred(h.msg):
                    return h
            seen = len(hs)
            if time.monotonic() > deadline:
                return None
            await asyncio.sleep(0.02)

    async def request(self, msg_id: int, sysid: int, timeout_s: float = 3.0) -> tuple[object | None, int | None]:
        """REQUEST_MESSAGE msg_id: (the message or None, the ACK's result or None)."""
        t = time.monotonic()
        self.send(M.MAVLink_command_long_message(sysid, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, msg_id,
                                                 0, 0, 0, 0, 0, 0))
        name = M.mavlink_map[msg_id].msgname
        reply = await self.first(lambda m: True, t, timeout_s, kind=name)
        acks = [h.msg.result for h in self.since(t, "COMMAND_ACK")
                if h.msg.command == M.MAV_CMD_REQUEST_MESSAGE and h.msg.target_system == TAP_SYSID]
        return (reply.msg if reply else None), (acks[0] if acks else None)


def _udp(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    return s


# ------------------------------------------------------------------ heartbeats

def _is_autopilot_heartbeat(m) -> bool:
    return m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and m.autopilot == M.MAV_AUTOPILOT_PX4


def _armed(m) -> bool:
    return bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


def _mode(m) -> str:
    return mavutil.mode_string_v10(m)


def _extra_heartbeats(tap: Tap, t0: float, f: dict) -> None:
    """Whether a change of arming or mode came in a heartbeat of its own: one that followed
    the one before it much sooner than the 1 Hz period (the stub's extra heartbeat comes at
    once, at any phase of the regular ones; PX4's next regular one carries the change)."""
    beats = [b for b in tap.since(t0, "HEARTBEAT") if _is_autopilot_heartbeat(b.msg)]
    arm_gaps, mode_gaps = [], []
    for prev, b in zip(beats, beats[1:]):
        if _armed(b.msg) != _armed(prev.msg):
            arm_gaps.append(b.t - prev.t)
        elif _mode(b.msg) != _mode(prev.msg):
            mode_gaps.append(b.t - prev.t)
    f["beat_gap_on_arm_s"] = min(arm_gaps, default=math.inf)
    f["beat_gap_on_mode_s"] = min(mode_gaps, default=math.inf)
    f["extra_heartbeat_on_arm"] = f["beat_gap_on_arm_s"] < EXTRA_BEAT_GAP_S
    f["extra_heartbeat_on_mode"] = f["beat_gap_on_mode_s"] < EXTRA_BEAT_GAP_S


# ------------------------------------------------------------------ the sequence

async def run_sequence(tap: Tap, say: Callable[[str], None] = lambda s: None) -> dict:
    """Fly the sequence through ``tap``; return the facts (name -> number, bool or text)."""
    from mavsdk.asyncio import Configuration, ComponentType, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    f: dict = {}
    cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(cfg) as mav:
        await mav.add_any_connection(f"udpin://127.0.0.1:{tap.client_port}")
        t0 = time.monotonic()
        drone = await mav.first_autopilot(timeout_s=60)
        if drone is None:
            f["error"] = "no autopilot discovered in 60 s"
            return f
        f["discovery_s"] = time.monotonic() - t0
        act, off, tel = ActionAsync(drone), OffboardAsync(drone), TelemetryAsync(drone)
        hb = await tap.first(_is_autopilot_heartbeat, 0, 5)
        sysid = hb.msg.get_srcSystem() if hb else 1
        f["mode_at_boot"] = _mode(hb.msg) if hb else "?"
        t = time.monotonic()
        if await _first(tel.subscribe_health(), lambda h: h.is_local_position_ok and h.is_home_position_ok, 90) is None:
            f["error"] = "no local position / home within 90 s"
            return f
        f["position_ok_s"] = time.monotonic() - t
        say("ground")
        await asyncio.sleep(2.0)
        zs = [h.msg.z for h in tap.since(time.monotonic() - 2.0, "LOCAL_POSITION_NED")]
        f["ground_z_m"] = statistics.fmean(zs) if zs else math.nan
        f["ground_z_spread_m"] = (max(zs) - min(zs)) if zs else math.nan
        origin, origin_ack = await tap.request(M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, sysid)
        f["gps_global_origin"] = (f"{origin.latitude * 1e-7:.6f}, {origin.longitude * 1e-7:.6f}, "
                                  f"{origin.altitude * 1e-3:.1f} m" if origin else f"none (ACK {origin_ack})")
        home, home_ack = await tap.request(M.MAVLINK_MSG_ID_HOME_POSITION, sysid)
        f["home_z_before_arm_m"] = home.z if home else f"none (ACK {home_ack})"

        say("arm")
        t = time.monotonic()
        await act.arm()
        f["arm_ack_s"] = time.monotonic() - t
        h = await tap.first(lambda m: _is_autopilot_heartbeat(m) and _armed(m), t, 10)
        f["arm_heartbeat_s"] = h.t - t if h else math.inf
        await asyncio.sleep(0.3)
        home, _ = await tap.request(M.MAVLINK_MSG_ID_HOME_POSITION, sysid)
        home_z = home.z if home else 0.0
        f["home_z_m"] = home.z if home else math.nan
        acks_api = len(tap.since(t, "COMMAND_ACK"))

        say("takeoff")
        await act.set_takeoff_altitude(TAKEOFF_ALT_M)
        t = time.monotonic()
        await act.takeoff()
        f["takeoff_ack_s"] = time.monotonic() - t
        lp = await tap.first(lambda m: (home_z - m.z) >= 0.9 * TAKEOFF_ALT_M, t, 40, kind="LOCAL_POSITION_NED")
        f["takeoff_to_alt_s"] = lp.t - t if lp else math.inf
        tk = await tap.first(lambda m: _is_autopilot_heartbeat(m) and _mode(m) == "TAKEOFF", t, 20)
        lo = await tap.first(lambda m: _is_autopilot_heartbeat(m) and _mode(m) == "LOITER", tk.t if tk else t, 20)
        f["takeoff_to_hold_s"] = lo.t - t if lo else math.inf
        at_hold = [h.msg.z for h in tap.since(t, "LOCAL_POSITION_NED") if lo and h.t <= lo.t]
        f["height_at_hold_m"] = home_z - at_hold[-1] if at_hold else math.nan
        f["abs_z_at_alt_m"] = lp.msg.z if lp else math.nan
        await asyncio.sleep(1.0)

        say("offboard")
        await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        t = time.monotonic()
        await off.start()
        f["offboard_ack_s"] = time.monotonic() - t
        h = await tap.first(lambda m: _is_autopilot_heartbeat(m) and _mode(m) == "OFFBOARD", t, 10)
        f["offboard_heartbeat_s"] = h.t - t if h else math.inf

        say("velocity leg")
        start = tap.since(time.monotonic() - 0.2, "LOCAL_POSITION_NED")[-1].msg
        t = time.monotonic()
        await off.set_velocity_ned(VelocityNedYaw(LEG_SPEED_MPS, 0.0, 0.0, 0.0))
        await asyncio.sleep(LEG_S)
        leg = tap.since(t, "LOCAL_POSITION_NED")
        await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        settled = [h.msg for h in leg if h.t - t >= LEG_S / 2]
        f["leg_speed_mps"] = statistics.fmean(m.vx for m in settled) if settled else math.nan
        f["leg_drift_m"] = max((abs(h.msg.y - start.y) for h in leg), default=math.nan)
        f["leg_dz_m"] = max((abs(h.msg.z - start.z) for h in leg), default=math.nan)
        reach = next((h for h in leg if h.msg.vx >= 0.9 * LEG_SPEED_MPS), None)
        f["leg_90pct_s"] = reach.t - t if reach else math.inf
        await asyncio.sleep(2.0)

        say("setpoints stop")
        tap.drop_setpoints = True
        t = time.monotonic()
        h = await tap.first(lambda m: _is_autopilot_heartbeat(m) and _mode(m) != "OFFBOARD", t, 10)
        f["failsafe_s"] = h.t - t if h else math.inf
        f["failsafe_mode"] = _mode(h.msg) if h else "still OFFBOARD"

        say("land")
        t = time.monotonic()
        await act.land()
        f["land_ack_s"] = time.monotonic() - t
        g = await tap.first(lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND, t, 40,
                            kind="EXTENDED_SYS_STATE")
        f["land_to_on_ground_s"] = g.t - t if g else math.inf
        d = await tap.first(lambda m: _is_autopilot_heartbeat(m) and not _armed(m), t, 40)
        f["land_to_disarmed_s"] = d.t - t if d else math.inf
        await asyncio.sleep(2.5)
        beats = [b for b in tap.since(time.monotonic() - 1.5, "HEARTBEAT") if _is_autopilot_heartbeat(b.msg)]
        f["mode_after_disarm"] = _mode(beats[-1].msg) if beats else "?"
        _extra_heartbeats(tap, t0, f)
        _traffic(tap, t0, f, acks_api)
    return f


def _traffic(tap: Tap, t0: float, f: dict, acks_api: int) -> None:
    heard = tap.since(t0)
    span = max(heard[-1].t - heard[0].t, 1e-3) if heard else 1.0
    f["api_msgs_per_s"] = len(heard) / span
    f["api_bytes_per_s"] = sum(h.size for h in heard) / span
    by_id: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for h in heard:
        e = by_id[h.msg.get_type()]
        e[0] += 1
        e[1] += h.size
    f["api_by_message"] = {k: (round(n / span, 1), round(b / span)) for k, (n, b) in
                           sorted(by_id.items(), key=lambda kv: -kv[1][1])}
    if tap.gcs is None:
        f["acks_on_gcs_link"] = f"not observed ({tap.gcs_error})"
    else:
        acks_gcs = [h for h in tap.gcs_heard if h.t >= t0 and h.msg.get_type() == "COMMAND_ACK"]
        f["acks_on_gcs_link"] = len(acks_gcs) > 0
        f["gcs_msgs_per_s"] = len([h for h in tap.gcs_heard if h.t >= t0]) / span


async def _first(gen, pred, timeout):
    async def go():
        async for v in gen:
            if pred(v):
                return v
    try:
        return await asyncio.wait_for(go(), timeout)
    except asyncio.TimeoutError:
        return None
    finally:
        try:
            await gen.aclose()
        except Exception:
            pass


# ------------------------------------------------------------------ the two vehicles

class Stub:
    """One ``sitl`` vehicle (its own process group) with its API and GCS link on free ports."""

    def __init__(self, extra_args: list[str]) -> None:
        self.api_port = _free_port()
        self.gcs_port = _free_port()
        cmd = [sys.executable, "-m", "sitl.cli", "--vehicles", "1", "--base-port", str(self.api_port),
               "--gcs-port", str(self.gcs_port), *extra_args]
        self.proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                     start_new_session=True, text=True)
        self.label = "stub" + (" " + " ".join(extra_args) if extra_args else "")

    def close(self) -> None:
        _end(self.proc)


class Px4:
    """One PX4 SIH instance from a PX4 SITL build folder (``bin/px4`` and ``etc/``)."""

    def __init__(self, px4_dir: str, instance: int) -> None:
        exe, etc = px4_paths(px4_dir)
        self.workdir = tempfile.mkdtemp(prefix=f"px4-vs-stub-{instance}-")
        exe = _own_command_links(exe, self.workdir)
        env = {**os.environ, "PX4_SIM_MODEL": os.environ.get("PX4_SIM_MODEL", "sihsim_quadx"),
               "PX4_SIMULATOR": "sihsim"}
        self.log = open(os.path.join(self.workdir, "px4.out"), "w")
        self.proc = subprocess.Popen([exe, "-i", str(instance), "-d", etc], cwd=self.workdir, env=env,
                                     stdin=subprocess.DEVNULL, stdout=self.log, stderr=subprocess.STDOUT,
                                     start_new_session=True)
        self.api_port = px4_api_port(instance)
        self.gcs_port = PX4_GCS_PORT
        self.label = f"PX4 (instance {instance})"

    def close(self) -> None:
        _end(self.proc)
        self.log.close()
        shutil.rmtree(self.workdir, ignore_errors=True)


def px4_paths(px4_dir: str) -> tuple[str, str]:
    """(bin/px4, etc) of a PX4 SITL build folder; SystemExit naming what is missing."""
    exe = os.path.join(px4_dir, "bin", "px4")
    etc = os.path.join(px4_dir, "etc")
    if not (os.access(exe, os.X_OK) and os.path.isdir(etc)):
        raise SystemExit(f"px4-vs-stub: {px4_dir!r} is not a PX4 SITL build folder (needs bin/px4 and etc/)")
    return exe, etc


def px4_api_port(instance: int) -> int:
    """Where instance N's API link sends: 14540+N, but 14549 for every N > 9
    (``etc/init.d-posix/px4-rc.mavlink``: so that many instances do not overlap other ports)."""
    return PX4_API_BASE + min(instance, 9)


def _own_command_links(exe: str, workdir: str) -> str:
    """PX4's startup script runs its modules as ``px4-<module>``, links to ``px4`` beside it.

    A build folder copied without its symlinks has them as small text files that cannot run,
    and a read-only one cannot be repaired in place, so the instance gets its own ``bin/`` of
    links in its working directory; returns the ``px4`` to start (PX4 puts its own folder on
    the script's PATH)."""
    src = os.path.dirname(exe)
    own = os.path.join(workdir, "bin")
    os.mkdir(own)
    os.symlink(os.path.realpath(exe), os.path.join(own, "px4"))
    for name in os.listdir(src):
        if name.startswith("px4-"):
            target = os.path.join(src, name) if name.endswith(".sh") else "px4"
            os.symlink(target, os.path.join(own, name))
    return os.path.join(own, "px4")


def _free_port() -> int:
    s = _udp(0)
    port = s.getsockname()[1]
    s.close()
    return port


def _end(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)


async def _fly(vehicle, verbose: bool) -> dict:
    tap = Tap(vehicle.api_port, vehicle.gcs_port)
    say = (lambda s: print(f"  [{vehicle.label}] {s}", file=sys.stderr, flush=True)) if verbose else (lambda s: None)
    try:
        return await asyncio.wait_for(run_sequence(tap, say), 240)
    except Exception as e:
        return {"error": f"{type(e).__name__}: {e}"}
    finally:
        tap.close()


# ------------------------------------------------------------------ judging and printing

@dataclass(frozen=True)
class Metric:
    key: str
    name: str
    kind: str            # "time" | "rate" | "length" | "spread" | "exact"
    unit: str = ""


METRICS: tuple[Metric, ...] = (
    Metric("discovery_s", "discovery (add_any_connection -> first_autopilot)", "time", "s"),
    Metric("mode_at_boot", "mode at boot", "exact"),
    Metric("ground_z_m", "local z on the ground (mean over 2 s)", "spread", "m"),
    Metric("ground_z_spread_m", "local z on the ground (max - min over 2 s)", "length", "m"),
    Metric("gps_global_origin", "GPS_GLOBAL_ORIGIN on REQUEST_MESSAGE", "exact"),
    Metric("home_z_before_arm_m", "HOME_POSITION z before arming", "spread", "m"),
    Metric("home_z_m", "HOME_POSITION z after arming", "spread", "m"),
    Metric("arm_ack_s", "arm: action.arm() returned", "time", "s"),
    Metric("arm_heartbeat_s", "arm: heartbeat shows armed", "time", "s"),
    Metric("extra_heartbeat_on_arm", "extra heartbeat on arming", "exact"),
    Metric("takeoff_to_alt_s", "takeoff: to 90 % of 2.5 m above home", "time", "s"),
    Metric("takeoff_to_hold_s", "takeoff: to AUTO LOITER", "time", "s"),
    Metric("height_at_hold_m", "takeoff: height above home at AUTO LOITER", "length", "m"),
    Metric("abs_z_at_alt_m", "takeoff: local z when 90 % above home", "spread", "m"),
    Metric("offboard_ack_s", "OFFBOARD: offboard.start() returned", "time", "s"),
    Metric("offboard_heartbeat_s", "OFFBOARD: heartbeat shows it", "time", "s"),
    Metric("extra_heartbeat_on_mode", "extra heartbeat on a mode change", "exact"),
    Metric("beat_gap_on_mode_s", "shortest heartbeat gap at a mode change", "time", "s"),
    Metric("leg_90pct_s", "1 m/s north: time to 0.9 m/s", "time", "s"),
    Metric("leg_speed_mps", "1 m/s north: mean speed, 2nd half of 3 s", "length", "m/s"),
    Metric("leg_drift_m", "1 m/s north: max sideways drift", "length", "m"),
    Metric("leg_dz_m", "1 m/s north: max height change (vz = 0)", "length", "m"),
    Metric("failsafe_s", "setpoints stop: time to leave OFFBOARD", "time", "s"),
    Metric("failsafe_mode", "setpoints stop: mode after", "exact"),
    Metric("land_to_on_ground_s", "LAND: to landed state ON_GROUND", "time", "s"),
    Metric("land_to_disarmed_s", "LAND: to disarmed", "time", "s"),
    Metric("mode_after_disarm", "mode 2.5 s after the disarm", "exact"),
    Metric("api_msgs_per_s", "API link: messages/s", "rate", "/s"),
    Metric("api_bytes_per_s", "API link: bytes/s", "rate", "B/s"),
    Metric("acks_on_gcs_link", "command ACKs copied to the GCS link", "exact"),
)


def _values(runs: list[dict], key: str) -> list:
    return [r[key] for r in runs if key in r]


def _fmt_one(v, unit: str) -> str:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return str(v)
    if math.isinf(v):
        return "never"
    return f"{v:.2f}" if unit != "B/s" and unit != "/s" else f"{v:.0f}"


def describe(values: list, unit: str) -> str:
    """A value or a range 'lo..hi' over runs; texts: the distinct ones."""
    if not values:
        return "-"
    nums = [v for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)]
    if len(nums) == len(values):
        lo, hi = min(nums), max(nums)
        text = _fmt_one(lo, unit) if _fmt_one(lo, unit) == _fmt_one(hi, unit) else \
            f"{_fmt_one(lo, unit)}..{_fmt_one(hi, unit)}"
        return f"{text} {unit}".strip()
    distinct = list(dict.fromkeys(str(v) for v in values))
    if len(distinct) > 2:
        return f"{distinct[0]} (and {len(distinct) - 1} other answers)"
    return " / ".join(distinct)


def judge(metric: Metric, stub: list, px4: list) -> bool:
    """Whether the stub's values are close enough to PX4's to change nothing for a client."""
    if not stub or not px4:
        return False
    if metric.kind == "exact":
        return set(map(str, stub)) == set(map(str, px4))
    try:
        a_lo, a_hi = min(stub), max(stub)
        b_lo, b_hi = min(px4), max(px4)
    except TypeError:
        return set(map(str, stub)) == set(map(str, px4))
    if any(isinstance(v, str) for v in (a_lo, a_hi, b_lo, b_hi)):
        return False
    if metric.kind == "spread":
        # a noisy value: the same if both vary over runs, or neither does
        return ((a_hi - a_lo) > NOISE_FLOOR_M) == ((b_hi - b_lo) > NOISE_FLOOR_M)
    if metric.kind == "length":
        # the same level, and the same spread over runs (a noise the stub lacks is a difference)
        return (abs(statistics.fmean(stub) - statistics.fmean(px4)) <= LENGTH_TOL_M
                and abs((a_hi - a_lo) - (b_hi - b_lo)) <= 2 * LENGTH_TOL_M)
    if metric.kind == "time":
        if math.isinf(a_hi) or math.isinf(b_hi):
            return math.isinf(a_hi) == math.isinf(b_hi)
        # means within a quarter (at least 0.3 s) of each other: a lucky run of PX4's must not
        # make a stub that is always faster look the same
        a, b = statistics.fmean(stub), statistics.fmean(px4)
        return abs(a - b) <= max(0.3, 0.25 * max(a, b))
    if metric.kind == "rate":
        return 1 / 1.5 <= statistics.fmean(stub) / max(statistics.fmean(px4), 1e-9) <= 1.5
    return True


def format_lines(columns: list[tuple[str, list[dict]]]) -> list[str]:
    """The conformance check's style: 'same'/'DIFF' name (label value, ...); last column is PX4."""
    (px4_label, px4_runs) = columns[-1]
    out = []
    differ = 0
    for m in METRICS:
        b = _values(px4_runs, m.key)
        for label, runs in columns[:-1]:
            a = _values(runs, m.key)
            ok = judge(m, a, b)
            differ += not ok
            out.append(f"{'same' if ok else 'DIFF'} {m.name}  ({label}: {describe(a, m.unit)}; "
                       f"{px4_label}: {describe(b, m.unit)})")
    for label, runs in columns:
        for r in runs:
            if "error" in r:
                out.append(f"FAIL {label}: {r['error']}")
    out.append(f"{len(METRICS) * (len(columns) - 1) - differ} same, {differ} different")
    return out


def format_table(columns: list[tuple[str, list[dict]]]) -> list[str]:
    """A Markdown table: one row per fact, one column per vehicle kind (PX4 last)."""
    head = ["fact"] + [f"{label} ({sum('error' not in r for r in runs)} of {len(runs)} runs flown through)"
                       for label, runs in columns] + ["same as PX4?"]
    out = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    b_runs = columns[-1][1]
    for m in METRICS:
        cells = [describe(_values(r, m.key), m.unit) for _, r in columns]
        verdicts = ["yes" if judge(m, _values(r, m.key), _values(b_runs, m.key)) else "**no**"
                    for _, r in columns[:-1]]
        out.append("| " + " | ".join([m.name, *cells, " / ".join(verdicts)]) + " |")
    out.append("")
    out.append("API link, by message (messages/s, bytes/s; mean over the runs):")
    out.append("")
    names = sorted({k for _, rs in columns for r in rs for k in r.get("api_by_message", {})})
    out.append("| message | " + " | ".join(label for label, _ in columns) + " |")
    out.append("|" + " --- |" * (len(columns) + 1))
    for name in names:
        cells = []
        for _, rs in columns:
            vals = [r["api_by_message"][name] for r in rs if name in r.get("api_by_message", {})]
            cells.append(f"{statistics.fmean(v[0] for v in vals):.1f} / {statistics.fmean(v[1] for v in vals):.0f}"
                         if vals else "-")
        out.append(f"| {name} | " + " | ".join(cells) + " |")
    return out


# ------------------------------------------------------------------ entry

async def _one_round(px4_dir: str, instance: int, stub_variants: list[list[str]], verbose: bool) -> list[dict]:
    vehicles: list = []      # every one started is closed, whatever fails (PX4 last)
    try:
        for args in stub_variants:
            vehicles.append(Stub(args))
        vehicles.append(Px4(px4_dir, instance))
        return list(await asyncio.gather(*(_fly(v, verbose) for v in vehicles)))
    finally:
        for v in vehicles:
            v.close()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="px4-vs-stub", description=__doc__.split("\n\n")[0])
    p.add_argument("--px4", metavar="DIR", default=os.environ.get("COMPANION_PX4_DIR"),
                   help="PX4 SITL build folder with bin/px4 and etc/ (default: $COMPANION_PX4_DIR)")
    p.add_argument("--instance", type=int, default=0, help="PX4 instance number N (sysid N+1; its API link sends to 14540+N, 14549 for N > 9)")
    p.add_argument("--runs", type=int, default=1, help="fly this many rounds and report ranges (default 1)")
    p.add_argument("--stub-args", action="append", default=[], metavar="ARGS",
                   help="one more stub column flown with these sitl options, e.g. --stub-args=--px4-like "
                        "(repeatable; the first column is always the stub's defaults)")
    p.add_argument("--table", action="store_true", help="also print a Markdown table (sitl/README.md's)")
    p.add_argument("--json", metavar="FILE", help="write every run's facts to FILE")
    p.add_argument("--load", metavar="FILE", action="append", default=[],
                   help="fly nothing: print the differences (and --table) of runs saved with --json "
                        "(repeatable: the runs of equal columns are pooled)")
    p.add_argument("--verbose", action="store_true", help="say each step on stderr")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.load:
        return _print(_pooled(args.load), args)
    if not args.px4:
        print("px4-vs-stub: no PX4 folder: give --px4 DIR or set COMPANION_PX4_DIR", file=sys.stderr)
        return 2
    px4_paths(args.px4)
    variants = [[]] + [shlex.split(s) for s in args.stub_args]
    results: list[list[dict]] = [[] for _ in range(len(variants) + 1)]
    for k in range(args.runs):
        print(f"round {k + 1} of {args.runs}", file=sys.stderr, flush=True)
        for col, facts in zip(results, asyncio.run(_one_round(args.px4, args.instance, variants, args.verbose))):
            col.append(facts)
    labels = ["stub" + (f" {' '.join(v)}" if v else "") for v in variants] + ["PX4"]
    columns = list(zip(labels, results))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({label: runs for label, runs in columns}, fh, indent=1, default=_jsonable)
    return _print(columns, args)


def _jsonable(v):
    return list(v) if isinstance(v, tuple) else str(v)


def _pooled(files: list[str]) -> list[tuple[str, list[dict]]]:
    """The runs of several --json files, column by column (PX4 last)."""
    pooled: dict[str, list[dict]] = {}
    for name in files:
        with open(name) as fh:
            for label, runs in json.load(fh).items():
                pooled.setdefault(label, []).extend(
                    {k: (math.inf if v == "inf" else v) for k, v in r.items()} for r in runs)
    if "PX4" not in pooled:
        raise SystemExit(f"px4-vs-stub: no PX4 column in {files}")
    px4 = pooled.pop("PX4")
    return [*pooled.items(), ("PX4", px4)]


def _print(columns: list[tuple[str, list[dict]]], args) -> int:
    for line in format_lines(columns):
        print(line)
    if args.table:
        print()
        for line in format_table(columns):
            print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
