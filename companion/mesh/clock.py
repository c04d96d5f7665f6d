"""A peer's clock offset, learnt from the messages it sends us.

The agents' clocks are not synchronised (each stamps with its own ``time.monotonic()``, which
starts at an arbitrary point per machine), so a neighbour's "sampled at" is meaningless here
until it is mapped onto our clock. Every state carries the sender's send time ``t_send``; we
note our receive time ``t_rx``. For each message

    t_rx - t_send = offset + transit        (offset = our clock - its clock, transit >= 0)

so the smallest difference seen over a window is ``offset + min transit``. We use that as the
offset: a remote time T is ``T + offset_hat`` on our clock, and an age measured that way is
short of the true age by the window's smallest transit only.

Assumptions, stated because the ages depend on them:

- the fastest message of the window crossed the network in a time that is small next to the
  ages that matter (loopback and a lab LAN: well under a control period); a link whose every
  message is slow makes ages look younger by that floor, never older;
- the two clocks run at the same rate over the window (crystal drift is parts per million; the
  window is short so that drift does not build up, and a window-min forgets an old fast sample);
- the sender's send time is taken just before the message goes out, after anything slow.

Only one direction is used (no round trip), so nothing needs to be sent back: a state a peer
publishes anyway is all it takes.
"""

from __future__ import annotations

import math
from collections import deque

DEFAULT_WINDOW_S = 10.0


class ClockOffset:
    """Sliding-window minimum of (local receive time - remote send time).

    ``add(t_send_remote, t_rx_local)`` per message, ``offset`` the current estimate [s] (None
    before the first usable message); ``to_local(t_remote)`` maps a remote time onto our clock.
    The window is a monotonic deque, so ``add`` is amortised O(1) and memory is bounded by the
    number of messages in one window.
    """

    def __init__(self, window_s: float = DEFAULT_WINDOW_S) -> None:
        if not window_s > 0:
            raise ValueError("window_s must be positive [s]")
        self.window_s = float(window_s)
        self._q: deque[tuple[float, float]] = deque()   # (t_rx_local, delta), deltas increasing
        self.samples = 0

    def add(self, t_send_remote: float, t_rx_local: float) -> None:
        if not (math.isfinite(t_send_remote) and math.isfinite(t_rx_local)):
            return
        delta = t_rx_local - t_send_remote
        q = self._q
        while q and q[-1][1] >= delta:      # an older, larger difference can never be the minimum again
            q.pop()
        q.append((t_rx_local, delta))
        horizon = t_rx_local - self.window_s
        while len(q) > 1 and q[0][0] < horizon:
            q.popleft()
        self.samples += 1

    @property
    def offset(self) -> float | None:
        """Our clock minus the peer's, plus the window's smallest transit [s]."""
        return self._q[0][1] if self._q else None

    def to_local(self, t_remote: float) -> float | None:
        off = self.offset
        return None if off is None else t_remote + off

    def reset(self) -> None:
        self._q.clear()
        self.samples = 0
