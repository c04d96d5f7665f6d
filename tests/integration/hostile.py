"""A raw Zenoh session that injects malformed and hostile messages into a running swarm.

Not our mesh code: plain zenoh-python, so nothing in companion.mesh can quietly refuse to
send what a broken or malicious peer would send.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, field


def _state(agent_id: int, **over) -> dict:
    """A well-formed v1 state (companion/mesh/messages.py) that each case then breaks."""
    d = {"v": 1, "id": agent_id, "seq": 1, "boot": 12345, "p": [1.0, 0.0, 1.0],
         "vel": [0.0, 0.0, 0.0], "J": -1.0, "Jq": -1.0, "s": -1.0, "slot": 0,
         "avoid": False, "phase": "offboard", "fl": None, "modes": [], "hz": 20.0, "nb": 5}
    d.update(over)
    return d


def hostile_cases(swarm: str, victim: int, other: int) -> list[tuple[str, str, bytes]]:
    """(expected drop reason, key, payload) for each injected message kind.

    victim / other: real agent ids in the swarm."""
    k = lambda aid: f"swarm/{swarm}/agent/{aid}/state"  # noqa: E731
    j = lambda d: json.dumps(d).encode()  # noqa: E731
    return [
        ("not_json", k(victim), b"\xff\xfe not json at all \x00"),
        ("type", k(victim), j(_state(victim, p="east"))),                     # wrong type
        ("type", k(victim), j(_state(victim, seq="many"))),
        ("not_finite", k(victim), json.dumps(_state(victim, J=float("nan"))).encode()),
        ("not_finite", k(victim), json.dumps(_state(victim, p=[float("inf"), 0, 1])).encode()),
        ("out_of_range", k(victim), j(_state(victim, p=[1e9, 0.0, 1.0]))),    # huge values
        ("out_of_range", k(victim), j(_state(victim, vel=[1e6, 0.0, 0.0]))),
        ("too_large", k(victim), j(_state(victim, phase="x" * 5000))),
        ("id_mismatch", k(victim), j(_state(other, seq=10**6))),              # another agent's id
        ("bad_key", f"swarm/{swarm}/agent/not-a-number/state", j(_state(victim))),
        ("version", k(victim), j(_state(victim, v=99))),
    ]


def catalogue_cases(swarm: str, victim: int, impostor: int = 99) -> tuple[list, list]:
    """H4's catalogue (companion.mesh.hostile), as (reason, key, payload): states, commands.

    Ours above was written independently from the message format; theirs covers every
    rule of their decoder. Both are sent."""
    from companion.mesh.hostile import hostile_commands, hostile_states

    states = [(r, k, p) for k, p, r in hostile_states(swarm, impostor_id=impostor, victim_id=victim)]
    commands = [(r, k, p) for k, p, r in hostile_commands(swarm)]
    return states, commands


LINKS_UP_WITHIN_S = 15.0       # the injector's links to every endpoint [s]
SUBSCRIPTIONS_PROPAGATE_S = 1.0


@dataclass
class Injector:
    """Connect to every agent endpoint and publish each case `rounds` times."""

    endpoints: list[str]
    cases: list[tuple[str, str, bytes]]
    rounds: int = 20
    period_s: float = 0.05
    sent: dict[str, int] = field(default_factory=dict)
    error: BaseException | None = None

    def run(self) -> None:
        import zenoh

        cfg = zenoh.Config()
        cfg.insert_json5("mode", json.dumps("peer"))
        cfg.insert_json5("connect/endpoints", json.dumps(self.endpoints))
        cfg.insert_json5("listen/endpoints", json.dumps([]))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("scouting/gossip/enabled", "false")
        session = zenoh.open(cfg)
        try:
            # Every link up first (on a busy machine that takes longer than on an idle one),
            # then a moment for the subscriptions to propagate over them.
            deadline = time.monotonic() + LINKS_UP_WITHIN_S
            while len(list(session.info.peers_zid())) < len(self.endpoints) and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(SUBSCRIPTIONS_PROPAGATE_S)
            block = zenoh.CongestionControl.BLOCK   # a hostile message dropped on the way proves nothing
            for _ in range(self.rounds):
                for reason, key, payload in self.cases:
                    session.put(key, payload, congestion_control=block)
                    self.sent[reason] = self.sent.get(reason, 0) + 1
                time.sleep(self.period_s)
            time.sleep(0.3)
        finally:
            session.close()

    def start(self) -> threading.Thread:
        def target():
            try:
                self.run()
            except BaseException as exc:  # reported by the test
                self.error = exc
        t = threading.Thread(target=target, name="hostile-injector", daemon=True)
        t.start()
        return t
