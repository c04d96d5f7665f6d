"""State and command messages: encoding, size, and every validation rule (pure, no Zenoh)."""

import json
import math

import pytest

from companion.mesh import messages as m
from companion.mesh.messages import Rejected, StateMessage, SwarmCommand, decode_command, decode_state


def state(**kw) -> StateMessage:
    base = dict(
        agent_id=3, seq=10, boot=12345, position=(1.0, -2.0, 1.2), velocity=(0.1, 0.0, 0.0),
        J=0.42, J_q=0.40, shared_signal=0.40, slot=2, avoiding=False, phase="flying",
        flight="offboard", modes=((7, 1),), loop_hz=20.0, neighbours=5, last_command="0123456789abcdef",
    )
    base.update(kw)
    return StateMessage(**base)


def good_dict() -> dict:
    return json.loads(state().encode())


def test_round_trip():
    s = state()
    assert decode_state(s.encode(), 3) == s


def test_size_of_a_realistic_state_is_small():
    # full-precision doubles everywhere, 4 obstacles in the mode table, 6-digit seq
    s = state(
        seq=123456, boot=4294967295, position=(1.234567890123, -2.345678901234, 1.2),
        velocity=(0.123456789012, -0.023456789012, 0.0), J=0.4234567891234567,
        J_q=0.4012345678901234, shared_signal=0.4012345678901234,
        modes=((1, 1), (2, 2), (3, 0), (4, 1)), loop_hz=19.98,
    )
    size = len(s.encode())
    print(f"state message v1: {size} bytes")
    assert size < 400


def test_v2_timing_and_intent_round_trip_and_are_optional():
    s = state(t_sample=8123.4561, t_send=8123.4572, v_cmd=(0.3, -0.1), predicted=(1.05, -2.0))
    assert decode_state(s.encode(), 3) == s
    d = json.loads(s.encode())
    assert d["v"] == 2 and d["vc"] == [0.3, -0.1] and d["pr"] == [1.05, -2.0]
    bare = json.loads(state().encode())
    assert not {"ts", "tx", "vc", "pr"} & set(bare)          # absent when unknown
    back = decode_state(state().encode(), 3)
    assert back.t_sample is None and back.t_send is None and back.v_cmd is None and back.predicted is None
    nulls = dict(d, vc=None, pr=None, ts=None, tx=None)
    assert decode_state(_bytes(nulls), 3).v_cmd is None


def test_v1_state_from_an_older_build_is_still_accepted():
    d = good_dict()
    d["v"] = 1
    s = decode_state(_bytes(d), 3)
    assert s.t_sample is None and s.v_cmd is None and s.position == (1.0, -2.0, 1.2)


def test_encode_refuses_non_finite_optional_fields():
    for kw in ({"v_cmd": (math.nan, 0.0)}, {"predicted": (0.0, math.inf)}, {"t_sample": math.nan},
               {"t_send": math.inf}):
        with pytest.raises(ValueError):
            state(**kw).encode()


def test_none_fields_allowed():
    s = state(J_q=None, flight=None, loop_hz=None, neighbours=None, modes=(), last_command=None)
    assert decode_state(s.encode(), 3) == s


def test_encode_refuses_nan():
    with pytest.raises(ValueError, match="non-finite"):
        state(J=math.nan).encode()
    with pytest.raises(ValueError):
        state(position=(0.0, math.inf, 0.0)).encode()


def _bytes(d: dict) -> bytes:
    return json.dumps(d).encode()


@pytest.mark.parametrize(
    "mutate,reason",
    [
        (lambda d: d.__setitem__("id", 4), m.ID_MISMATCH),
        (lambda d: d.__setitem__("id", "3"), m.TYPE),
        (lambda d: d.__setitem__("id", True), m.TYPE),
        (lambda d: d.__setitem__("seq", -1), m.OUT_OF_RANGE),
        (lambda d: d.__setitem__("seq", 1.5), m.TYPE),
        (lambda d: d.__setitem__("p", [0.0, 1.0]), m.TYPE),
        (lambda d: d.__setitem__("p", [0.0, "1", 2.0]), m.TYPE),
        (lambda d: d.__setitem__("p", [1e9, 0.0, 0.0]), m.OUT_OF_RANGE),
        (lambda d: d.__setitem__("vel", [0.0, 0.0, 500.0]), m.OUT_OF_RANGE),
        (lambda d: d.__setitem__("J", 1e300), m.OUT_OF_RANGE),
        (lambda d: d.__setitem__("J", None), m.TYPE),
        (lambda d: d.__setitem__("s", [1]), m.TYPE),
        (lambda d: d.__setitem__("slot", 99999), m.OUT_OF_RANGE),
        (lambda d: d.__setitem__("avoid", 1), m.TYPE),
        (lambda d: d.__setitem__("phase", "DROP TABLE"), m.TYPE),
        (lambda d: d.__setitem__("modes", [[1, 7]]), m.OUT_OF_RANGE),
        (lambda d: d.__setitem__("modes", [[1, 1]] * 100), m.TYPE),
        (lambda d: d.__setitem__("hz", -3.0), m.OUT_OF_RANGE),
        (lambda d: d.__setitem__("nb", 1.0), m.TYPE),
        (lambda d: d.__setitem__("ack", "not-hex!"), m.TYPE),
        (lambda d: d.__setitem__("extra", 1), m.SCHEMA),
        (lambda d: d.pop("seq"), m.SCHEMA),
        (lambda d: d.pop("v"), m.SCHEMA),
        (lambda d: d.__setitem__("v", 3), m.VERSION),
        (lambda d: d.__setitem__("v", 0), m.VERSION),
        (lambda d: d.__setitem__("ts", "now"), m.TYPE),
        (lambda d: d.__setitem__("tx", 1e11), m.OUT_OF_RANGE),
        (lambda d: d.__setitem__("vc", [0.1]), m.TYPE),
        (lambda d: d.__setitem__("vc", [0.1, "0"]), m.TYPE),
        (lambda d: d.__setitem__("vc", [0.1, 500.0]), m.OUT_OF_RANGE),
        (lambda d: d.__setitem__("pr", [0.1, 0.2, 0.3]), m.TYPE),
        (lambda d: d.__setitem__("pr", [1e9, 0.0]), m.OUT_OF_RANGE),
        (lambda d: d.update(v=1, ts=1.0), m.SCHEMA),    # v1 has no timing keys
        (lambda d: d.__setitem__("v", "1"), m.VERSION),
    ],
)
def test_each_rule_rejects_with_its_reason(mutate, reason):
    d = good_dict()
    mutate(d)
    with pytest.raises(Rejected) as e:
        decode_state(_bytes(d), 3)
    assert e.value.reason == reason


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity"])
def test_json_nan_tokens_rejected(token):
    raw = good_dict()
    text = json.dumps(raw).replace('"J": 0.42', f'"J": {token}')
    assert token in text
    with pytest.raises(Rejected) as e:
        decode_state(text.encode(), 3)
    assert e.value.reason == m.NOT_FINITE


