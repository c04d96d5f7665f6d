"""Real Zenoh sessions on loopback in one process: states, TTL, seq, liveliness, commands,
observer mode, and hostile messages dropped while good ones keep flowing."""

import asyncio
import json
import statistics
import time

import pytest
import zenoh

from companion.mesh import Mesh, MeshConfig, StateMessage, new_boot_id, state_key
from companion.mesh import messages as m
from companion.mesh.hostile import hostile_commands, hostile_states
from meshtest_util import free_ports, wait_for

SWARM = "t"


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def agent(agent_id: int, listen: int, connect=(), **kw) -> Mesh:
    cfg = MeshConfig(SWARM, agent_id, listen=(endpoint(listen),), connect=tuple(endpoint(p) for p in connect),
                     lease_s=kw.pop("lease_s", 1.0), **kw)
    return Mesh(cfg).open()


def state(agent_id: int, seq: int, boot: int = 1, x: float = 0.0) -> StateMessage:
    return StateMessage(agent_id, seq, boot, (x, 1.0, 1.0), (0.0, 0.0, 0.0), 0.5, 0.4, 0.4, slot=agent_id % 8,
                        phase="flying", loop_hz=20.0, neighbours=1)


@pytest.fixture
def pair():
    pa, pb = free_ports(2)
    a = agent(1, pa)
    b = agent(2, pb, connect=[pa])
    try:
        assert wait_for(lambda: a.alive() >= {1, 2} and b.alive() >= {1, 2}), "sessions never saw each other"
        yield a, b, (pa, pb)
    finally:
        b.close()
        a.close()


def publish_until_seen(pub: Mesh, sub: Mesh, make, timeout=3.0):
    """Publish until the subscriber has one (routes take a few ms to form after connect)."""
    seq = 0
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        seq += 1
        pub.publish_state(make(seq))
        if wait_for(lambda: pub.config.agent_id in sub.latest(), timeout=0.05):
            return seq
    raise AssertionError("state never arrived")


def test_states_flow_and_neighbours_are_fresh(pair):
    a, b, _ = pair
    seq = publish_until_seen(b, a, lambda s: state(2, s, x=0.5))
    (peer,) = a.neighbours()
    assert peer.agent_id == 2 and peer.state.seq == seq and peer.state.position == (0.5, 1.0, 1.0)
    assert peer.age_s() < 0.5
    # our own state never shows up as a neighbour, and is not counted as a drop
    publish_until_seen(a, b, lambda s: state(1, s))
    assert [p.agent_id for p in a.neighbours()] == [2]
    assert sum(a.stats.dropped.values()) == 0 and a.stats.received == a.stats.accepted


def test_a_twin_with_our_id_is_dropped(pair):
    a, b, (pa, _) = pair
    (pt,) = free_ports(1)
    twin = Mesh(MeshConfig(SWARM, 1, listen=(endpoint(pt),), connect=(endpoint(pa), endpoint(pair[2][1])))).open()
    try:
        publish_until_seen(twin, b, lambda s: state(1, s))
        assert wait_for(lambda: a.stats.dropped[m.DUPLICATE_ID] >= 1)
        assert 1 not in a.latest()
    finally:
        twin.close()


def test_ttl_drops_stale_peer(pair):
    a, b, _ = pair
    publish_until_seen(b, a, lambda s: state(2, s))
    assert [p.agent_id for p in a.neighbours()] == [2]
    later = time.monotonic() + a.config.ttl_s + 0.01
    assert a.neighbours(now=later) == []
    assert 2 in a.latest()  # the observer view keeps it


def test_old_seq_rejected_restart_accepted(pair):
    a, b, _ = pair
    seq = publish_until_seen(b, a, lambda s: state(2, s + 100, boot=7))
    top = seq + 100
    b.publish_state(state(2, top - 50, boot=7))  # reordered / replayed
    b.publish_state(state(2, top, boot=7))       # duplicate
    assert wait_for(lambda: a.stats.dropped[m.STALE_SEQ] >= 2)
    assert a.latest()[2].state.seq == top
    dropped = a.stats.dropped[m.STALE_SEQ]
    b.publish_state(state(2, 1, boot=6))         # another boot while boot 7 is live: a replay
    assert wait_for(lambda: a.stats.dropped[m.STALE_SEQ] == dropped + 1)
    assert a.latest()[2].state.boot == 7
    time.sleep(a.config.ttl_s + 0.05)            # boot 7 goes quiet (a crash) ...
    b.publish_state(state(2, 1, boot=8))         # ... and the agent restarts: new boot, seq from 1
    assert wait_for(lambda: a.latest()[2].state.boot == 8)
    assert a.latest()[2].state.seq == 1


