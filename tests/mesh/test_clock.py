"""A peer's clock offset from the states it sends, and the ages it gives (pure, no Zenoh)."""

import random
from types import SimpleNamespace

import pytest

from companion.mesh.clock import ClockOffset
from companion.mesh.messages import StateMessage
from companion.mesh.session import Mesh, MeshConfig, PeerState


def test_offset_is_the_window_minimum_of_receive_minus_send():
    """Our clock runs 1234.5 s ahead of the peer's; transits are 2 ms or more. The estimate is
    offset + the smallest transit, whatever order the transits came in."""
    rng = random.Random(1)
    true_offset, floor = 1234.5, 0.002
    c = ClockOffset(window_s=10.0)
    t_remote = 100.0
    for k in range(200):
        transit = floor + (0.0 if k == 137 else rng.uniform(0.0005, 0.03))
        c.add(t_remote, t_remote + true_offset + transit)
        t_remote += 0.05
    assert c.offset == pytest.approx(true_offset + floor, abs=1e-9)
    # a remote time maps onto our clock by adding it: the sign matters
    assert c.to_local(500.0) == pytest.approx(500.0 + true_offset + floor, abs=1e-9)


def test_an_old_fast_sample_leaves_the_window():
    c = ClockOffset(window_s=1.0)
    c.add(0.0, 10.001)                 # offset 10 + 1 ms
    for k in range(1, 40):             # later: 5 ms transits only
        c.add(0.1 * k, 10.005 + 0.1 * k)
    assert c.offset == pytest.approx(10.005)


def test_nothing_known_before_the_first_message_and_garbage_is_ignored():
    c = ClockOffset()
    assert c.offset is None and c.to_local(1.0) is None
    c.add(float("nan"), 1.0)
    assert c.offset is None


def _state(seq, *, t_sample=None, t_send=None, boot=7):
    return StateMessage(agent_id=2, seq=seq, boot=boot, position=(1.0, 0.0, 1.0), velocity=(0.5, 0.0, 0.0),
                        J=0.0, J_q=0.0, shared_signal=0.0, slot=1, t_sample=t_sample, t_send=t_send)


class _Payload(bytes):
    def to_bytes(self):
        return bytes(self)


def _feed(mesh, msg, at, monkeypatch):
    monkeypatch.setattr("companion.mesh.session.time.monotonic", lambda: at)
    mesh._on_state(SimpleNamespace(key_expr="swarm/t/agent/2/state", payload=_Payload(msg.encode())))


def test_the_session_ages_a_peer_sample_on_our_clock(monkeypatch):
    """The peer's clock is 500 s behind ours; it samples 30 ms before sending; transit is 1 ms
    for the first message and 10 ms for the second. The age of the second sample, 40 ms after
    we got it, is 10 + 30 + 40 - (the 1 ms floor the estimate cannot see) ms."""
    mesh = Mesh(MeshConfig(swarm="t", agent_id=1))
    _feed(mesh, _state(1, t_sample=99.97, t_send=100.0), 600.001, monkeypatch)
    _feed(mesh, _state(2, t_sample=100.97, t_send=101.0), 601.010, monkeypatch)
    p = mesh.latest()[2]
    assert p.clock_offset == pytest.approx(500.001)
    assert p.sampled_at == pytest.approx(100.97 + 500.001)
    assert p.sample_age_s(601.050) == pytest.approx(0.010 + 0.030 + 0.040 - 0.001)
    assert p.age_s(601.050) == pytest.approx(0.040)                  # since receipt, unchanged


def test_a_v1_peer_is_aged_by_receive_time_and_a_restart_forgets_its_clock(monkeypatch):
    mesh = Mesh(MeshConfig(swarm="t", agent_id=1, ttl_s=0.5))
    _feed(mesh, _state(1), 50.0, monkeypatch)                         # no times: v1-like
    assert mesh.latest()[2].sample_age_s(50.2) == pytest.approx(0.2)
    _feed(mesh, _state(2, t_sample=9.0, t_send=9.0), 51.0, monkeypatch)
    assert mesh.latest()[2].clock_offset == pytest.approx(42.0)
    _feed(mesh, _state(1, t_sample=1.0, t_send=1.0, boot=8), 60.0, monkeypatch)   # restarted
    assert mesh.latest()[2].clock_offset == pytest.approx(59.0)      # not min'd with the old boot


def test_a_sample_is_never_younger_than_its_receipt():
    st = _state(1, t_sample=10.0, t_send=10.0)
    p = PeerState(st, received_at=5.0, clock_offset=1.0)              # estimate says 11 > 5
    assert p.sampled_at == 5.0
