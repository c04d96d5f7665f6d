"""Free loopback ports for one virtual swarm, each handed out once.

Every endpoint of a swarm (one MAVLink UDP port per vehicle, a Zenoh TCP listen port per
agent and one for the launcher's observer, the virtual OptiTrack's NatNet ports, the SITL
fault-control port) needs its own port: binding one UDP port twice "succeeds" on Linux and
only the last socket gets the packets (DESIGN.md section 6), so a collision would not fail
loudly, it would silently cross-wire two drones.

The allocator therefore:
- picks ports BELOW the kernel's ephemeral range, so that outgoing connections (Zenoh's TCP
  connects, UDP senders bound to port 0) can never be given one of our listen ports by the
  kernel before the owner binds it;
- checks each port free for both TCP and UDP on 127.0.0.1 by binding it, and keeps those
  sockets open (a reservation) until `release()`, so that two allocations in one process,
  and concurrent test runs on the same machine, do not pick the same port;
- hands out contiguous blocks where the contract needs them (SITL vehicle i sends to
  `base_port + i`).
"""

from __future__ import annotations

import random
import socket
from dataclasses import dataclass, field

LOOPBACK = "127.0.0.1"

# Used when /proc does not tell us the ephemeral range (not Linux).
_DEFAULT_EPHEMERAL_LOW = 32768
_LOWEST_PORT = 20000  # stay clear of well-known and registered service ports below this


def ephemeral_port_range() -> tuple[int, int]:
    """The kernel's range for automatically assigned local ports (inclusive)."""
    try:
        with open("/proc/sys/net/ipv4/ip_local_port_range", encoding="ascii") as f:
            lo, hi = (int(v) for v in f.read().split())
        return lo, hi
    except (OSError, ValueError):
        return _DEFAULT_EPHEMERAL_LOW, 60999


def _reserve(port: int) -> list[socket.socket] | None:
    """Bind `port` on loopback for TCP and UDP; the open sockets are the reservation."""
    held: list[socket.socket] = []
    try:
        for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
            s = socket.socket(socket.AF_INET, kind)
            held.append(s)
            # No SO_REUSEADDR: we want to fail if anybody else holds the port in any state.
            s.bind((LOOPBACK, port))
        return held
    except OSError:
        for s in held:
            s.close()
        return None


@dataclass
class PortAllocator:
    """Hands out unique free loopback ports; `release()` before starting the processes.

    Ports are drawn at random from [low, high) so that two allocators (two test runs at
    once) rarely even try the same port; the bind check settles the rest.
    """

    low: int = _LOWEST_PORT
    high: int | None = None  # exclusive; default: start of the ephemeral range
    seed: int | None = None
    _held: dict[int, list[socket.socket]] = field(default_factory=dict, repr=False)
    _rng: random.Random = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.high is None:
            self.high = min(ephemeral_port_range()[0], 65536)
        if not (1024 <= self.low < self.high <= 65536):
            raise ValueError(f"port range [{self.low}, {self.high}) is not usable")
        self._rng = random.Random(self.seed)

    @property
    def allocated(self) -> set[int]:
        return set(self._held)

    def block(self, count: int, attempts: int = 500) -> list[int]:
        """`count` consecutive free ports (count >= 1), reserved until `release()`."""
        if count < 1:
            raise ValueError("count must be at least 1")
        assert self.high is not None
        if self.high - self.low < count:
            attempts = 0  # the range cannot hold the block at all
        for _ in range(attempts):
            start = self._rng.randrange(self.low, self.high - count + 1)
            ports = list(range(start, start + count))
            if any(p in self._held for p in ports):
                continue
            taken: dict[int, list[socket.socket]] = {}
            for p in ports:
                held = _reserve(p)
                if held is None:
                    break
                taken[p] = held
            if len(taken) == count:
                self._held.update(taken)
                return ports
            for socks in taken.values():
                for s in socks:
                    s.close()
        raise RuntimeError(
            f"no block of {count} free loopback ports found in [{self.low}, {self.high}) "
            f"after {attempts} attempts"
        )

    def one(self) -> int:
        """One free port, reserved until `release()`."""
        return self.block(1)[0]

    def many(self, count: int) -> list[int]:
        """`count` free ports, not necessarily consecutive."""
        return [self.one() for _ in range(count)]

    def release(self) -> None:
        """Close the reservations so the processes we start can bind the ports."""
        for socks in self._held.values():
            for s in socks:
                s.close()
        # Keep the numbers so that later calls never hand the same port out again.
        self._held = {p: [] for p in self._held}

    def __enter__(self) -> "PortAllocator":
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


@dataclass(frozen=True)
class SwarmPorts:
    """Every port one virtual swarm uses, all on 127.0.0.1.

    mavlink: UDP port per vehicle, consecutive (SITL vehicle i sends to mavlink[0] + i);
    zenoh: TCP listen port per agent; observer: the launcher's own Zenoh listen port;
    natnet_command / natnet_data: the virtual OptiTrack's UDP ports; sitl_control: UDP port
    of the SITL fault-injection / control socket.
    """

    mavlink: tuple[int, ...]
    zenoh: tuple[int, ...]
    observer: int
    natnet_command: int
    natnet_data: int
    sitl_control: int

    @property
    def mavlink_base(self) -> int:
        return self.mavlink[0]

    def all(self) -> list[int]:
        return [
            *self.mavlink,
            *self.zenoh,
            self.observer,
            self.natnet_command,
            self.natnet_data,
            self.sitl_control,
        ]

    def zenoh_endpoint(self, agent_index: int) -> str:
        return f"tcp/{LOOPBACK}:{self.zenoh[agent_index]}"

    @property
    def observer_endpoint(self) -> str:
        return f"tcp/{LOOPBACK}:{self.observer}"


def allocate_swarm_ports(agents: int, allocator: PortAllocator | None = None) -> SwarmPorts:
    """Allocate and release every port a swarm of `agents` needs; all distinct."""
    if agents < 1:
        raise ValueError("a swarm needs at least one agent")
    alloc = allocator or PortAllocator()
    try:
        ports = SwarmPorts(
            mavlink=tuple(alloc.block(agents)),
            zenoh=tuple(alloc.many(agents)),
            observer=alloc.one(),
            natnet_command=alloc.one(),
            natnet_data=alloc.one(),
            sitl_control=alloc.one(),
        )
    finally:
        alloc.release()
    return ports
