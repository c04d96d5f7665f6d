"""The autopilot edge: PX4 through MAVSDK 4.x (``mavsdk.asyncio``), behind a small interface.

Frames: everything that enters or leaves this module is in the world frame (x, y horizontal,
z up, metres); conversion to PX4's NED happens here, through ``companion.frames`` only.

Threading (read from mavsdk 4.1's binding and MAVSDK's C++ source, cpp/src/mavsdk/plugins/
offboard/offboard_impl.cpp): ``mavsdk.asyncio``'s ``OffboardAsync.set_velocity_ned`` is
``loop.run_in_executor(None, lambda: self._plugin.set_velocity_ned(v))``: the blocking ctypes
plugin is *already* called from arbitrary executor threads. ctypes releases the GIL for the call
and ``OffboardImpl::set_velocity_ned`` takes the plugin's ``std::mutex`` to store the setpoint and
(re)arm the 20 Hz ``call_every`` re-send, then queues one message at once. So a second thread
(our watchdog) may call the same plugin object's ``set_velocity_ned`` while the event loop is
blocked: that is how it stops the vehicle. It must be the *same* Offboard object: a second
plugin instance would run its own re-send timer and the two would fight. We therefore keep the
blocking plugin (``OffboardAsync._plugin``) and send every setpoint through one
:class:`~companion.flight.gate.SetpointGate` (a lock), so a late setpoint from a loop that
wakes up after the watchdog fired cannot overwrite the watchdog's zero. The same C++ file
shows the re-send trap of DESIGN.md 5: the timer keeps sending the last setpoint until the
heartbeat shows a mode other than OFFBOARD for 3 s, whatever our loop does.

Setpoints (companion.flight.setpoint): once the altitude target is known (from offboard start
on: home's local down less the flight altitude, following home's estimate as it is refined),
each one is horizontal velocity plus a z position target,
so PX4 holds the altitude rather than following its height estimate's wander at vz = 0. The
watchdog's zero goes through the same composition, so a stop also holds the altitude.

World frame (companion.geo): with a world origin configured, the vehicle's EKF origin
(GPS_GLOBAL_ORIGIN) is read once after connecting, and every local position is shifted by where
that origin sits in the world; no position is handed on before that offset is known.

Altitude above home: PX4 puts home where it armed, and with GPS height home is not at local
z = 0. GLOBAL_POSITION_INT's relative_alt is the height above home, so local down + relative
altitude is home's local down; the takeoff is judged on relative altitude.

The local position is the one telemetry stream taken on MAVSDK's own callback thread (the
blocking plugin's subscribe) rather than through the asyncio wrapper: it is stamped the moment
it reaches Python, stored as one tuple, and ``on_position`` (the agent's wake-up) is called
there, so the control step starts on it without waiting for the event loop to drain a queue.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from companion import frames
from companion import geo
from companion.flight.gate import NonFiniteVelocity, SetpointGate
from companion.flight.setpoint import HOLD_LEAD_M, HomeDown, HorizontalHold, altitude_target_down, compose

log = logging.getLogger("companion.flight")

LAND_ATTEMPTS = 4   # land commands before giving up (each is MAVSDK's own retries, see below)
# How long MAVSDK waits for each command's ACK before it re-sends (it re-sends a few times, then
# reports TIMEOUT). MAVSDK's own default suits an idle bench; on a busy machine or a radio link
# an ACK that takes longer than that is late, not lost, and ground stations wait about this long.
COMMAND_TIMEOUT_S = 1.0
MODE_SHOWN_WITHIN_S = 2.0   # a mode change shows in the heartbeat (1 Hz) within this [s]
ORIGIN_REQUEST_TIMEOUT_S = 2.0   # one GPS_GLOBAL_ORIGIN request; asked again until connect's deadline
TAKEOFF_REACHED = 0.9       # takeoff is reached at this fraction of the altitude above home
# ... or at this fraction once PX4's own takeoff is over (TAKEOFF -> HOLD): PX4 ends it within
# its altitude acceptance radius (NAV_MC_ALT_RAD, 0.8 m by default) and climbs on in HOLD, while
# GPS height noise can keep the relative altitude under the first fraction for a while.
TAKEOFF_OVER_REACHED = 0.7


class FlightError(RuntimeError):
    """A flight step failed (connect, arm, takeoff, offboard, land): the message says which."""


class _DisarmedOnTheGround(Exception):
    """The autopilot disarmed before the takeoff left the ground (worth one more try)."""


@dataclass
class Telemetry:
    """Latest telemetry, each with its local receive time [s, time.monotonic()].

    position / velocity: world frame [m], [m/s] (from LOCAL_POSITION_NED via companion.frames).
    ``position_sample`` is (position, velocity or None, receive time) replaced as one object, so
    a reader on another thread never pairs a new position with an old time.
    """

    position: np.ndarray | None = None
    velocity: np.ndarray | None = None
    position_t: float | None = None
    position_sample: tuple[np.ndarray, np.ndarray | None, float] | None = None
    flight_mode: str | None = None
    armed: bool = False
    armed_known: bool = False           # an armed state has been reported (armed=False is not "unknown")
    landed_state: str | None = None     # ON_GROUND, IN_AIR, TAKING_OFF, LANDING, UNKNOWN
    connected: bool = False
    last_rx_t: float | None = None      # any telemetry message
    down_m: float | None = None         # raw local NED down [m] of the latest position
    local_ne: tuple[float, float] | None = None  # raw local NED (north, east) [m] of the latest position
    down_t: float | None = None
    relative_alt_m: float | None = None  # height above home [m] (GLOBAL_POSITION_INT relative_alt)
    home_down_m: float | None = None    # home's local NED down [m], median of recent pairs
    seen_takeoff_mode: bool = False     # the autopilot reported TAKEOFF since the last takeoff command
    status_texts: list[str] = field(default_factory=list)


def takeoff_reached(t: Telemetry, altitude_m: float) -> bool:
    """In the air and high enough above home (see :meth:`MavsdkFlight.takeoff`)."""
    height = t.relative_alt_m
    if height is None and t.position is not None:
        height = float(t.position[2])      # vision only: local z above the floor
    if t.landed_state != "IN_AIR" or height is None:
        return False
    if height >= TAKEOFF_REACHED * altitude_m:
        return True
    return t.seen_takeoff_mode and t.flight_mode == "HOLD" and height >= TAKEOFF_OVER_REACHED * altitude_m


class MavsdkFlight:
    """One vehicle through MAVSDK. Coroutines must run on the agent's event loop.

    Safety behaviour: :meth:`set_velocity_world` refuses non-finite values (zero is sent instead,
    and :class:`~companion.flight.gate.NonFiniteVelocity` raised); :meth:`watchdog_zero` may be
    called from any thread; nothing here re-enters offboard on its own.
    """

    def __init__(self, url: str, system_id: int, *, rate_hz: float = 20.0,
                 world_origin: geo.LatLon | None = None, hold_lead_m: float = HOLD_LEAD_M) -> None:
        """``world_origin``: the swarm's world origin; the vehicle's EKF origin is located
        against it at connect. None: the local NED *is* the world (a mocap pose source whose
        frame PX4 fuses as vision). ``hold_lead_m``: how far the horizontal track may lead the
        vehicle (companion.flight.setpoint.HorizontalHold; 0: velocity only)."""
        self.url = url
        self.system_id = system_id
        self.rate_hz = rate_hz
        self.telemetry = Telemetry()
        self._mavsdk = None
        self._system = None
        self._action = None
        self._offboard = None
        self._offboard_blocking = None
        self._mocap = None
        self._tasks: list[asyncio.Task] = []
        self.gate = SetpointGate(self._send_ned)
        self.world_origin = world_origin
        self.ekf_origin: geo.LatLon | None = None
        self.world_offset: np.ndarray | None = None if world_origin is not None else np.zeros(3)
        self.altitude_m: float | None = None      # flight altitude above home [m] (set by takeoff)
        self.down_target_m: float | None = None   # the altitude target in local NED down [m]
        self._track = HorizontalHold(hold_lead_m)  # the horizontal track, once in offboard
        self._tracking = False
        self._holding = False   # a failsafe's zero: stop where the brakes leave it, no track
        self._home = HomeDown()
        self._yaw_deg = 0.0       # hold the heading we had when offboard began [deg, NED]
        self._vision_sent = 0
        # Called (from MAVSDK's thread) after each new local position is stored: the pose
        # source hands it to the agent so the control step runs on the pose at once.
        self.on_position = None
        self._pv_handle = None
        self.position_callback_errors = 0

    # ------------------------------------------------------------------ connection, telemetry

    async def connect(self, timeout_s: float) -> None:
        """Open the link and wait for the autopilot with our system id (FlightError on timeout)."""
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.mocap import MocapAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        self._mavsdk = Mavsdk(config)
        _set_command_timeout(self._mavsdk, COMMAND_TIMEOUT_S)
        try:
            await self._mavsdk.add_any_connection(self.url)
        except Exception as e:
            raise FlightError(f"cannot open autopilot connection {self.url}: {e}") from e
        deadline = time.monotonic() + timeout_s
        system = None
        while time.monotonic() < deadline:
            for s in await self._mavsdk.get_systems():
                if await s.has_autopilot() and await s.get_system_id() == self.system_id:
                    system = s
                    break
            if system is not None:
                break
            await asyncio.sleep(0.1)
        if system is None:
            raise FlightError(f"no autopilot with system id {self.system_id} on {self.url} within {timeout_s:.0f} s")
        self._system = system
        self._action = ActionAsync(system)
        self._offboard = OffboardAsync(system)
        # The blocking plugin behind OffboardAsync (see the module docstring): same object, so
        # the loop and the watchdog share one setpoint and one re-send timer.
        self._offboard_blocking = self._offboard._plugin
        self._mocap = MocapAsync(system)
        self._telemetry_plugin = TelemetryAsync(system)
        self.telemetry.connected = await system.is_connected()
        self.telemetry.last_rx_t = time.monotonic()
        self._start_telemetry()
        with contextlib.suppress(Exception):
            await self._telemetry_plugin.set_rate_position_velocity_ned(max(self.rate_hz, 10.0))
        if self.world_origin is not None:
            await self._locate_ekf_origin(deadline)

    async def _locate_ekf_origin(self, deadline: float) -> None:
        """Read the EKF origin (GPS_GLOBAL_ORIGIN, asked for until ``deadline``) and set the
        world offset from it. The EKF has no origin until it has a position: asked again."""
        problem = "no answer"
        while True:
            try:
                o = await asyncio.wait_for(self._telemetry_plugin.get_gps_global_origin(),
                                           ORIGIN_REQUEST_TIMEOUT_S)
                ekf = geo.LatLon(float(o.latitude_deg), float(o.longitude_deg))
                break
            except (Exception, asyncio.TimeoutError) as e:
                problem = repr(e)
            if time.monotonic() > deadline:
                raise FlightError(f"no EKF origin (GPS_GLOBAL_ORIGIN) from the autopilot: {problem}; "
                                  "the world position cannot be told without it")
            await asyncio.sleep(0.5)
        self.ekf_origin = ekf
        self.world_offset = geo.world_offset(self.world_origin, ekf)
        log.info("EKF origin %.7f, %.7f deg: local NED origin at world (%.3f, %.3f) m",
                 ekf.lat_deg, ekf.lon_deg, self.world_offset[0], self.world_offset[1])

    def _start_telemetry(self) -> None:
        t = self._telemetry_plugin
        tel = self.telemetry

        async def follow(gen, apply):
            async for value in gen:
                now = time.monotonic()
                tel.last_rx_t = now
                apply(value, now)

        def on_pv(pv, _user_data):
            # On MAVSDK's callback thread, not the event loop: the receive time is taken the moment
            # the position reaches Python, so a busy loop shows up as pose age instead of hiding
            # in a queue (the asyncio wrapper would stamp it only when the loop got round to it).
            now = time.monotonic()
            try:
                tel.last_rx_t = now
                down = float(pv.position.down_m)
                if math.isfinite(down):
                    tel.down_m, tel.down_t = down, now
                north, east = float(pv.position.north_m), float(pv.position.east_m)
                if math.isfinite(north) and math.isfinite(east):
                    tel.local_ne = (north, east)
                v = frames.ned_velocity_to_world([pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s])
                v_ok = bool(np.all(np.isfinite(v)))
                if v_ok:
                    tel.velocity = v
                offset = self.world_offset
                if offset is None:
                    return              # not in the world frame yet: nothing is handed on
                p = frames.ned_to_world([pv.position.north_m, pv.position.east_m, down]) + offset
                if np.all(np.isfinite(p)):
                    tel.position_sample = (p, v if v_ok else None, now)
                    tel.position, tel.position_t = p, now
                    listener = self.on_position
                    if listener is not None:
                        listener()
            except Exception as e:  # never raise into MAVSDK's thread
                self.position_callback_errors += 1
                if self.position_callback_errors in (1, 10, 100, 1000):
                    log.warning("position telemetry callback failed (%d so far): %r", self.position_callback_errors, e)

        def on_mode(mode, now):
            tel.flight_mode = mode.name
            if mode.name == "TAKEOFF":
                tel.seen_takeoff_mode = True

        def on_armed(armed, now):
            tel.armed = bool(armed)
            tel.armed_known = True

        def on_landed(state, now):
            tel.landed_state = state.name

        def on_global(pos, now):
            rel = float(pos.relative_altitude_m)
            if not math.isfinite(rel):
                return
            tel.relative_alt_m = rel
            if tel.down_t is not None:
                climb = None if tel.velocity is None else float(tel.velocity[2])
                tel.home_down_m = self._home.add(tel.down_m, tel.down_t, rel, now, climb)
                if self.down_target_m is not None and tel.home_down_m is not None and self.altitude_m is not None:
                    # in offboard: the target follows home's estimate, so that the height held
                    # is the height above home PX4 reports
                    self.down_target_m = altitude_target_down(tel.home_down_m, self.altitude_m)

        def on_text(st, now):
            tel.status_texts.append(f"{st.type.name}: {st.text}")
            del tel.status_texts[:-20]

        async def follow_connection():
            # Polled, not subscribed: the change stream says nothing about a state reached before
            # it was subscribed (seen: connected already at connect, never reported True).
            while True:
                tel.connected = bool(await self._system.is_connected())
                await asyncio.sleep(0.2)

        self._pv_handle = t._plugin.subscribe_position_velocity_ned(on_pv)
        self._tasks = [
            asyncio.create_task(follow(t.subscribe_flight_mode(), on_mode), name="tel-mode"),
            asyncio.create_task(follow(t.subscribe_armed(), on_armed), name="tel-armed"),
            asyncio.create_task(follow(t.subscribe_landed_state(), on_landed), name="tel-landed"),
            asyncio.create_task(follow(t.subscribe_status_text(), on_text), name="tel-text"),
            asyncio.create_task(follow(t.subscribe_position(), on_global), name="tel-global"),
            asyncio.create_task(follow_connection(), name="tel-connection"),
        ]

    def telemetry_tasks(self) -> list[asyncio.Task]:
        """The telemetry followers (owned here; the agent watches them for exceptions)."""
        return list(self._tasks)

    async def wait_for_position(self, timeout_s: float) -> np.ndarray:
        """The first local position [m, world]; FlightError if none within timeout_s."""
        deadline = time.monotonic() + timeout_s
        while self.telemetry.position is None:
            if time.monotonic() > deadline:
                raise FlightError(f"no local position from the autopilot within {timeout_s:.0f} s "
                                  "(is the EKF running / the mocap fused?)")
            await asyncio.sleep(0.05)
        return self.telemetry.position.copy()

    async def _wait_until(self, what: str, predicate, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                raise FlightError(f"timed out after {timeout_s:.0f} s waiting for {what} "
                                  f"(mode {self.telemetry.flight_mode}, landed {self.telemetry.landed_state})")
            await asyncio.sleep(0.05)

    # ------------------------------------------------------------------ pre-offboard

    async def arm(self, timeout_s: float = 10.0) -> None:
        try:
            await self._action.arm()
        except Exception as e:
            raise FlightError(f"arming refused: {e} (last autopilot text: {self.telemetry.status_texts[-1:]})") from e
        await self._wait_until("armed", lambda: self.telemetry.armed, timeout_s)

    async def takeoff(self, altitude_m: float, timeout_s: float) -> None:
        """Take off to ``altitude_m`` [m above home] and wait for it.

        Reached: in the air and at :data:`TAKEOFF_REACHED` of the altitude above home, or at
        :data:`TAKEOFF_OVER_REACHED` of it once the autopilot's own takeoff is over (TAKEOFF,
        then HOLD). Local z is not the measure: with GPS height home is not at local z = 0.
        An autopilot without a global position (vision only: no GLOBAL_POSITION_INT) has no
        height above home; there the local frame is the mocap's, floor at z = 0, and local z
        is the measure.

        Setting the altitude is a parameter transfer that a busy link can make slow; PX4 disarms
        a vehicle left armed on the ground for COM_DISARM_PRFLT meanwhile. That is our doing
        (we armed it moments ago), so a vehicle that disarms before it left the ground is armed
        and sent off again, once; a vehicle that disarms while climbing, or a second time, fails
        the takeoff at once rather than at the timeout."""
        self.altitude_m = float(altitude_m)
        try:
            await self._action.set_takeoff_altitude(float(altitude_m))
        except Exception as e:
            raise FlightError(f"takeoff refused: {e}") from e
        for attempt in (1, 2):
            try:
                if not self.telemetry.armed:
                    log.warning("the autopilot disarmed on the ground before the takeoff began "
                                "(preflight auto-disarm): arming again")
                    await self.arm()
                self.telemetry.seen_takeoff_mode = False
                await self._action.takeoff()
            except FlightError:
                raise
            except Exception as e:
                raise FlightError(f"takeoff refused: {e}") from e
            try:
                await self._wait_until(f"altitude {altitude_m:.2f} m above home",
                                       lambda: self._high_enough(altitude_m), timeout_s)
                return
            except _DisarmedOnTheGround:
                if attempt == 2:
                    raise FlightError(f"the autopilot disarmed on the ground twice during takeoff "
                                      f"(last text {self.telemetry.status_texts[-1:]})") from None

    def _high_enough(self, altitude_m: float) -> bool:
        t = self.telemetry
        if takeoff_reached(t, altitude_m):
            return True
        if not t.armed:
            if t.landed_state == "ON_GROUND":
                # the preflight auto-disarm won the race with the takeoff: it never left the ground
                raise _DisarmedOnTheGround()
            raise FlightError(f"the autopilot disarmed during takeoff (mode {t.flight_mode}, "
                              f"landed {t.landed_state}; last text {t.status_texts[-1:]})")
        return False

    # ------------------------------------------------------------------ offboard

    def _send_ned(self, north: float, east: float, down: float) -> None:
        """The gate's raw send: the velocity at the altitude target (both on any thread)."""
        from mavsdk.plugins.offboard import PositionNedYaw, VelocityNedYaw

        track = (self._track.advance(north, east, time.monotonic(), self.telemetry.local_ne)
                 if self._tracking and not self._holding else None)
        sp = compose(north, east, down, self.down_target_m, self._yaw_deg, track)
        velocity = VelocityNedYaw(sp.north_m_s, sp.east_m_s, sp.down_m_s, sp.yaw_deg)
        position = sp.position_ned
        if position is None:
            self._offboard_blocking.set_velocity_ned(velocity)
        else:
            self._offboard_blocking.set_position_velocity_ned(PositionNedYaw(*position, sp.yaw_deg), velocity)

    def _altitude_target(self) -> float | None:
        """Local NED down of the flight altitude above home. Without a height above home
        (vision only), the local frame is the mocap's with the floor at z = 0, as the takeoff
        judged it: the altitude in local z."""
        t = self.telemetry
        if self.altitude_m is None:
            return None
        if t.home_down_m is not None:
            return altitude_target_down(t.home_down_m, self.altitude_m)
        log.info("no height above home from the autopilot (no GLOBAL_POSITION_INT): altitude target "
                 "%.2f m in local z", self.altitude_m)
        return altitude_target_down(0.0, self.altitude_m)

    async def start_offboard(self, timeout_s: float = 3.0) -> None:
        """Stream a zero setpoint, ask for OFFBOARD, and wait until the heartbeat shows it.

        PX4 acknowledges the mode change even when it ignores it, so only the reported mode
        counts (DESIGN.md 6).
        """
        with contextlib.suppress(Exception):  # keep the current heading (no yaw spin at start)
            yaw = float((await self._telemetry_plugin.attitude_euler()).yaw_deg)
            if math.isfinite(yaw):
                self._yaw_deg = yaw
        self.down_target_m = self._altitude_target()
        if self.down_target_m is not None:
            log.info("altitude target: local down %.2f m (home at local down %s m)", self.down_target_m,
                     "?" if self.telemetry.home_down_m is None else f"{self.telemetry.home_down_m:.2f}")
        self._track.reset()
        self._tracking = True  # from the first (zero) setpoint on: the track starts where it hovers
        self.gate.zero()
        try:
            await self._offboard.start()
        except Exception as e:
            raise FlightError(f"offboard start refused: {e}") from e
        await self._wait_until("OFFBOARD mode", lambda: self.telemetry.flight_mode == "OFFBOARD", timeout_s)

    def set_velocity_world(self, v_world) -> bool:
        """Command a horizontal velocity (vx, vy) [m/s, world] at the altitude target; returns
        whether sent."""
        try:
            ned = frames.world_velocity_to_ned(v_world)  # raises on non-finite
        except ValueError as e:
            self.gate.zero()  # the last setpoint must not keep streaming
            raise NonFiniteVelocity(f"refused velocity {v_world!r}: {e}; sent zero") from e
        self._holding = False
        return self.gate.command(float(ned[0]), float(ned[1]), float(ned[2]))

    def hold_velocity(self) -> bool:
        """Zero velocity in offboard (our 'hold': we keep control and can resume). Velocity
        only: the vehicle stops where its brakes leave it instead of being pulled back to the
        track, and the track starts again from there when the law resumes."""
        self._hold_here()
        return self.gate.zero()

    def watchdog_zero(self, reason: str) -> None:
        """From any thread: zero velocity now and refuse the loop's setpoints afterwards
        (velocity only, as :meth:`hold_velocity`)."""
        self._hold_here()
        self.gate.trip(reason)

    def _hold_here(self) -> None:
        self._holding = True
        self._track.reset()

    def watchdog_land(self, reason: str) -> None:
        """From any thread (the event loop may be stuck): shut the gate and ask PX4 to LAND.

        Uses the blocking Action plugin behind ActionAsync, as its own wrapper does from
        executor threads; blocks this thread until PX4 acknowledges.
        """
        self.gate.trip(reason)
        self.gate.close()
        self._action._plugin.land()

    def stop_commanding(self) -> None:
        """Never send another setpoint this flight (pilot took over, link lost, we left offboard)."""
        self.gate.close()

    # ------------------------------------------------------------------ leaving

    async def hold_mode(self) -> None:
        """PX4 Hold (loiter) mode: leaves offboard; the autopilot holds position by itself."""
        self.gate.close()
        try:
            await self._action.hold()
        except Exception as e:
            raise FlightError(f"hold refused: {e}") from e

    async def land(self, timeout_s: float) -> None:
        """PX4 LAND at the current position and wait for touchdown (on ground or disarmed)."""
        self.gate.close()
        # MAVSDK gives up on an unacknowledged command after a few retries (~2 s); a busy link
        # must not leave the vehicle in the air: ask again, while the last (zero) setpoint streams.
        def landing() -> bool:
            t = self.telemetry
            return t.flight_mode == "LAND" or not t.armed or t.landed_state == "ON_GROUND"

        for attempt in range(1, LAND_ATTEMPTS + 1):
            try:
                await self._action.land()
                break
            except Exception as e:
                # A late ACK is not a refusal: the heartbeat shows whether PX4 took the mode.
                with contextlib.suppress(FlightError):
                    await self._wait_until("LAND mode", landing, MODE_SHOWN_WITHIN_S)
                if landing():
                    log.info("land: no acknowledgement (%s), but the autopilot is landing", e)
                    break
                if attempt == LAND_ATTEMPTS:
                    raise FlightError(f"land refused {LAND_ATTEMPTS} times: {e}") from e
                log.warning("land not acknowledged (%s): asking again (%d/%d)", e, attempt + 1, LAND_ATTEMPTS)
        await self._wait_until("touchdown", lambda: self.telemetry.landed_state == "ON_GROUND" or not self.telemetry.armed,
                               timeout_s)

    async def disarm(self, timeout_s: float = 5.0) -> None:
        if not self.telemetry.armed:
            return
        with contextlib.suppress(Exception):  # PX4 often disarms by itself after landing
            await self._action.disarm()
        await self._wait_until("disarmed", lambda: not self.telemetry.armed, timeout_s)

    # ------------------------------------------------------------------ mocap forwarding

    def send_vision(self, position_world, q_world: frames.Quaternion, time_usec: int) -> None:
        """Forward a mocap pose to PX4 as VISION_POSITION_ESTIMATE (MAV_FRAME_LOCAL_FRD).

        The covariance is "unknown": one NaN first (MAVSDK rejects an empty one).
        """
        from mavsdk.plugins.mocap import AngleBody, Covariance, PositionBody, VisionPositionEstimate

        frd = frames.pose_to_vision_frd(position_world, q_world)  # raises on NaN
        estimate = VisionPositionEstimate(
            time_usec=int(time_usec),
            position_body=PositionBody(*frd.position),
            angle_body=AngleBody(frd.roll, frd.pitch, frd.yaw),
            pose_covariance=Covariance([math.nan]),
            reset_counter=0,
        )
        self._mocap._plugin.set_vision_position_estimate(estimate)
        self._vision_sent += 1

    async def close(self) -> None:
        handle, self._pv_handle = self._pv_handle, None
        if handle is not None:
            with contextlib.suppress(Exception):
                self._telemetry_plugin._plugin.unsubscribe_position_velocity_ned(handle)
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(BaseException):
                await task
        self._tasks = []
        if self._mavsdk is not None:
            with contextlib.suppress(Exception):
                self._mavsdk.destroy()
            self._mavsdk = None


def _set_command_timeout(mavsdk, timeout_s: float) -> None:
    """MAVSDK's per-command ACK timeout (C++ ``Mavsdk::set_timeout_s``). The Python binding does
    not wrap it, so it is called through the binding's own library handle; a binding without
    it keeps MAVSDK's default (logged once)."""
    import ctypes

    try:
        inner = mavsdk._mavsdk
        fn = inner._lib.mavsdk_set_timeout_s
        fn.argtypes = [ctypes.c_void_p, ctypes.c_double]
        fn.restype = None
        fn(inner._handle, float(timeout_s))
    except Exception as e:  # pragma: no cover - depends on the binding's version
        log.info("MAVSDK command timeout left at its default (%r)", e)
