"""MCAP flight records: round trip, JSON-schema channels Foxglove can open, NaN-safe."""

import json
import math

from companion.app.records import FlightRecorder, read_records


def test_ticks_and_events_round_trip(tmp_path):
    rec = FlightRecorder(tmp_path, "lab", 4, metadata={"scenario": "lab-1"})
    for k in range(50):
        rec.record({"t": k * 0.05, "agent": 4, "position": [1.0 + k, -2.0, 1.0], "J": 3.5 - k * 0.01,
                    "J_q": 3.6, "gradient": [0.1, math.nan], "gradient_valid": k > 3,
                    "obstacles": [{"id": 0, "mode": "mode1", "frame_rad": 0.25}],
                    "terms": {"formation": [0.0, 0.1], "gradient": [0.2, 0.0], "avoidance": [0, 0], "safety": [0, 0]},
                    "v_cmd": [0.2, 0.1], "v_meas": [0.19, 0.1], "neighbours": 3, "neighbour_age_s": 0.04})
    rec.event("target located", 2.5)
    rec.close()
    assert rec.path.suffix == ".mcap" and rec.path.name.startswith("lab-agent4-")
    msgs = list(read_records(rec.path))
    ticks = [m for topic, m in msgs if topic == "/agent/tick"]
    events = [m for topic, m in msgs if topic == "/agent/event"]
    assert len(ticks) == 50 and rec.dropped == 0
    assert ticks[10]["position"] == [11.0, -2.0, 1.0]
    assert ticks[10]["gradient"] == [0.1, None]          # NaN stored as null, never as invalid JSON
    assert ticks[10]["obstacles"][0]["mode"] == "mode1"
    assert ticks[10]["terms"]["formation"] == [0.0, 0.1]
    assert events == [{"t": 2.5, "agent": 4, "level": "info", "text": "target located"}]


def test_channels_carry_json_schemas(tmp_path):
    from mcap.reader import make_reader

    rec = FlightRecorder(tmp_path, "s", 1)
    rec.record({"t": 0.0})
    rec.close()
    with open(rec.path, "rb") as f:
        summary = make_reader(f).get_summary()
    schemas = {s.name: s for s in summary.schemas.values()}
    assert schemas["companion.AgentTick"].encoding == "jsonschema"
    tick_schema = json.loads(schemas["companion.AgentTick"].data)
    for key in ("position", "J", "J_q", "gradient", "gradient_valid", "obstacles", "terms",
                "v_cmd", "v_meas", "neighbours", "neighbour_age_s"):
        assert key in tick_schema["properties"]
    assert {c.topic: c.message_encoding for c in summary.channels.values()} == {
        "/agent/tick": "json", "/agent/event": "json", "/agent/transform": "json", "/agent/log": "json"}


