"""Fault injection: the control protocol of a running ``sitl`` and a client for it.

The world listens on UDP 127.0.0.1:control_port (printed in its ready line). A request is
one JSON object per datagram, the reply one JSON object back to the sender:

    {"vehicle": 0, "kind": "drop_link", "duration_s": 3.0}
    -> {"ok": true, "vehicle": 0, "kind": "drop_link", "faults": {...that vehicle's faults...}}
    -> {"ok": false, "error": "..."}

``vehicle`` is the 0-based index or ``"all"``. Kinds (:data:`KINDS`):

- ``drop_link``   drop every MAVLink datagram to and from the vehicle (both directions);
- ``delay_link``  delay them by ``delay_s`` seconds (required, > 0) each way;
- ``freeze``      the autopilot hangs: no telemetry, commands ignored, physics frozen
                  (it hovers in place; its mocap body stays where it is);
- ``stop_mocap``  its NatNet rigid body stops: ``mode`` "untracked" (default: still in the
                  frame, tracking-valid bit cleared, as Motive does for a lost body) or
                  "absent" (left out of the frame);
- ``kill``        the vehicle is gone for good: no MAVLink, no mocap body; cannot be restored;
- ``restore``     clear every fault of the vehicle except kill;
- ``status``      no fault: reply with every vehicle's state and faults (``vehicle`` optional).

Every kind but ``kill``, ``restore`` and ``status`` takes an optional ``duration_s``, after
which that fault clears by itself.
"""

from __future__ import annotations

import json
import math
import socket
from dataclasses import asdict, dataclass

__all__ = ["KINDS", "FaultState", "send_fault", "query_status", "FaultError", "parse_request"]

KINDS = ("drop_link", "delay_link", "freeze", "stop_mocap", "kill", "restore", "status")
MOCAP_MODES = ("untracked", "absent")


class FaultError(RuntimeError):
    """The running stub refused a fault request (its reason is the message)."""


@dataclass
class FaultState:
    """One vehicle's active faults."""

    drop_link: bool = False
    delay_s: float = 0.0
    frozen: bool = False
    mocap: str | None = None       # None (streaming) | "untracked" | "absent"
    killed: bool = False

    def as_dict(self) -> dict:
        return asdict(self)


def parse_request(data: bytes) -> dict:
    """Decode and validate one control datagram; raises ValueError with a user-facing reason."""
    try:
        req = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"request is not JSON: {e}") from None
    if not isinstance(req, dict):
        raise ValueError("request must be a JSON object")
    kind = req.get("kind")
    if kind not in KINDS:
        raise ValueError(f"kind {kind!r} unknown; kinds: {', '.join(KINDS)}")
    vehicle = req.get("vehicle", "all" if kind == "status" else None)
    if not (vehicle == "all" or (isinstance(vehicle, int) and not isinstance(vehicle, bool) and vehicle >= 0)):
        raise ValueError(f"vehicle must be a 0-based index or \"all\", got {vehicle!r}")
    req["vehicle"] = vehicle
    if kind == "delay_link":
        d = req.get("delay_s")
        if not isinstance(d, (int, float)) or not math.isfinite(d) or d <= 0:
            raise ValueError(f"delay_link needs delay_s > 0 [s], got {d!r}")
    if kind == "stop_mocap":
        mode = req.setdefault("mode", "untracked")
        if mode not in MOCAP_MODES:
            raise ValueError(f"stop_mocap mode must be one of {MOCAP_MODES}, got {mode!r}")
    if "duration_s" in req and req["duration_s"] is not None:
        d = req["duration_s"]
        if kind in ("kill", "restore", "status"):
            raise ValueError(f"{kind} takes no duration_s")
        if not isinstance(d, (int, float)) or not math.isfinite(d) or d <= 0:
            raise ValueError(f"duration_s must be > 0 [s], got {d!r}")
    return req


def _request(port: int, req: dict, timeout_s: float) -> dict:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(timeout_s)
        s.bind(("127.0.0.1", 0))
        s.sendto(json.dumps(req).encode(), ("127.0.0.1", port))
        try:
            data, _ = s.recvfrom(65535)
        except socket.timeout:
            raise FaultError(f"no reply from the SITL control port 127.0.0.1:{port} within {timeout_s} s "
                             "(is sitl running, and is that its control_port?)") from None
    reply = json.loads(data.decode())
    if not reply.get("ok"):
        raise FaultError(reply.get("error", "refused"))
    return reply


def send_fault(port: int, vehicle: int | str, kind: str, *, timeout_s: float = 2.0, **kw) -> dict:
    """Inject a fault into a running stub; returns its reply. Raises FaultError if refused.

    ``port``: the stub's control_port; ``vehicle``: 0-based index or "all"; ``kind``: one of
    :data:`KINDS`; ``kw``: ``duration_s`` [s], ``delay_s`` [s] (delay_link), ``mode``
    (stop_mocap). Example: ``send_fault(p, 1, "delay_link", delay_s=0.7, duration_s=5)``.
    """
    if kind not in KINDS:
        raise ValueError(f"kind {kind!r} unknown; kinds: {', '.join(KINDS)}")
    return _request(port, {"vehicle": vehicle, "kind": kind, **kw}, timeout_s)


def query_status(port: int, *, timeout_s: float = 2.0) -> dict:
    """Every vehicle's state and faults: ``{"ok": true, "vehicles": [...]}``."""
    return _request(port, {"kind": "status"}, timeout_s)
