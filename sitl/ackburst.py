"""Command burst against a running stub: every vehicle gets COMMAND_LONGs at once, and every
COMMAND_ACK that comes back is counted and timed.

A client that reads PX4-rate telemetry from many vehicles in one Python process is itself
slow, so the measuring side must not be the one that loses datagrams: each client socket has
a large receive buffer, only the COMMAND_ACK header is decoded (MAVLink 2 framing, no full
parse of telemetry), and the kernel's per-socket drop counters are read back, so that a loss
in the client's own socket is reported as such and not blamed on the stub.

    python -m sitl.ackburst --base-port B --vehicles 32 --rounds 5
"""

from __future__ import annotations

import argparse
import json
import select
import socket
import struct
import sys
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["BurstResult", "command_burst", "udp_socket_drops"]

M = mavlink2
MAVLINK2_STX = 0xFD
CLIENT_RCVBUF = 8 * 1024 * 1024
CLIENT_SYSID = 245


@dataclass
class BurstResult:
    sent: int = 0
    acked: int = 0
    latencies_s: list[float] = field(default_factory=list)
    client_socket_drops: int = 0      # datagrams the kernel dropped at the measuring sockets
    missing: list[tuple[int, int]] = field(default_factory=list)   # (vehicle, seq) never acked
    gcs_acked: int | None = None      # ACKs of this command seen on the GCS link (if listened to)
    gcs_socket_drops: int | None = None

    def percentile(self, q: float) -> float | None:
        if not self.latencies_s:
            return None
        xs = sorted(self.latencies_s)
        return xs[min(len(xs) - 1, int(round(q / 100.0 * (len(xs) - 1))))]

    def as_dict(self) -> dict:
        p50, p99 = self.percentile(50), self.percentile(99)
        return {"sent": self.sent, "acked": self.acked,
                "latency_p50_ms": None if p50 is None else round(p50 * 1e3, 2),
                "latency_p99_ms": None if p99 is None else round(p99 * 1e3, 2),
                "latency_max_ms": round(max(self.latencies_s) * 1e3, 2) if self.latencies_s else None,
                "client_socket_drops": self.client_socket_drops, "missing": self.missing[:10],
                "gcs_acked": self.gcs_acked, "gcs_socket_drops": self.gcs_socket_drops}


def udp_socket_drops(local_ports: set[int]) -> int:
    """The kernel's receive-drop counters (last column of /proc/net/udp) of the sockets bound
    to these loopback ports; 0 where the file is not there."""
    total = 0
    try:
        with open("/proc/net/udp") as f:
            next(f)
            for line in f:
                cols = line.split()
                port = int(cols[1].split(":")[1], 16)
                if port in local_ports:
                    total += int(cols[-1])
    except OSError:
        return 0
    return total


def _ack_of(data: bytes) -> tuple[int, int, int] | None:
    """(vehicle sysid, command, target_component-free result) of a MAVLink 2 COMMAND_ACK
    datagram, or None for anything else. Payload: command u16, result u8 (wire order)."""
    if len(data) < 13 or data[0] != MAVLINK2_STX:
        return None
    msgid = data[7] | (data[8] << 8) | (data[9] << 16)
    if msgid != M.MAVLINK_MSG_ID_COMMAND_ACK:
        return None
    payload = data[10:10 + data[1]] + bytes(10)   # MAVLink 2 trims trailing zeros
    command, result = struct.unpack_from("<HB", payload)
    return data[5], command, result