@pytest.mark.parametrize(
    "payload,reason",
    [
        (b"\xff\xfe garbage", m.NOT_JSON),
        (b"{not json", m.NOT_JSON),
        (b"[1, 2, 3]", m.SCHEMA),
        (b"null", m.SCHEMA),
        (b"{" + b" " * 5000 + b"}", m.TOO_LARGE),
        (b"[" * 1000 + b"]" * 1000, m.NOT_JSON),
    ],
)
def test_garbage_payloads(payload, reason):
    with pytest.raises(Rejected) as e:
        decode_state(payload, 3)
    assert e.value.reason == reason


def test_key_id_none_skips_id_check():
    assert decode_state(state(agent_id=9).encode(), None).agent_id == 9


def test_command_round_trip_and_validation():
    c = SwarmCommand("land", target=4, issued_by="mission-cli")
    assert decode_command(c.encode()) == c
    assert len(c.command_id) == 16
    with pytest.raises(ValueError):
        SwarmCommand("explode").encode()
    for bad, reason in [
        (b'{"v":1,"cmd":"start"}', m.SCHEMA),
        (b'{"v":1,"cmd":"start","cid":"XYZ"}', m.TYPE),
        (b'{"v":1,"cmd":"start","cid":"0123456789abcdef","to":-1}', m.OUT_OF_RANGE),
        (b'{"v":1,"cmd":"start","cid":"0123456789abcdef","to":true}', m.TYPE),
        (b'{"v":9,"cmd":"start","cid":"0123456789abcdef"}', m.VERSION),
    ]:
        with pytest.raises(Rejected) as e:
            decode_command(bad)
        assert e.value.reason == reason


def test_hostile_catalogue_every_entry_rejected_with_its_reason():
    from companion.mesh.hostile import hostile_commands, hostile_states

    entries = hostile_states("lab", impostor_id=9, victim_id=2)
    assert len({reason for _, _, reason in entries}) >= 9
    for key, payload, reason in entries:
        parts = key.split("/")
        if not parts[3].isdigit():
            assert reason == m.BAD_KEY
            continue
        with pytest.raises(Rejected) as e:
            decode_state(payload, int(parts[3]))
        assert e.value.reason == reason, (key, payload[:60])
    for _, payload, reason in hostile_commands("lab"):
        with pytest.raises(Rejected) as e:
            decode_command(payload)
        assert e.value.reason == reason


def test_mesh_config_defaults_keep_to_the_given_endpoints():
    import json as _json

    from companion.mesh import MeshConfig

    cfg = MeshConfig("lab", 3, listen=("tcp/127.0.0.1:7447",), connect=("tcp/127.0.0.1:7448",), lease_s=1.5)
    z = cfg.zenoh_config()
    get = lambda k: _json.loads(z.get_json(k))  # noqa: E731
    assert get("mode") == "peer"
    assert get("scouting/multicast/enabled") is False and get("scouting/gossip/enabled") is False
    assert get("listen/endpoints") == ["tcp/127.0.0.1:7447"]
    assert get("connect/endpoints") == ["tcp/127.0.0.1:7448"]
    assert get("transport/link/tx/lease") == 1500


@pytest.mark.parametrize(
    "kw,message",
    [
        (dict(swarm="bad name", agent_id=1), "swarm name"),
        (dict(swarm="lab/x", agent_id=1), "swarm name"),
        (dict(swarm="lab"), "agent_id"),
        (dict(swarm="lab", agent_id=70000), "outside"),
        (dict(swarm="lab", agent_id=1, ttl_s=0), "positive"),
    ],
)
def test_mesh_config_errors_say_what_to_fix(kw, message):
    from companion.mesh import MeshConfig

    with pytest.raises(ValueError, match=message):
        MeshConfig(**kw)
