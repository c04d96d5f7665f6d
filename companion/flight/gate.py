"""The one door every velocity setpoint goes through, from any thread.

The control loop sends the controller's velocity through :meth:`SetpointGate.command`; the
watchdog thread (companion.app.watchdog) calls :meth:`trip` when the loop stalls. Both take the
same lock, so once the watchdog's zero has gone out, no late setpoint of a stalled loop can
overwrite it: the gate stays shut until the agent calls :meth:`reopen` (it never does after a
stall; it lands). :meth:`close` shuts it for good (we left offboard, or the pilot took over:
a setpoint then would restart MAVSDK's 20 Hz re-send for nothing).

``send(north, east, down)`` [m/s, NED] is the raw autopilot call; it must be safe to call
from any thread (MAVSDK's is: see companion.flight.mavsdk_link).
"""

from __future__ import annotations

import math
import threading
from typing import Callable

SendNed = Callable[[float, float, float], None]

TRIP_LOCK_WAIT_S = 0.05  # how long the watchdog waits for a send in progress before sending anyway


class NonFiniteVelocity(ValueError):
    """A NaN or infinite velocity reached the gate: refused, zero sent instead."""


class SetpointGate:
    def __init__(self, send: SendNed) -> None:
        self._send = send
        self._lock = threading.Lock()
        self._tripped = False
        self._closed = False
        self.sent = 0
        self.refused = 0
        self.trip_reason: str | None = None

    @property
    def tripped(self) -> bool:
        return self._tripped

    @property
    def closed(self) -> bool:
        return self._closed

    def command(self, north: float, east: float, down: float) -> bool:
        """Send a velocity [m/s, NED] unless the gate is tripped or closed. Returns whether sent.

        A non-finite component is never sent: zero goes out instead and NonFiniteVelocity is
        raised, so the caller's failsafe sees an internal error.
        """
        with self._lock:
            if self._tripped or self._closed:
                self.refused += 1
                return False
            if not (math.isfinite(north) and math.isfinite(east) and math.isfinite(down)):
                self._send(0.0, 0.0, 0.0)
                raise NonFiniteVelocity(f"refused non-finite velocity NED ({north}, {east}, {down}); sent zero")
            self._send(float(north), float(east), float(down))
            self.sent += 1
            return True

    def zero(self) -> bool:
        """Zero velocity through the normal path (hold)."""
        return self.command(0.0, 0.0, 0.0)

    def trip(self, reason: str) -> None:
        """From any thread: send zero now and refuse everything after, until reopen().

        If the loop's own send is stuck inside the autopilot call while holding the lock, the
        watchdog must not wait behind it: after a short wait it sends zero anyway (the autopilot
        call is thread-safe) so that it can go on and escalate.
        """
        got = self._lock.acquire(timeout=TRIP_LOCK_WAIT_S)
        try:
            self._tripped = True
            self.trip_reason = reason
            if not self._closed:
                self._send(0.0, 0.0, 0.0)
        finally:
            if got:
                self._lock.release()

    def reopen(self) -> None:
        with self._lock:
            self._tripped = False
            self.trip_reason = None

    def close(self) -> None:
        """No setpoint ever again (offboard is over for this flight).

        Zero goes out first: MAVSDK re-sends the last setpoint at 20 Hz until it has seen
        another mode for 3 s, and PX4's offboard-loss fallback is not latched (setpoints that
        resume re-enter OFFBOARD), so the last setpoint left behind must be a zero.
        """
        with self._lock:
            if not self._closed:
                self._send(0.0, 0.0, 0.0)
            self._closed = True
