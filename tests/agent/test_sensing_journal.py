"""Sensing from the world file, and the thesis' console lines (Appendix A, Figure 49)."""

import logging
from types import SimpleNamespace

import numpy as np
import pytest

from companion.app.agent import Agent, Sensing
from companion.app.ports import Peer
from companion.config import parse_drone_config
from companion.scenario import load_scenario

from .sitl_harness import REPO

SCENARIO = REPO / "configs" / "scenarios" / "paper-test1.yaml"   # target (6, 0), obstacle (3, 0), kappa 1.5


def test_sensing_J_is_the_scenario_signal_and_obstacles_are_cut_at_kappa():
    sc = load_scenario(SCENARIO)
    s = Sensing(sc, kappa=1.5)
    from companion.sim.world import Signal

    for p in ([0.0, 0.0], [6.0, 0.0], [4.0, 1.0]):
        assert s.J(np.array(p)) == pytest.approx(float(Signal.from_spec(sc.signal).value(np.array([p]))[0]))
    # the signal peaks at the target: J = -(p - r*)^T P (p - r*) with P = I here ([4])
    assert s.J(np.array([4.0, 1.0])) == pytest.approx(-5.0)
    assert s.J(np.array([6.0, 0.0])) == pytest.approx(0.0)
    pos, ids = s.obstacles_near(np.array([1.6, 0.0]))
    assert pos.shape == (1, 2) and ids.tolist() == [0]
    pos, ids = s.obstacles_near(np.array([1.4, 0.0]))
    assert pos.shape == (0, 2) and ids.tolist() == []
    pos, ids = s.obstacles_near(np.array([1.4, 0.0]), extra=[(1000, np.array([1.0, 0.5]))])
    assert ids.tolist() == [1000]


def test_obstacle_hit_uses_obstacle_and_agent_radius():
    sc = load_scenario(SCENARIO)
    s = Sensing(sc, kappa=1.5)
    r = sc.obstacles[0].radius + sc.agents.agent_radius
    assert s.hit(np.array([3.0 + r * 0.99, 0.0]), sc.agents.agent_radius) == 0
    assert s.hit(np.array([3.0 + r * 1.01, 0.0]), sc.agents.agent_radius) is None


class _Null:
    def open(self): pass
    def close(self): pass
    def latest(self): return None
    def obstacles(self): return []


def _agent():
    sc = load_scenario(SCENARIO)
    cfg = parse_drone_config({
        "agent": {"id": 1, "slot": 0}, "swarm": {"name": "j", "members": [1, 2, 3, 4, 5, 6]},
        "scenario": str(SCENARIO), "autopilot": {"url": "udpin://127.0.0.1:14540"},
        "pose": {"source": "autopilot", "origin": {"lat_deg": 47.397742, "lon_deg": 8.545594}}, "mesh": {"listen": ["tcp/127.0.0.1:7447"]}, "flight": {"altitude_m": 1.0},
    })
    flight = SimpleNamespace(telemetry=SimpleNamespace(velocity=None), watchdog_zero=lambda r: None,
                             watchdog_land=lambda r: None)
    return Agent(cfg, sc, flight, mesh=_Null(), pose=_Null())


def test_journal_lines_obstacle_hit_once_and_target_located_once(caplog):
    agent = _agent()
    target = np.array([6.0, 0.0])
    offsets = agent.scenario.formation_offsets()
    peers = [Peer(agent_id=i + 1, slot=i, position=target + offsets[i] - offsets.mean(0), signal=0.0, age_s=0.05)
             for i in range(1, 6)]
    with caplog.at_level(logging.INFO, logger="companion.agent"):
        agent._journal_events(np.array([3.05, 0.0]), peers[:2])          # inside the obstacle, swarm incomplete
        agent._journal_events(np.array([3.05, 0.0]), peers[:2])
        agent._journal_events(target + offsets[0] - offsets.mean(0), peers)   # formation centred on the target
        agent._journal_events(target + offsets[0] - offsets.mean(0), peers)
    lines = [r.getMessage() for r in caplog.records]
    assert sum(line.startswith("obstacle hit at (3.05, 0.00)") for line in lines) == 1
    assert sum(line.startswith("target located") for line in lines) == 1


def test_target_not_located_while_the_centroid_is_off():
    agent = _agent()
    offsets = agent.scenario.formation_offsets()
    off = np.array([5.0, 0.0])
    peers = [Peer(agent_id=i + 1, slot=i, position=off + offsets[i] - offsets.mean(0), signal=0.0, age_s=0.05)
             for i in range(1, 6)]
    agent._journal_events(off + offsets[0] - offsets.mean(0), peers)
    assert not agent._located_logged


class _RecordingFlight:
    """Stand-in for the flight edge in a unit test of the mission's ending (no I/O)."""

    def __init__(self):
        self.calls = []
        self.telemetry = SimpleNamespace(velocity=None, armed=True)

    async def hold_mode(self):
        self.calls.append("hold_mode")

    async def land(self, timeout_s):
        self.calls.append("land")

    async def disarm(self):
        self.calls.append("disarm")

    def watchdog_zero(self, reason): pass
    def watchdog_land(self, reason): pass


@pytest.mark.parametrize("on_sigterm,expected", [("land", ["land", "disarm"]), ("hold", ["hold_mode"])])
def test_sigterm_ending_follows_on_sigterm(on_sigterm, expected):
    import asyncio

    sc = load_scenario(SCENARIO)
    cfg = parse_drone_config({
        "agent": {"id": 1, "slot": 0}, "swarm": {"name": "j"}, "scenario": str(SCENARIO),
        "autopilot": {"url": "udpin://127.0.0.1:14540"}, "pose": {"source": "autopilot", "origin": {"lat_deg": 47.397742, "lon_deg": 8.545594}},
        "mesh": {"listen": ["tcp/127.0.0.1:7447"]}, "flight": {"altitude_m": 1.0},
        "failsafe": {"on_sigterm": on_sigterm},
    })
    flight = _RecordingFlight()
    agent = Agent(cfg, sc, flight, mesh=_Null(), pose=_Null())
    agent.sigterm = True
    assert asyncio.run(agent._finish(0, "SIGTERM")) == 0
    assert flight.calls == expected


def test_neighbours_from_strangers_wrong_or_duplicate_slots_are_ignored(caplog):
    agent = _agent()   # agent 1, slot 0, members 1..6 of paper-test1
    p = np.array([1.0, 0.0])
    peers = [Peer(2, 1, p, 0.0, 0.10), Peer(3, 1, p, 0.0, 0.05),     # two claim slot 1: the fresher wins
             Peer(4, 0, p, 0.0, 0.01),                                # our own slot
             Peer(9, 4, p, 0.0, 0.01),                                # not a member
             Peer(5, 7, p, 0.0, 0.01),                                # no such slot
             Peer(6, 5, p, 0.0, 0.02)]
    with caplog.at_level(logging.WARNING, logger="companion.agent"):
        used = agent._usable_peers(peers)
        agent._usable_peers(peers)          # warned once per offender
    assert [(q.agent_id, q.slot) for q in used] == [(3, 1), (6, 5)]
    assert len([r for r in caplog.records if "ignoring a neighbour" in r.getMessage()]) == 4
