"""A catalogue of malformed and hostile mesh messages, each with the drop reason a
receiver must count it under. For tests (ours and the SITL integration suite) and for
checking a deployed swarm's defences from a spare session.

    for key, payload, reason in hostile_states(swarm="lab", impostor_id=9, victim_id=2):
        session.put(key, payload)      # a raw zenoh.Session: no validation on the way out
"""

from __future__ import annotations

import json

from companion.mesh import messages as m
from companion.mesh.messages import StateMessage
from companion.mesh.session import command_key, state_key


def _valid(agent_id: int, seq: int) -> dict:
    s = StateMessage(agent_id, seq, 1, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), 0.5, 0.5, 0.5, slot=0, phase="flying")
    return json.loads(s.encode())


def _dump(d: dict) -> bytes:
    return json.dumps(d, separators=(",", ":")).encode()


def hostile_states(swarm: str, impostor_id: int, victim_id: int) -> list[tuple[str, bytes, str]]:
    """(key, payload, expected drop reason) for every rule of ``decode_state``.

    impostor_id: the id the hostile sender uses on its own key; victim_id: a real agent
    whose id it tries to speak for. Nothing here may be accepted by a receiver.
    """
    own = state_key(swarm, impostor_id)
    good = _valid(impostor_id, 1)
    nan = _dump(good).replace(b'"J":0.5,', b'"J":NaN,')
    assert b"NaN" in nan
    return [
        (own, _dump(dict(good, p=["x", 0, 0])), m.TYPE),
        (own, _dump(dict(good, seq="7")), m.TYPE),
        (own, _dump(dict(good, avoid="yes")), m.TYPE),
        (own, nan, m.NOT_FINITE),
        (own, _dump(good).replace(b'"J":0.5,', b'"J":Infinity,'), m.NOT_FINITE),
        (own, _dump(dict(good, p=[1e9, 0.0, 0.0])), m.OUT_OF_RANGE),
        (own, _dump(dict(good, vel=[0.0, 1e6, 0.0])), m.OUT_OF_RANGE),
        (own, _dump(dict(good, J=1e300)), m.OUT_OF_RANGE),
        (own, _dump(dict(good, slot=10**6)), m.OUT_OF_RANGE),
        (own, _dump(dict(good, evil=True)), m.SCHEMA),
        (own, _dump({k: v for k, v in good.items() if k != "p"}), m.SCHEMA),
        (own, b"[1,2,3]", m.SCHEMA),
        (own, _dump(dict(good, v=99)), m.VERSION),
        (own, b"\x00\xff\xfenot json", m.NOT_JSON),
        (own, b"{" + b" " * (m.MAX_STATE_BYTES + 100) + b"}", m.TOO_LARGE),
        # speaking for another agent: its id on our key, and its key with our id
        (own, _dump(dict(good, id=victim_id)), m.ID_MISMATCH),
        (state_key(swarm, victim_id), _dump(dict(good, seq=10**9)), m.ID_MISMATCH),
        (f"swarm/{swarm}/agent/not-a-number/state", _dump(good), m.BAD_KEY),
    ]


def hostile_commands(swarm: str) -> list[tuple[str, bytes, str]]:
    """(key, payload, expected drop reason) of commands no agent may act on."""
    key = command_key(swarm)
    return [
        (key, b'{"v":1,"cmd":"selfdestruct","cid":"0123456789abcdef"}', m.SCHEMA),
        (key, b'{"v":1,"cmd":"land","cid":"NOT-HEX"}', m.TYPE),
        (key, b'{"v":1,"cmd":"land","cid":"0123456789abcdef","to":true}', m.TYPE),
        (key, b"garbage", m.NOT_JSON),
        (key, b'{"v":2,"cmd":"land","cid":"0123456789abcdef"}', m.VERSION),
    ]
