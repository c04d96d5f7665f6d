"""Pose sources of the agent: where "my position" comes from.

- :class:`AutopilotPose`: the autopilot's own LOCAL_POSITION_NED (virtual drones on the SITL
  stub, or a drone that localises itself). World frame via companion.frames in the flight edge.
- :class:`MocapPose`: this drone's OptiTrack rigid body (NatNet, through
  companion.mocap.client.NatNetClient), Motive axes mapped to the world by configuration; each
  tracked frame is forwarded to PX4 as a vision estimate when configured, and the rigid bodies
  named in ``sensing.obstacles_from_mocap`` become sensed obstacles while fresh.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time

import numpy as np

from companion.app.ports import PoseSample

log = logging.getLogger("companion.pose")

MOCAP_OBSTACLE_ID_BASE = 1000  # obstacle ids of mocap bodies: 1000 + index in the config list
VISION_PERIOD_S = 0.02         # forward at most 50 Hz to EKF2 (Motive streams 120-240 Hz)
MAX_MOTIVE_LATENCY_S = 1.0     # a latency field beyond this is a server clock glitch, not a latency


def mocap_capture_time(received_at: float, motive_latency_s: float | None) -> float:
    """When the cameras saw the frame, on our clock [s]: our receive time minus Motive's own
    camera mid-exposure -> transmit latency. The network leg is not in it (on the lab's wired LAN
    it is small next to Motive's processing); an unknown or absurd latency gives the receive time."""
    if motive_latency_s is None or not (0.0 <= motive_latency_s <= MAX_MOTIVE_LATENCY_S):
        return received_at
    return received_at - motive_latency_s


class AutopilotPose:
    """Position from the flight edge's telemetry (``flight.telemetry``, world [m]).

    Capture time: MAVSDK hands the position over without LOCAL_POSITION_NED's time_boot_ms, so
    the capture time is the receive time on MAVSDK's callback thread (the first moment this
    process sees it); on a loopback or serial link to the autopilot that is within the link's
    transit of the estimate.
    """

    def __init__(self, flight) -> None:
        self._flight = flight

    def open(self) -> None:
        pass

    def close(self) -> None:
        pass

    def listen(self, callback) -> None:
        """``callback()`` after each new position, from MAVSDK's thread (see PoseSource)."""
        self._flight.on_position = callback

    def latest(self) -> PoseSample | None:
        tel = self._flight.telemetry
        sample = getattr(tel, "position_sample", None)
        if sample is not None:
            p, v, t_rx = sample
            return PoseSample(np.asarray(p, dtype=float).copy(), t_rx, t_capture=t_rx,
                              velocity=None if v is None else np.asarray(v, dtype=float).copy())
        if tel.position is None or tel.position_t is None:
            return None
        return PoseSample(np.asarray(tel.position, dtype=float).copy(), tel.position_t, t_capture=tel.position_t)

    def obstacles(self) -> list[tuple[int, np.ndarray]]:
        return []


class MocapPose:
    """This drone's pose from OptiTrack NatNet: an adapter over companion.mocap.client.NatNetClient.

    The client (multicast or unicast with keep-alive, names from model definitions, finite and
    non-zero-quaternion checks, packets from anyone but ``server_address`` dropped and counted in
    :attr:`stats`) runs in its own asyncio loop on a daemon thread, so ``open()``/``close()`` stay
    synchronous like every PoseSource, and receive times and vision forwarding do not wait behind
    the agent's control loop (as the MAVSDK plugin call is thread-safe: companion.flight.mavsdk_link).

    - :meth:`latest`: the last frame in which this drone's body was ``tracking_valid`` (an occluded
      body's pose ages, so the stale-pose failsafe acts), ``t_rx`` its receive time [s, monotonic],
      ``t_capture`` the receive time minus Motive's own latency (:func:`mocap_capture_time`).
    - :meth:`listen`: the agent's wake-up, called on the NatNet thread for each tracked frame.
    - :meth:`obstacles`: (1000 + index in ``sensing.obstacles_from_mocap``, (2,) world [m]) for each
      named body tracked within the last ``failsafe.pose_stale_hold_s``: the age after which the
      agent no longer trusts its own pose is the age after which it no longer trusts an obstacle's.
    - with ``forward_to_autopilot``, each tracked pose of this drone goes to PX4 as a vision
      estimate, at most every VISION_PERIOD_S.
    """

    def __init__(self, cfg, flight) -> None:
        from companion import frames
        from companion.mocap.client import NatNetClient, NatNetConfig

        self._m = cfg.mocap
        self._flight = flight
        self._obstacle_names = tuple(cfg.obstacles_from_mocap)
        self.obstacle_max_age_s = float(cfg.failsafe.pose_stale_hold_s)
        m = self._m
        self.client = NatNetClient(NatNetConfig(
            server_address=m.server_address, local_address=m.local_address, multicast_group=m.multicast_group,
            command_port=m.command_port, data_port=m.data_port, axes=frames.motive_axes(m.up_axis),
        ), on_frame=self._on_frame)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self.vision_sent = 0
        self.vision_errors = 0
        self._last_vision_t = -float("inf")
        self._listener = None

    @property
    def stats(self):
        """The client's counters (packets, frames, dropped by reason: companion.mocap.client.NatNetStats)."""
        return self.client.stats

    @property
    def frames(self) -> int:
        return self.client.stats.frames

    def open(self) -> None:
        """Start the receiver thread; returns once the sockets are open (OSError naming the address
        if not). The connect / names exchange with Motive goes on in the background."""
        loop = asyncio.new_event_loop()
        thread = threading.Thread(target=loop.run_forever, name="natnet", daemon=True)
        thread.start()
        self._loop, self._thread = loop, thread
        try:
            asyncio.run_coroutine_threadsafe(self.client.start(wait=False), loop).result(10.0)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        loop, thread = self._loop, self._thread
        if loop is None or thread is None:
            return
        self._loop = self._thread = None
        try:
            if thread.is_alive():
                asyncio.run_coroutine_threadsafe(self.client.stop(), loop).result(2.0)
        except Exception as e:  # closing must not hide what made us close
            log.warning("mocap: closing the NatNet client: %r", e)
        finally:
            loop.call_soon_threadsafe(loop.stop)
            thread.join(2.0)
            if not thread.is_alive():
                loop.close()

    def _own_id(self) -> int | None:
        m = self._m
        if m.rigid_body_id is not None:
            return m.rigid_body_id
        return self.client.body_id(m.rigid_body_name) if m.rigid_body_name else None

    def listen(self, callback) -> None:
        """``callback()`` after each tracked frame of this drone, from the NatNet thread."""
        self._listener = callback

    def _on_frame(self, poses, now: float) -> None:
        """In the client's loop, per frame: wake the agent's control step when this drone's body
        is tracked, and forward that pose as a vision estimate."""
        own = self._own_id()
        body = poses.get(own) if own is not None else None
        if body is None or not body.tracking_valid:
            return
        listener = self._listener
        if listener is not None:
            listener()   # first: the control step waits on it, the vision forward does not
        if not self._m.forward_to_autopilot or getattr(self._flight, "_mocap", None) is None:
            return
        if now - self._last_vision_t < VISION_PERIOD_S:
            return
        self._last_vision_t = now
        try:
            self._flight.send_vision(body.position, body.orientation, int(time.time() * 1e6))
            self.vision_sent += 1
        except Exception as e:
            self.vision_errors += 1
            if self.vision_errors in (1, 10, 100, 1000):
                log.warning("mocap: vision estimate to the autopilot failed (%d so far): %r", self.vision_errors, e)

    def latest(self) -> PoseSample | None:
        own = self._own_id()
        body = self.client.latest(own) if own is not None else None   # tracked frames only
        if body is None:
            return None
        return PoseSample(np.array(body.position, dtype=float), body.received_at, body.orientation.as_wxyz(),
                          t_capture=mocap_capture_time(body.received_at, body.motive_latency_s))

    def obstacles(self) -> list[tuple[int, np.ndarray]]:
        now = time.monotonic()
        out = []
        for k, name in enumerate(self._obstacle_names):
            body = self.client.latest(name)
            if body is not None and now - body.received_at <= self.obstacle_max_age_s:
                out.append((MOCAP_OBSTACLE_ID_BASE + k, np.array(body.position[:2], dtype=float)))
        return out
