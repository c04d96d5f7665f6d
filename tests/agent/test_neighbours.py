"""Neighbours as the law sees them: predicted to the tick within a bound, too-old ones left out
and counted (in the tick's view, the status line and the flight record)."""

import logging
from collections import Counter

import numpy as np
import pytest

from companion.app.neighbours import (
    NOT_MEMBER,
    STALE,
    fresh_and_predicted,
    predict_position,
)
from companion.app.ports import Peer


def test_prediction_carries_the_position_along_the_velocity_for_its_age():
    p, h = predict_position(np.array([1.0, 2.0]), np.array([0.5, -1.0]), 0.1)
    assert h == pytest.approx(0.1)
    assert p == pytest.approx([1.05, 1.9])


def test_prediction_is_capped_at_the_horizon():
    p, h = predict_position(np.array([0.0, 0.0]), np.array([1.0, 0.0]), 30.0, max_horizon_s=0.5)
    assert h == 0.5 and p == pytest.approx([0.5, 0.0])
    p, h = predict_position(np.array([0.0, 0.0]), np.array([1.0, 0.0]), -0.2)   # clock glitch
    assert h == 0.0 and p == pytest.approx([0.0, 0.0])


@pytest.mark.parametrize("v,age", [(np.array([np.nan, 0.0]), 0.1), (np.array([np.inf, 0.0]), 0.1),
                                   (None, 0.1), (np.array([1.0, 0.0]), float("nan"))])
def test_prediction_never_extrapolates_a_non_finite(v, age):
    p, h = predict_position(np.array([3.0, 4.0]), v, age)
    assert h == 0.0 and p == pytest.approx([3.0, 4.0]) and np.all(np.isfinite(p))


def _peer(aid, slot, age, v=(1.0, 0.0), x=0.0):
    return Peer(agent_id=aid, slot=slot, position=np.array([x, 0.0]), signal=0.0, age_s=age,
                velocity=None if v is None else np.array(v))


def test_stale_neighbours_are_left_out_and_counted_and_the_rest_predicted():
    drops = Counter()
    out = fresh_and_predicted([_peer(2, 1, 0.05), _peer(3, 2, 0.7), _peer(4, 3, float("nan"))],
                              max_age_s=0.5, drops=drops)
    assert [p.agent_id for p in out] == [2]
    assert drops == Counter({STALE: 2})
    assert out[0].position == pytest.approx([0.05, 0.0])            # carried 50 ms at 1 m/s
    assert out[0].sampled_position == pytest.approx([0.0, 0.0])
    assert out[0].horizon_s == pytest.approx(0.05)


class _Mesh:
    def __init__(self, peers):
        self._peers = peers
        self.published = []
    def open(self): pass
    def close(self): pass
    def publish(self, s): self.published.append(s)
    def peers(self, now=None): return list(self._peers)
    def alive(self): return set()
    def poll_commands(self): return []


def test_the_agent_counts_left_out_neighbours_by_reason_in_its_view_record_and_status(caplog):
    from .test_sensing_journal import _agent

    agent = _agent()            # members 1..6, slot 0
    agent.mesh = _Mesh([_peer(2, 1, 0.02), _peer(3, 2, 0.9), _peer(9, 3, 0.02)])
    agent.phase = agent.phase.OFFBOARD
    view = agent._sense(100.0, None)
    assert [p.agent_id for p in view.peers] == [2]
    assert view.dropped == Counter({STALE: 1, NOT_MEMBER: 1})
    assert view.peers[0].position == pytest.approx([0.02, 0.0])    # predicted to the tick

    from companion.app.agent import TickResult
    from companion.app.failsafe import Action, Decision

    row = agent._record_row(view, TickResult(decision=Decision(Action.FLY)))
    assert row["neighbours_dropped"] == {STALE: 1, NOT_MEMBER: 1}
    assert row["neighbours"] == 1 and row["neighbour_age_s"] == pytest.approx(0.02)

    agent._window.add(view, None)
    with caplog.at_level(logging.INFO, logger="companion.agent"):
        agent._status(agent._status_t + 10.0)
    line = next(r.getMessage() for r in caplog.records if "loop" in r.getMessage())
    assert "neighbours left out: not_member 1, stale 1" in line
    assert "neighbour age p50 20.0 / max 20.0 ms" in line