def command_burst(base_port: int, vehicles: int, rounds: int = 1, per_round: int = 1,
                  command: int = M.MAV_CMD_REQUEST_MESSAGE, param1: float = M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                  gap_s: float = 0.5, deadline_s: float = 5.0, discover_s: float = 15.0,
                  client_rcvbuf: int = CLIENT_RCVBUF, gcs_port: int = 0) -> BurstResult:
    """Listen on base_port+i (udpin, as a client of vehicle i), wait for every vehicle's first
    datagram, then send ``per_round`` COMMAND_LONGs to every vehicle back to back, ``rounds``
    times ``gap_s`` apart, and count the COMMAND_ACKs of that command within ``deadline_s``
    of each send (``client_rcvbuf`` 0: the system's default receive buffer). With
    ``gcs_port``, one more socket (system default buffer, as a ground station's) listens
    there and counts the same ACKs, which every vehicle copies to its GCS link. Commands are told apart by their confirmation field (0, 1, ...): the ACK
    does not echo it, so they are matched in order per vehicle."""
    socks = []
    for i in range(vehicles):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if client_rcvbuf:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, client_rcvbuf)
        s.bind(("127.0.0.1", base_port + i))
        s.setblocking(False)
        socks.append(s)
    fd_index = {s.fileno(): i for i, s in enumerate(socks)}
    gcs = None
    if gcs_port:
        gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        gcs.bind(("127.0.0.1", gcs_port))
        gcs.setblocking(False)
    peer: list[tuple[str, int] | None] = [None] * vehicles
    ports = {base_port + i for i in range(vehicles)}
    drops0 = udp_socket_drops(ports)
    poller = select.poll()
    if gcs is not None:
        poller.register(gcs, select.POLLIN)
    gcs_counting = [False]
    for s in socks:
        poller.register(s, select.POLLIN)
    mav = M.MAVLink(None, srcSystem=CLIENT_SYSID, srcComponent=190)
    pending: list[list[float]] = [[] for _ in range(vehicles)]   # send times awaiting an ACK
    res = BurstResult()

    def drain(until: float) -> None:
        while True:
            wait = until - time.monotonic()
            if wait <= 0:
                return
            for fd, _ in poller.poll(wait * 1e3):
                if gcs is not None and fd == gcs.fileno():
                    while True:
                        try:
                            data = gcs.recv(4096)
                        except BlockingIOError:
                            break
                        ack = _ack_of(data)
                        if ack and ack[1] == command and gcs_counting[0]:
                            res.gcs_acked = (res.gcs_acked or 0) + 1
                    continue
                i = fd_index[fd]
                s = socks[i]
                while True:
                    try:
                        data, addr = s.recvfrom(4096)
                    except BlockingIOError:
                        break
                    t = time.monotonic()
                    peer[i] = peer[i] or addr
                    ack = _ack_of(data)
                    if ack and ack[0] == i + 1 and ack[1] == command and pending[i]:
                        sent_at = pending[i].pop(0)
                        if t - sent_at <= deadline_s:
                            res.acked += 1
                            res.latencies_s.append(t - sent_at)
            if all(p is not None for p in peer) and stop_when_acked[0] and not any(pending):
                return

    try:
        stop_when_acked = [False]
        end = time.monotonic() + discover_s
        while time.monotonic() < end and not all(p is not None for p in peer):
            drain(min(end, time.monotonic() + 0.1))
        if not all(p is not None for p in peer):
            raise RuntimeError(f"vehicles never heard from: {[i for i, p in enumerate(peer) if p is None]}")
        gcs_counting[0] = True
        gcs_drops0 = udp_socket_drops({gcs_port}) if gcs is not None else 0
        for r in range(rounds):
            stop_when_acked[0] = r == rounds - 1 and gcs is None
            for k in range(per_round):
                for i in range(vehicles):
                    msg = M.MAVLink_command_long_message(i + 1, 1, command, k, param1, 0, 0, 0, 0, 0, 0)
                    buf = msg.pack(mav)
                    pending[i].append(time.monotonic())
                    socks[i].sendto(buf, peer[i])
                    res.sent += 1
            drain(time.monotonic() + (deadline_s if r == rounds - 1 else gap_s))
        for i, p in enumerate(pending):
            res.missing.extend((i, j) for j in range(len(p)))
        res.client_socket_drops = udp_socket_drops(ports) - drops0
        if gcs is not None:
            res.gcs_acked = res.gcs_acked or 0
            res.gcs_socket_drops = udp_socket_drops({gcs_port}) - gcs_drops0
        return res
    finally:
        for s in socks:
            s.close()
        if gcs is not None:
            gcs.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.ackburst", description=__doc__.split("\n\n")[0])
    p.add_argument("--base-port", type=int, required=True, help="the stub's --base-port")
    p.add_argument("--vehicles", type=int, required=True)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--per-round", type=int, default=1, help="commands per vehicle per round, back to back")
    p.add_argument("--gap-s", type=float, default=0.5)
    p.add_argument("--deadline-s", type=float, default=5.0)
    p.add_argument("--client-rcvbuf", type=int, default=CLIENT_RCVBUF,
                   help="receive buffer of each client socket [bytes] (0: the system's default)")
    p.add_argument("--gcs-port", type=int, default=0, help="also listen on the stub's GCS link port and count ACKs there")
    a = p.parse_args(argv)
    r = command_burst(a.base_port, a.vehicles, a.rounds, a.per_round, gap_s=a.gap_s, deadline_s=a.deadline_s,
                      client_rcvbuf=a.client_rcvbuf, gcs_port=a.gcs_port)
    print(json.dumps(r.as_dict()))
    return 0 if r.acked == r.sent and r.gcs_acked in (None, r.sent) else 1


if __name__ == "__main__":
    sys.exit(main())
