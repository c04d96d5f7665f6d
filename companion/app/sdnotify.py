"""systemd's notify protocol (sd_notify(3)), in a few lines and no dependency.

systemd passes ``NOTIFY_SOCKET`` (a path, or ``@name`` for a Linux abstract socket); the
service sends datagrams of ``KEY=VALUE`` lines: ``READY=1`` when up, ``WATCHDOG=1`` as a
keep-alive (only the healthy control loop sends it, so a stuck loop gets the process killed
and restarted after ``WatchdogSec``), ``STOPPING=1`` on the way down, ``STATUS=...`` for
``systemctl status``. Without ``NOTIFY_SOCKET`` (not under systemd) every call is a no-op.
"""

from __future__ import annotations

import os
import socket


class SystemdNotifier:
    """Sends notify messages; never raises (a missing systemd must not ground a drone)."""

    def __init__(self, address: str | None = None) -> None:
        address = os.environ.get("NOTIFY_SOCKET") if address is None else address
        self._address: str | bytes | None = None
        self._sock: socket.socket | None = None
        self.errors = 0
        if address:
            # "@name" is the abstract namespace: a leading NUL byte on the wire.
            self._address = b"\0" + address[1:].encode() if address.startswith("@") else address
            try:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)
            except OSError:
                self._sock = None

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    @staticmethod
    def watchdog_interval_s() -> float | None:
        """Half of systemd's WATCHDOG_USEC (the recommended keep-alive period), if it is ours."""
        usec = os.environ.get("WATCHDOG_USEC")
        pid = os.environ.get("WATCHDOG_PID")
        if not usec or (pid and pid != str(os.getpid())):
            return None
        try:
            return int(usec) / 2e6
        except ValueError:
            return None

    def notify(self, **fields: str | int) -> bool:
        """notify(READY=1, STATUS="flying") -> sends "READY=1\\nSTATUS=flying"."""
        if self._sock is None or self._address is None:
            return False
        text = "\n".join(f"{k}={v}" for k, v in fields.items())
        try:
            self._sock.sendto(text.encode(), self._address)
            return True
        except OSError:
            self.errors += 1
            return False

    def ready(self, status: str | None = None) -> bool:
        return self.notify(READY=1, **({"STATUS": status} if status else {}))

    def watchdog(self) -> bool:
        return self.notify(WATCHDOG=1)

    def stopping(self, status: str | None = None) -> bool:
        return self.notify(STOPPING=1, **({"STATUS": status} if status else {}))

    def status(self, text: str) -> bool:
        return self.notify(STATUS=text.replace("\n", " "))

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
