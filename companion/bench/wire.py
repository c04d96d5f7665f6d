"""Bytes on the wire between two Zenoh peers, counted by a TCP proxy between them.

Zenoh frames, batches and keeps links alive by itself, so the size of our encoded state
message is not what the mesh costs. To measure what it costs, the subscriber connects to the
publisher through a small loopback TCP proxy that counts the bytes each way: the bytes of a
publishing window, minus those of an equally long idle window (lease keep-alives), divided by
the messages delivered, give the wire bytes per delivered message (TCP payload: Zenoh
framing included, IP/TCP headers not).
"""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass, field

from companion.swarm.ports import PortAllocator


@dataclass
class CountingProxy:
    """Forward one listening loopback port to `upstream_port`, counting bytes each way."""

    upstream_port: int
    port: int = 0
    to_upstream: int = 0  # bytes client -> upstream
    to_client: int = 0  # bytes upstream -> client
    _sock: socket.socket | None = None
    _threads: list[threading.Thread] = field(default_factory=list)
    _conns: list[socket.socket] = field(default_factory=list)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _stop: threading.Event = field(default_factory=threading.Event)

    def start(self) -> "CountingProxy":
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", 0))
        s.listen(8)
        s.settimeout(0.2)
        self._sock, self.port = s, s.getsockname()[1]
        self._spawn(self._accept_loop)
        return self

    def _spawn(self, fn, *args) -> None:
        t = threading.Thread(target=fn, args=args, daemon=True)
        t.start()
        self._threads.append(t)

    def _accept_loop(self) -> None:
        assert self._sock is not None
        while not self._stop.is_set():
            try:
                client, _ = self._sock.accept()
            except (socket.timeout, OSError):
                continue
            upstream = socket.create_connection(("127.0.0.1", self.upstream_port))
            for c in (client, upstream):
                c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._conns += [client, upstream]
            self._spawn(self._pump, client, upstream, "to_upstream")
            self._spawn(self._pump, upstream, client, "to_client")

    def _pump(self, src: socket.socket, dst: socket.socket, counter: str) -> None:
        src.settimeout(0.2)
        while not self._stop.is_set():
            try:
                data = src.recv(65536)
            except socket.timeout:
                continue
            except OSError:
                return
            if not data:
                return
            with self._lock:
                setattr(self, counter, getattr(self, counter) + len(data))
            try:
                dst.sendall(data)
            except OSError:
                return

    def snapshot(self) -> tuple[int, int]:
        with self._lock:
            return self.to_upstream, self.to_client

    def close(self) -> None:
        self._stop.set()
        for c in self._conns:
            try:
                c.close()
            except OSError:
                pass
        if self._sock is not None:
            self._sock.close()
        for t in self._threads:
            t.join(timeout=1.0)


def zenoh_peer_config(listen: list[str], connect: list[str]):
    """Peer mode, loopback endpoints only, no multicast or gossip scouting (team rule)."""
    import json

    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("peer"))
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    return conf


@dataclass(frozen=True)
class WireCost:
    payload_bytes: int
    messages_sent: int
    messages_received: int
    wire_bytes_per_message: float  # publisher -> subscriber, idle traffic subtracted [B]
    idle_bytes_per_s: float  # both directions, keep-alives of one link [B/s]
    reverse_bytes_per_message: float  # subscriber -> publisher while publishing, minus idle [B]
    put_us: tuple[float, ...] = ()  # wall time of each Publisher.put in the publishing window [us]


def measure_wire_cost(payload: bytes, key: str, rate_hz: float, duration_s: float) -> WireCost:
    """Publish `payload` on `key` at `rate_hz` for `duration_s`; count the proxy's bytes."""
    import zenoh

    with PortAllocator() as ports:   # the swarm's allocator: checked free, never reused
        pub_port = ports.one()
    pub = zenoh.open(zenoh_peer_config([f"tcp/127.0.0.1:{pub_port}"], []))
    proxy = CountingProxy(pub_port).start()
    sub_session = zenoh.open(zenoh_peer_config([], [f"tcp/127.0.0.1:{proxy.port}"]))
    received = [0]
    lock = threading.Lock()

    def on_sample(sample) -> None:  # runs on a Zenoh thread: count only
        with lock:
            received[0] += 1

    try:
        subscriber = sub_session.declare_subscriber(key.rsplit("/", 2)[0] + "/*/state", on_sample)
        publisher = pub.declare_publisher(key)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:  # wait until the subscription has propagated
            publisher.put(payload)
            time.sleep(0.05)
            with lock:
                if received[0]:
                    break
        time.sleep(0.3)
        with lock:
            received[0] = 0
        a0 = proxy.snapshot()
        time.sleep(duration_s)  # idle window: only keep-alives
        a1 = proxy.snapshot()
        period = 1.0 / rate_hz
        sent = 0
        put_ns: list[int] = []
        t_next = time.monotonic()
        end = t_next + duration_s
        while True:
            now = time.monotonic()
            if now >= end:
                break
            if now >= t_next:
                p0 = time.perf_counter_ns()
                publisher.put(payload)
                put_ns.append(time.perf_counter_ns() - p0)
                sent += 1
                t_next += period
            time.sleep(max(0.0, min(t_next, end) - time.monotonic()))
        time.sleep(0.3)  # let the last ones through
        a2 = proxy.snapshot()
        with lock:
            got = received[0]
        # the proxy's client is the subscriber: publisher -> subscriber is "to_client"
        idle_p2s, idle_s2p = a1[1] - a0[1], a1[0] - a0[0]
        busy_p2s, busy_s2p = a2[1] - a1[1], a2[0] - a1[0]
        busy_window = duration_s + 0.3
        per_msg = max(0.0, busy_p2s - idle_p2s * busy_window / duration_s) / max(got, 1)
        rev = max(0.0, busy_s2p - idle_s2p * busy_window / duration_s) / max(got, 1)
        idle_rate = (idle_p2s + idle_s2p) / duration_s
        subscriber.undeclare()
        publisher.undeclare()
        return WireCost(len(payload), sent, got, per_msg, idle_rate, rev, tuple(n / 1000.0 for n in put_ns))
    finally:
        sub_session.close()
        pub.close()
        proxy.close()