def test_publish_refuses_other_ids_and_nan(pair):
    a, _, _ = pair
    with pytest.raises(ValueError, match="agent 5"):
        a.publish_state(state(5, 1))
    with pytest.raises(ValueError):
        a.publish_state(StateMessage(1, 1, 1, (float("nan"), 0, 0), (0, 0, 0), 0, 0, 0, 0))


def test_commands_once_per_id_and_addressing(pair):
    a, b, _ = pair
    cmd = b.send_command("start", repeats=3)
    assert wait_for(lambda: a.stats.commands_received >= 3)
    got = a.poll_commands()
    assert [c.command_id for c in got] == [cmd.command_id] and got[0].kind == "start"
    assert a.stats.commands_dropped[m.DUPLICATE_COMMAND] == 2
    b.send_command("land", target=2)  # to agent 2 only: agent 1 ignores it
    assert wait_for(lambda: a.stats.commands_dropped[m.NOT_FOR_ME] == 1)
    assert a.poll_commands() == []
    # the sender's own session receives it too, and it is for agent 2
    assert wait_for(lambda: any(c.kind == "land" for c in b.poll_commands()))


def test_next_command_wakes_the_loop():
    pa, pb = free_ports(2)

    async def main():
        async with Mesh(MeshConfig(SWARM, 1, listen=(endpoint(pa),))) as a:
            b = Mesh(MeshConfig(SWARM, 2, listen=(endpoint(pb),), connect=(endpoint(pa),))).open()
            try:
                await asyncio.sleep(0)
                deadline = time.monotonic() + 3
                while 2 not in a.alive() and time.monotonic() < deadline:
                    await asyncio.sleep(0.01)
                cmd = b.send_command("stop", repeats=3)
                got = await asyncio.wait_for(a.next_command(), 3.0)
                assert got.command_id == cmd.command_id
                assert a.poll_commands() == []  # consumed by next_command
            finally:
                b.close()

    asyncio.run(main())


def test_liveliness_goes_when_a_peer_closes(pair):
    a, b, _ = pair
    b.close()
    assert wait_for(lambda: 2 not in a.alive(), timeout=3.0)


def test_observer_sees_everyone_publishes_nothing():
    pa, pb, po = free_ports(3)
    a = agent(1, pa)
    b = agent(2, pb, connect=[pa])
    obs = Mesh(MeshConfig(SWARM, None, listen=(endpoint(po),), connect=(endpoint(pa), endpoint(pb)), observer=True)).open()
    try:
        assert wait_for(lambda: obs.alive() == {1, 2})
        publish_until_seen(a, obs, lambda s: state(1, s))
        publish_until_seen(b, obs, lambda s: state(2, s))
        assert sorted(obs.latest()) == [1, 2]
        assert a.alive() == {1, 2}  # the observer has no liveliness token
        with pytest.raises(RuntimeError):
            obs.publish_state(state(1, 99))
        obs.send_command("land")
        assert wait_for(lambda: [c.kind for c in a.poll_commands()] == ["land"])
    finally:
        obs.close()
        b.close()
        a.close()


