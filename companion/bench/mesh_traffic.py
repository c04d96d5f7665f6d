"""Benchmark 5 (mesh part): size and cost of a state message, and total mesh traffic.

- Size: `StateMessage.encode()` of realistic in-flight states (full-precision doubles, one
  obstacle in the table), bytes; encode and decode time per message.
- Wire cost: one real Zenoh publisher and subscriber (peer mode, loopback TCP, no scouting),
  the subscriber connected through a counting proxy (`companion.bench.wire`): TCP payload bytes
  per delivered message at the control rate, Zenoh framing included, idle keep-alives removed.
- Traffic for N agents at the control rate: all-to-all (every agent receives every other's
  state, N (N - 1) deliveries per tick) against a range-limited graph (deliveries only to
  agents within `RANGE_M`, formation spacing as test 1's), from the measured wire bytes.
"""

from __future__ import annotations

import time

import numpy as np

from companion.bench.results import BenchmarkResult

RATE_HZ = 20.0  # the agent's default control rate (drone config `rate_hz`), one state per tick
RANGE_M = 1.2  # range-limited graph: neighbours within 1.2 m (4 neighbours in a ring of spacing ~0.52 m)
SWARM_SIZES = (6, 12, 24, 32)
KEY = "swarm/bench/agent/3/state"


def sample_states(n: int, seed: int = 5):
    """Realistic in-flight states: positions in a 8 x 8 m room, full-precision doubles."""
    from companion.mesh.messages import StateMessage

    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        p = rng.uniform(-4.0, 4.0, 3)
        p[2] = rng.uniform(0.8, 1.5)
        v = rng.uniform(-1.5, 1.5, 3)
        J = -float(np.sum((p[:2] - [6.0, 0.0]) ** 2))
        Jq = J + float(rng.uniform(-0.5, 0.0))
        out.append(StateMessage(agent_id=3, seq=1000 + k, boot=int(rng.integers(1, 2**31)),
                                position=tuple(map(float, p)), velocity=tuple(map(float, v)),
                                J=J, J_q=Jq, shared_signal=J, slot=2, avoiding=bool(k % 2),
                                phase="flying", flight="offboard", modes=((0, 1),) if k % 2 else (),
                                loop_hz=20.0, neighbours=5))
    return out


def ring_neighbour_counts(n: int, range_m: float) -> np.ndarray:
    """Neighbours of each agent in a circle formation of test-1 spacing, within range_m."""
    from companion.control import formation_offsets

    radius = max(0.5, 0.5 * n / 6.0)
    pos = np.asarray(formation_offsets("circle", n, radius), dtype=float)
    d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
    return ((d <= range_m) & ~np.eye(n, dtype=bool)).sum(axis=1)


def run(ctx) -> BenchmarkResult:
    from companion.mesh.messages import decode_state

    result = BenchmarkResult("mesh_traffic")
    states = sample_states(50 if ctx.quick else 500)
    sizes = []
    enc_us, dec_us = [], []
    for s in states:
        t0 = time.perf_counter_ns()
        data = s.encode()
        t1 = time.perf_counter_ns()
        decode_state(data, s.agent_id)
        t2 = time.perf_counter_ns()
        sizes.append(len(data))
        enc_us.append((t1 - t0) / 1000.0)
        dec_us.append((t2 - t1) / 1000.0)
    result.add("mesh.state_message_bytes", "B", sizes, "encoded StateMessage (JSON v1), in flight")
    result.add("mesh.encode_us", "us", enc_us, "StateMessage.encode (includes its own validation)")
    result.add("mesh.decode_us", "us", dec_us, "decode_state with all checks")
    result.info += [("state message size (JSON v1)", "mesh.state_message_bytes", "median,max"),
                    ("state message encode / decode", ["mesh.encode_us", "mesh.decode_us"], "median")]

    from companion.bench.wire import measure_wire_cost

    payload = states[int(np.argsort(sizes)[len(sizes) // 2])].encode()  # a median-size message
    duration = 1.0 if ctx.quick else 3.0
    repeats = 1 if ctx.quick else 3
    wire, idle, delivered, put_us = [], [], [], []
    for _ in range(repeats):
        cost = measure_wire_cost(payload, KEY, RATE_HZ, duration)
        if cost.messages_received == 0:
            raise RuntimeError("Zenoh subscriber received nothing through the proxy")
        wire.append(cost.wire_bytes_per_message)
        idle.append(cost.idle_bytes_per_s)
        delivered.append(cost.messages_received / max(cost.messages_sent, 1))
        put_us.extend(cost.put_us)
    result.add("mesh.wire_bytes_per_delivery", "B", wire,
               f"TCP payload per delivered state, Zenoh framing included ({len(payload)} B message)")
    result.add("mesh.idle_link_bytes_per_s", "B/s", idle, "keep-alives of one idle peer link, both ways")
    result.add("mesh.delivered_fraction", "ratio", delivered)
    result.add("mesh.state_rate_hz", "msg/s", [RATE_HZ], "one state per control tick per agent")
    if put_us:
        result.add("mesh.put_us", "us", put_us, "wall time of one zenoh Publisher.put (one remote subscriber), "
                   "in the caller's thread: the agent calls it inside its control tick")
        result.info.append(("zenoh Publisher.put, one subscriber (blocks the caller)", "mesh.put_us", "median,p99"))
    per_delivery = float(np.median(wire))
    result.info += [("state on the wire (Zenoh over TCP, per delivery)", "mesh.wire_bytes_per_delivery", "median"),
                    ("state message rate per agent", "mesh.state_rate_hz", "median")]
    all_keys, range_keys = [], []
    for n in SWARM_SIZES:
        k_all = n * (n - 1)
        k_range = int(ring_neighbour_counts(n, RANGE_M).sum())
        a = result.add(f"mesh.traffic.all_to_all.agents{n}", "kB/s", [k_all * RATE_HZ * w / 1000.0 for w in wire],
                       f"{n} agents, {k_all} deliveries per tick")
        r = result.add(f"mesh.traffic.range{RANGE_M:g}m.agents{n}", "kB/s",
                       [k_range * RATE_HZ * w / 1000.0 for w in wire],
                       f"{n} agents, {k_range} deliveries per tick (range {RANGE_M} m)")
        all_keys.append(a.key)
        range_keys.append(r.key)
    sizes_text = "/".join(map(str, SWARM_SIZES))
    result.info += [(f"mesh traffic, all-to-all, {sizes_text} agents", all_keys, "median"),
                    (f"mesh traffic, range-limited {RANGE_M:g} m, {sizes_text} agents", range_keys, "median")]
    result.facts = {"rate_hz": RATE_HZ, "range_m": RANGE_M, "payload_bytes": len(payload),
                    "wire_window_s": duration, "repeats": repeats, "per_delivery_B": per_delivery}
    result.notes.append(
        "Traffic = deliveries per tick x rate x measured wire bytes per delivery (TCP payload; "
        "IP/TCP headers and Zenoh keep-alives excluded). A range-limited graph saves wire traffic "
        "only if each agent subscribes to (or is routed) its neighbours' keys alone; with one "
        "subscription to swarm/<name>/agent/*/state every state reaches every peer and the "
        "range only filters in the controller.")
    return result
