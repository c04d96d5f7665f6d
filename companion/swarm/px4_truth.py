"""Where PX4 SITL vehicles really are: SIH's ground truth, for judging collisions.

The agents publish what their autopilot estimates, and on SIH's GPS-grade estimation that is
off from where the simulated vehicle is by tenths of a metre: two vehicles whose estimates
keep apart can touch. SIH knows the truth, and PX4 streams it as HIL_STATE_QUATERNION
(the GROUND_TRUTH stream) once asked with MAV_CMD_SET_MESSAGE_INTERVAL. It is read on each
instance's GCS link (the API link belongs to the agent), by a launcher that makes itself
that link's partner with a GCS heartbeat, the way QGroundControl does.

The truth judges; it never reaches an agent: the agents fly on their estimates, as real drones
do.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np

from companion.geo import GeoOrigin

HIL_STATE_QUATERNION = 115            # MAVLink message id of the GROUND_TRUTH stream
TRUTH_INTERVAL_US = 100_000           # asked for at 10 Hz: enough to find the closest approach
HEARTBEAT_PERIOD_S = 0.5              # as a GCS: PX4 keeps streaming to a live partner
REQUEST_PERIOD_S = 2.0                # asked again until it streams (a lost request, a busy start)
GCS_SYSTEM_ID = 250


@dataclass
class TruthTrack:
    """One vehicle's true horizontal positions: times [s, time.monotonic()] and world (x, y) [m]."""

    times: list[float] = field(default_factory=list)
    xy: list[tuple[float, float]] = field(default_factory=list)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(self.times, dtype=float), np.asarray(self.xy, dtype=float).reshape(-1, 2)


class Px4Truth:
    """Reads the ground truth of PX4 instances on a thread each, until :meth:`close`."""

    def __init__(self, origin: GeoOrigin) -> None:
        self.origin = origin
        self.tracks: dict[int, TruthTrack] = {}   # by agent index
        self.errors: dict[int, str] = {}
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()

    def follow(self, index: int, gcs_port: int, system_id: int) -> None:
        """Start reading the instance whose GCS link listens on ``gcs_port`` (127.0.0.1)."""
        self.tracks[index] = TruthTrack()
        th = threading.Thread(target=self._read, args=(index, gcs_port, system_id),
                              name=f"px4-truth-{index}", daemon=True)
        self._threads.append(th)
        th.start()

    def _read(self, index: int, gcs_port: int, system_id: int) -> None:
        from pymavlink import mavutil

        try:
            link = mavutil.mavlink_connection(f"udpout:127.0.0.1:{gcs_port}", source_system=GCS_SYSTEM_ID)
        except Exception as e:  # never end the flight over a judge's link
            self.errors[index] = repr(e)
            return
        track = self.tracks[index]
        last_hb = last_request = 0.0
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if now - last_hb > HEARTBEAT_PERIOD_S:
                    link.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                                            mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                    last_hb = now
                if now - last_request > REQUEST_PERIOD_S and (not track.times or now - track.times[-1] > 1.0):
                    link.mav.command_long_send(system_id, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                               0, HIL_STATE_QUATERNION, TRUTH_INTERVAL_US, 0, 0, 0, 0, 0)
                    last_request = now
                msg = link.recv_match(type="HIL_STATE_QUATERNION", blocking=True, timeout=0.2)
                if msg is None or msg.get_srcSystem() != system_id:
                    continue
                x, y = self.origin.global_to_world(msg.lat * 1e-7, msg.lon * 1e-7)
                with self._lock:
                    track.times.append(time.monotonic())
                    track.xy.append((x, y))
        except Exception as e:
            self.errors[index] = repr(e)
        finally:
            link.close()

    def close(self) -> None:
        self._stop.set()
        for th in self._threads:
            th.join(timeout=2.0)

    def positions_at(self, times: np.ndarray, indices: list[int]) -> np.ndarray:
        """(T, K, 2) true positions of the agents ``indices`` at ``times`` [s, monotonic],
        interpolated; NaN outside each vehicle's truth record."""
        out = np.full((len(times), len(indices), 2), np.nan)
        with self._lock:
            arrays = {i: self.tracks[i].arrays() for i in indices if i in self.tracks}
        for k, i in enumerate(indices):
            if i not in arrays:
                continue
            t, xy = arrays[i]
            if len(t) < 2:
                continue
            inside = (times >= t[0]) & (times <= t[-1])
            for axis in range(2):
                out[inside, k, axis] = np.interp(times[inside], t, xy[:, axis])
        return out


def truth_judgement(positions: np.ndarray, obstacles: np.ndarray, obstacle_radii: np.ndarray,
                    agent_radius: float, times: np.ndarray | None = None) -> dict[str, float | bool | None]:
    """Closest approaches in true positions (T, K, 2) [m]: between any two vehicles, and to
    any obstacle point; a collision is an agent closer than two agent radii to another, or
    than obstacle radius + agent radius to an obstacle (the simulator's rules). ``times``
    (T,) [s]: when the closest pair was closest is reported too."""
    p = np.asarray(positions, dtype=float)
    result: dict[str, float | bool | None] = {
        "min_agent_separation_m": None, "min_agent_separation_t_s": None, "agent_collision": False,
        "min_obstacle_distance_m": None, "collision": False}
    if p.shape[1] >= 2:
        d = np.linalg.norm(p[:, :, None, :] - p[:, None, :, :], axis=-1)
        iu = np.triu_indices(p.shape[1], 1)
        pairs = d[:, iu[0], iu[1]]
        if np.isfinite(pairs).any():
            k = int(np.nanargmin(np.where(np.isfinite(pairs), pairs, np.inf).min(axis=1)))
            sep = float(np.nanmin(pairs))
            result["min_agent_separation_m"] = sep
            if times is not None:
                result["min_agent_separation_t_s"] = float(np.asarray(times)[k])
            result["agent_collision"] = bool(sep < 2.0 * agent_radius)
    obs = np.asarray(obstacles, dtype=float).reshape(-1, 2)
    if len(obs) and p.shape[1]:
        d = np.linalg.norm(p[:, :, None, :] - obs[None, None], axis=-1)   # (T, K, M)
        if np.isfinite(d).any():
            result["min_obstacle_distance_m"] = float(np.nanmin(d))
            with np.errstate(invalid="ignore"):
                closest = np.nanmin(d, axis=(0, 1))
            result["collision"] = bool(np.any(closest < np.asarray(obstacle_radii) + agent_radius))
    return result