def test_hostile_messages_counted_and_dropped_while_good_ones_flow():
    """A raw Zenoh session (no validation of its own) injects every kind of bad state
    on the swarm's keys while agent 2 keeps publishing good ones to agent 1."""
    pa, pb, ph = free_ports(3)
    a = agent(1, pa)
    b = agent(2, pb, connect=[pa])
    hc = MeshConfig(SWARM, None, listen=(endpoint(ph),), connect=(endpoint(pa),), observer=True).zenoh_config()
    hostile = zenoh.open(hc)
    try:
        assert wait_for(lambda: 2 in a.alive())
        publish_until_seen(b, a, lambda s: state(2, s))
        # wait until the hostile session's routes to agent 1 exist (a valid probe from id 4 arrives)
        probe = 0
        while 4 not in a.latest() and probe < 300:
            probe += 1
            hostile.put(state_key(SWARM, 4), state(4, probe).encode())
            wait_for(lambda: 4 in a.latest(), timeout=0.01)
        assert 4 in a.latest()
        base = dict(a.stats.dropped)
        assert base == {}
        injections = hostile_states(SWARM, impostor_id=3, victim_id=2)
        expected = {}
        seq = 1000
        for key, payload, reason in injections:
            expected[reason] = expected.get(reason, 0) + 1
            hostile.put(key, payload)
            seq += 1
            b.publish_state(state(2, seq, x=seq / 1000.0))  # good ones interleaved
        assert wait_for(lambda: sum(a.stats.dropped.values()) >= len(injections) and a.latest()[2].state.seq == seq), (
            sorted(a.stats.dropped.items()), a.latest()[2].state.seq, seq)
        assert dict(a.stats.dropped) == expected
        assert a.latest()[2].state.seq == seq  # the good stream went on
        assert 3 not in a.latest()             # nothing from the hostile peer got in
        # a correct message from a third id is accepted: validation, not an allow-list
        hostile.put(state_key(SWARM, 3), state(3, 1).encode())
        assert wait_for(lambda: 3 in a.latest())
        # hostile commands: counted by reason, never delivered
        cmds = hostile_commands(SWARM)
        for key, payload, _ in cmds:
            hostile.put(key, payload)
        assert wait_for(lambda: sum(a.stats.commands_dropped.values()) >= len(cmds))
        want = {}
        for _, _, reason in cmds:
            want[reason] = want.get(reason, 0) + 1
        assert dict(a.stats.commands_dropped) == want
        assert a.poll_commands() == []
        assert a.stats.received == a.stats.accepted + sum(a.stats.dropped.values())
    finally:
        hostile.close()
        b.close()
        a.close()


def test_publish_to_receive_latency_loopback(pair):
    """Measured, reported: publish_state -> stored in the peer's table, same process."""
    a, b, _ = pair
    publish_until_seen(b, a, lambda s: state(2, s))
    base = a.latest()[2].state.seq
    lat = []
    for i in range(1, 201):
        t0 = time.monotonic()
        b.publish_state(state(2, base + i))
        assert wait_for(lambda: a.latest()[2].state.seq == base + i, timeout=1.0, step=0.0)
        lat.append(a.latest()[2].received_at - t0)
    lat.sort()
    p50, p99 = lat[len(lat) // 2], lat[int(len(lat) * 0.99)]
    print(f"mesh loopback publish->receive: p50 {p50 * 1e6:.0f} us, p99 {p99 * 1e6:.0f} us, "
          f"mean {statistics.mean(lat) * 1e6:.0f} us over {len(lat)}")
    assert p50 < 0.02


@pytest.mark.parametrize("gossip", [False, True], ids=["no-gossip", "gossip"])
def test_routing_chain_needs_full_mesh_or_gossip(gossip):
    """A - B - C (A and C connect only to B): Zenoh peers do not forward for each other, so
    without gossip C never hears A; with gossip scouting C learns A's endpoint and connects."""
    pa, pb, pc = free_ports(3)
    b = agent(2, pb, gossip_scouting=gossip)
    a = agent(1, pa, connect=[pb], gossip_scouting=gossip)
    c = agent(3, pc, connect=[pb], gossip_scouting=gossip)
    try:
        assert wait_for(lambda: 2 in c.alive() and 2 in a.alive())
        seq = 0
        deadline = time.monotonic() + (3.0 if gossip else 1.0)
        while time.monotonic() < deadline and 1 not in c.latest():
            seq += 1
            a.publish_state(state(1, seq))
            time.sleep(0.02)
        assert 1 in b.latest()
        assert (1 in c.latest()) is gossip
    finally:
        for m_ in (c, a, b):
            m_.close()