def test_poses_and_journal_lines_use_foxglove_schemas_its_panels_draw(tmp_path):
    """Foxglove's 3D and Log panels recognise a channel by its schema's name (jsonschema
    encoding, JSON messages): foxglove.FrameTransform and foxglove.Log, each message carrying
    every field those schemas require."""
    from mcap.reader import make_reader

    rec = FlightRecorder(tmp_path, "s", 3)
    rec.record({"t": 0.0, "position": [1.5, -2.0, 1.2]})
    rec.record({"t": 0.04, "position": None})                # no pose this tick: no transform
    rec.record({"t": 0.08, "position": [1.6, -2.0, math.nan]})  # never a NaN pose
    rec.event("failsafe: LAND (pose stale)", 0.1, "warning")
    rec.close()
    with open(rec.path, "rb") as f:
        reader = make_reader(f)
        by_topic: dict = {}
        for schema, channel, message in reader.iter_messages():
            by_topic.setdefault(channel.topic, []).append((schema, message))
    [(schema, message)] = by_topic["/agent/transform"]
    assert (schema.name, schema.encoding) == ("foxglove.FrameTransform", "jsonschema")
    tf = json.loads(message.data)
    required = json.loads(schema.data)["required"]
    assert set(required) == {"timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"}
    assert set(required) <= set(tf)
    assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("world", "agent3")
    assert tf["translation"] == {"x": 1.5, "y": -2.0, "z": 1.2}
    assert tf["rotation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    assert tf["timestamp"]["sec"] * 10**9 + tf["timestamp"]["nsec"] == message.log_time
    [(schema, message)] = by_topic["/agent/log"]
    assert (schema.name, schema.encoding) == ("foxglove.Log", "jsonschema")
    log = json.loads(message.data)
    assert set(json.loads(schema.data)["required"]) == {"timestamp", "level", "message", "name", "file", "line"}
    assert log["level"] == 3 and log["message"] == "failsafe: LAND (pose stale)" and log["name"] == "agent3"
    assert len(by_topic["/agent/tick"]) == 3 and len(by_topic["/agent/event"]) == 1


def test_record_never_blocks_when_the_writer_falls_behind(tmp_path):
    rec = FlightRecorder(tmp_path, "s", 1, max_queue=5)
    for k in range(2000):
        rec.record({"t": float(k)})
    rec.close()
    assert rec.written + rec.dropped == 2000


def test_a_killed_writer_leaves_a_readable_record(tmp_path):
    """Copy the file while the writer is still open (as a SIGKILL or power cut would leave it):
    what was flushed reads back."""
    import shutil
    import time

    rec = FlightRecorder(tmp_path / "live", "s", 1)
    for k in range(400):           # ~100 KiB of ticks: several chunks
        rec.record({"t": k * 0.05, "position": [k * 0.01, 0.0, 1.0], "terms": {"formation": [0.0, 0.0]},
                    "obstacles": [{"id": 0, "mode": "mode2", "frame_rad": 0.0}] * 3, "reasons": ["x" * 100]})
    crashed = tmp_path / "crashed.mcap"
    deadline = time.monotonic() + 15.0   # the writer's once-a-second flush (a niced thread: late on a busy machine)
    while True:
        time.sleep(0.3)
        shutil.copy(rec.path, crashed)
        ticks = [m for topic, m in read_records(crashed) if topic == "/agent/tick"]
        if len(ticks) > 100 or time.monotonic() > deadline:
            break
    rec.close()
    assert len(ticks) > 100
    assert ticks[50]["position"] == [0.5, 0.0, 1.0]
    assert len([m for topic, m in read_records(rec.path) if topic == "/agent/tick"]) == 400


def _standard_reader_messages(path) -> list:
    """Every (topic, schema name, message) as the standard MCAP reader gives them."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [(c.topic, s.name if s else None, m) for s, c, m in make_reader(f).iter_messages()]


def test_repair_makes_a_killed_writers_record_readable_by_the_standard_reader(tmp_path):
    """The file as a SIGKILL leaves it (copied while the writer is open): the standard reader
    refuses it; after repair it reads every complete message, with its schemas and metadata."""
    import shutil
    import time

    import pytest
    from mcap.reader import make_reader

    from companion.app.records import REPAIRED, repair_record

    rec = FlightRecorder(tmp_path / "live", "s", 1, metadata={"scenario": "lab-1"})
    for k in range(400):
        rec.record({"t": k * 0.05, "position": [k * 0.01, 0.0, 1.0], "reasons": ["x" * 100]})
    rec.event("offboard: flying the control law", 0.0)
    killed = tmp_path / "killed.mcap"
    deadline = time.monotonic() + 15.0   # the writer's once-a-second flush (a niced thread: late on a busy machine)
    while True:
        time.sleep(0.3)
        shutil.copy(rec.path, killed)
        flushed = [m for topic, m in read_records(killed) if topic == "/agent/tick"]
        if len(flushed) > 100 or time.monotonic() > deadline:
            break
    rec.close()
    assert len(flushed) > 100
    with pytest.raises(Exception):
        _standard_reader_messages(killed)

    outcome = repair_record(killed)
    assert outcome.state == REPAIRED and outcome.messages >= len(flushed), outcome
    msgs = _standard_reader_messages(killed)
    ticks = [json.loads(m.data) for topic, _, m in msgs if topic == "/agent/tick"]
    assert [t["t"] for t in ticks] == [t["t"] for t in flushed]   # every complete tick, in order
    channels = {(topic, schema) for topic, schema, _ in msgs}
    assert {("/agent/tick", "companion.AgentTick"), ("/agent/transform", "foxglove.FrameTransform")} <= channels
    assert channels <= {("/agent/tick", "companion.AgentTick"), ("/agent/event", "companion.AgentEvent"),
                        ("/agent/transform", "foxglove.FrameTransform"), ("/agent/log", "foxglove.Log")}
    with open(killed, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["companion"] == {"scenario": "lab-1"}
    assert meta["companion.repaired"]["messages_kept"] == str(outcome.messages)
    assert not list(tmp_path.glob("*.repairing"))


def test_repair_leaves_a_finished_record_untouched_and_names_an_unreadable_file(tmp_path):
    from companion.app.records import COMPLETE, UNREADABLE, repair_record

    rec = FlightRecorder(tmp_path, "s", 1)
    rec.record({"t": 0.0})
    rec.event("landed and disarmed", 1.0)
    rec.close()
    before = rec.path.read_bytes()
    outcome = repair_record(rec.path)
    assert (outcome.state, outcome.messages) == (COMPLETE, 3)   # the tick, the event and its foxglove.Log
    assert rec.path.read_bytes() == before
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    assert repair_record(junk).state == UNREADABLE


def test_records_repair_command_reports_each_file_and_exits_by_the_worst(tmp_path, capsys):
    from companion.cli import main

    rec = FlightRecorder(tmp_path / "run", "s", 1)
    rec.record({"t": 0.0})
    rec.close()
    assert main(["records", "repair", str(tmp_path / "run")]) == 0
    assert f"{rec.path}: complete, 1 messages" in capsys.readouterr().out
    (tmp_path / "run" / "junk.mcap").write_bytes(b"junk")
    assert main(["records", "repair", str(tmp_path / "run")]) == 1
    assert main(["records", "repair", str(tmp_path / "nowhere")]) == 2
    (tmp_path / "run" / "junk.mcap").unlink()
    capsys.readouterr()
    assert main(["records", "merge", str(tmp_path / "run"), "-o", str(tmp_path / "swarm.mcap")]) == 0
    assert "1 messages from 1 records, no scene" in capsys.readouterr().out


def test_merge_puts_the_swarm_on_one_time_axis_with_its_scene(tmp_path):
    import time

    from mcap.reader import make_reader

    from companion.app.records import merge_records
    from pathlib import Path

    from companion.scenario import load_scenario

    scenario = load_scenario(Path(__file__).resolve().parents[2] / "configs" / "scenarios" / "paper-test1.yaml")
    recs = [FlightRecorder(tmp_path / f"agent-{a}", "sw", a) for a in (1, 2)]
    for k in range(20):                       # interleaved in time
        for a, rec in zip((1, 2), recs):
            rec.record({"t": k * 0.05, "agent": a, "position": [float(k), float(a), 1.0]})
        time.sleep(0.001)
    recs[1].event("failsafe: LAND", 1.0, "warning")
    for rec in recs:
        rec.close()
    out = tmp_path / "swarm.mcap"
    n = merge_records([r.path for r in recs], out, scenario)
    with open(out, "rb") as f:
        msgs = [(s.name, c.topic, m) for s, c, m in make_reader(f).iter_messages(log_time_order=False)]
    assert n == len(msgs) == 2 * 20 * 2 + 2 + 1      # ticks and poses, event and log, the scene
    times = [m.log_time for _, _, m in msgs]
    assert times == sorted(times)                    # one time axis, in file order
    topics = {t for _, t, _ in msgs}
    assert topics == {"/agent1/tick", "/agent2/tick", "/agent2/event", "/swarm/transform",
                      "/swarm/log", "/swarm/scene"}
    frames = {json.loads(m.data)["child_frame_id"] for _, t, m in msgs if t == "/swarm/transform"}
    assert frames == {"agent1", "agent2"}
    [(schema, _, scene)] = [x for x in msgs if x[1] == "/swarm/scene"]
    assert schema == "foxglove.SceneUpdate"
    entities = {e["id"]: e for e in json.loads(scene.data)["entities"]}
    [obstacle] = entities["obstacles"]["spheres"]      # paper-test1: one obstacle at (3, 0)
    assert (obstacle["pose"]["position"]["x"], obstacle["pose"]["position"]["y"]) == (3.0, 0.0)
    assert obstacle["size"]["x"] == 2 * scenario.obstacles[0].radius
    [target] = entities["target"]["spheres"]
    assert (target["pose"]["position"]["x"], target["pose"]["position"]["y"]) == (6.0, 0.0)
