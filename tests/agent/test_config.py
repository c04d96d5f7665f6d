"""Drone config validation: every bad key is named, `companion run` exits 2 before any I/O."""

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from companion.config import load_drone_config
from companion.errors import ConfigError
from companion.geo import LatLon

REPO = Path(__file__).resolve().parents[2]
SCENARIO = REPO / "configs" / "scenarios" / "paper-test1.yaml"

GOOD = f"""
agent: {{id: 1, slot: 0}}
swarm: {{name: test, members: [1, 2]}}
scenario: {SCENARIO}
autopilot: {{url: "udpin://127.0.0.1:14540", system_id: 1}}
pose: {{source: autopilot, origin: {{lat_deg: 47.397742, lon_deg: 8.545594}}}}
mesh: {{listen: ["tcp/127.0.0.1:7447"]}}
flight: {{altitude_m: 1.0}}
"""


def write(tmp_path, text, name="drone.yaml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def test_minimal_config_gets_documented_defaults(tmp_path):
    cfg = load_drone_config(write(tmp_path, GOOD))
    assert cfg.agent_id == 1 and cfg.slot == 0 and cfg.members == (1, 2) and cfg.peers == (2,)
    assert cfg.rate_hz == 20.0 and cfg.period_s == pytest.approx(0.05)
    assert cfg.failsafe.on_sigterm == "land"
    assert cfg.failsafe.pose_stale_hold_s < cfg.failsafe.pose_stale_land_s
    assert cfg.mesh.multicast_scouting is False and cfg.mesh.gossip_scouting is False
    assert cfg.records_dir is None and cfg.mocap is None
    assert cfg.mesh.neighbour_max_age_s == pytest.approx(0.5)


def test_neighbour_max_age_defaults_to_the_ttl_when_that_is_shorter(tmp_path):
    text = GOOD.replace('mesh: {listen: ["tcp/127.0.0.1:7447"]}', 'mesh: {listen: ["tcp/127.0.0.1:7447"], ttl_s: 0.3}')
    assert load_drone_config(write(tmp_path, text)).mesh.neighbour_max_age_s == pytest.approx(0.3)


@pytest.mark.parametrize("shipped", sorted((REPO / "configs" / "drones").glob("*.yaml")), ids=lambda p: p.name)
def test_shipped_drone_configs_load_and_fit_their_scenario(shipped):
    from companion.config import check_against_scenario
    from companion.scenario import load_scenario

    cfg = load_drone_config(shipped)
    check_against_scenario(cfg, load_scenario(cfg.scenario_path))


def test_shipped_lab_swarm_is_the_thesis_one():
    names = {p.stem for p in (REPO / "configs" / "drones").glob("*.yaml")}
    assert {"M1", "RP1", "RP2", "virtual-4", "virtual-5"} <= names
    lab = [load_drone_config(REPO / "configs" / "drones" / f"{n}.yaml") for n in ("M1", "RP1", "virtual-4", "virtual-5")]
    assert [c.agent_id for c in lab] == [1, 2, 4, 5]
    assert sorted(c.slot for c in lab) == [0, 1, 2, 3]
    assert [c.pose_source for c in lab] == ["mocap", "mocap", "autopilot", "autopilot"]
    # the virtual drones fly the stub, whose world origin is its georeference
    assert [c.world_origin for c in lab[2:]] == [LatLon(47.397742, 8.545594)] * 2


def test_the_horizontal_track_lead_defaults_to_the_flight_edges_and_can_be_switched_off(tmp_path):
    from companion.flight.setpoint import HOLD_LEAD_M

    assert load_drone_config(write(tmp_path, GOOD)).hold_lead_m == HOLD_LEAD_M > 0
    off = GOOD.replace("altitude_m: 1.0", "altitude_m: 1.0, hold_lead_m: 0")
    assert off != GOOD and load_drone_config(write(tmp_path, off)).hold_lead_m == 0.0


def test_world_origin_is_read_and_optional_beside_mocap(tmp_path):
    cfg = load_drone_config(write(tmp_path, GOOD))
    assert cfg.world_origin == LatLon(47.397742, 8.545594)
    mocap = GOOD.replace("pose: {source: autopilot, origin: {lat_deg: 47.397742, lon_deg: 8.545594}}",
                         "pose: {source: mocap, mocap: {rigid_body_name: M1}}")
    assert mocap != GOOD
    assert load_drone_config(write(tmp_path, mocap)).world_origin is None


BAD = [
    # (replace this, with that, expected key, words in the problem)
    ("agent: {id: 1, slot: 0}", "agent: {id: one, slot: 0}", "agent.id", "integer"),
    ("agent: {id: 1, slot: 0}", "agent: {id: 1}", "agent.slot", "missing"),
    ('url: "udpin://127.0.0.1:14540"', 'url: "udp://:14540"', "autopilot.url", "udpin://"),
    ("source: autopilot", "source: gps", "pose.source", "mocap, autopilot"),
    ("source: autopilot,", "source: mocap,", "pose.mocap", "missing"),
    (", origin: {lat_deg: 47.397742, lon_deg: 8.545594}", "", "pose.origin", "world origin"),
    ("lat_deg: 47.397742", "lat_deg: 97.4", "pose.origin.lat_deg", "[-90.0, 90.0]"),
    ("lon_deg: 8.545594", "lon_deg: east", "pose.origin.lon_deg", "number"),
    ("lon_deg: 8.545594}", "lon_deg: 8.545594, alt_m: 3}", "pose.origin.alt_m", "unknown key"),
    ("altitude_m: 1.0", "altitude_m: .nan", "flight.altitude_m", "finite"),
    ("altitude_m: 1.0", "altitude_m: 500", "flight.altitude_m", "[0.2, 100.0]"),
    ("altitude_m: 1.0", "altitude_m: 1.0, hold_lead_m: -0.1", "flight.hold_lead_m", "[0.0, 2.0]"),
    ('listen: ["tcp/127.0.0.1:7447"]', 'listen: ["127.0.0.1:7447"]', "mesh.listen[0]", "tcp/127.0.0.1"),
    ("members: [1, 2]", "members: [2, 3]", "swarm.members", "own agent.id"),
    ("flight: {altitude_m: 1.0}", "flight: {altitude_m: 1.0, altitud: 2}", "flight.altitud", "unknown key"),
    ("flight: {altitude_m: 1.0}", "flight: {altitude_m: 1.0}\nfailsafe: {pose_stale_hold_s: 4}",
     "failsafe.pose_stale_land_s", "longer than"),
    ("flight: {altitude_m: 1.0}", "flight: {altitude_m: 1.0}\nfailsafe: {on_sigterm: explode}",
     "failsafe.on_sigterm", "land, hold"),
    (f"scenario: {SCENARIO}", "scenario: nowhere.yaml", "scenario", "no such file"),
    ('mesh: {listen: ["tcp/127.0.0.1:7447"]}',
     'mesh: {listen: ["tcp/127.0.0.1:7447"], ttl_s: 0.3, neighbour_max_age_s: 0.4}',
     "mesh.neighbour_max_age_s", "mesh.ttl_s"),
]


@pytest.mark.parametrize("old,new,key,words", BAD, ids=[b[2] for b in BAD])
def test_bad_value_names_file_key_and_problem(tmp_path, old, new, key, words):
    assert old in GOOD
    path = write(tmp_path, GOOD.replace(old, new))
    with pytest.raises(ConfigError) as err:
        load_drone_config(path)
    assert err.value.key == key
    assert words in err.value.problem
    assert str(err.value).startswith(f"{path}: {key}: ")


def test_not_yaml_and_not_a_mapping(tmp_path):
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_drone_config(write(tmp_path, "agent: [1, 2\n"))
    with pytest.raises(ConfigError, match="mapping"):
        load_drone_config(write(tmp_path, "- 1\n- 2\n"))
    with pytest.raises(ConfigError, match="cannot read"):
        load_drone_config(tmp_path / "missing.yaml")


def test_slot_beyond_the_scenario_is_refused_by_the_cross_check(tmp_path):
    from companion.config import check_against_scenario
    from companion.scenario import load_scenario

    cfg = load_drone_config(write(tmp_path, GOOD.replace("slot: 0", "slot: 6")))
    with pytest.raises(ConfigError) as err:
        check_against_scenario(cfg, load_scenario(cfg.scenario_path))
    assert err.value.key == "agent.slot" and "0..5" in err.value.problem


def _udp_listener():
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.3)
    return s


@pytest.mark.parametrize("old,new,key", [
    ("altitude_m: 1.0", "altitude_m: -3", "flight.altitude_m"),
    ("slot: 0", "slot: 9", "agent.slot"),
    ("flight: {altitude_m: 1.0}", "flight: {altitude_m: 1.0}\nrecord: {directory: x}", "record"),
])
def test_companion_run_on_a_bad_config_exits_2_with_one_line_and_sends_nothing(tmp_path, old, new, key):
    """The process never reaches the autopilot: a UDP socket standing in for it hears nothing."""
    vehicle = _udp_listener()
    port = vehicle.getsockname()[1]
    text = GOOD.replace("udpin://127.0.0.1:14540", f"udpout://127.0.0.1:{port}").replace(old, new)
    path = write(tmp_path, text)
    try:
        proc = subprocess.run([sys.executable, "-m", "companion", "run", "--config", str(path)],
                              capture_output=True, text=True, timeout=60, cwd=tmp_path, start_new_session=True)
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1, proc.stderr
        assert f"{path}: {key}" in lines[0]
        assert proc.stdout == ""
        import socket

        with pytest.raises(socket.timeout):
            vehicle.recvfrom(2048)  # no heartbeat, no command: nothing was sent to the vehicle
    finally:
        vehicle.close()


def test_companion_run_check_accepts_a_good_config(tmp_path):
    path = write(tmp_path, GOOD)
    proc = subprocess.run([sys.executable, "-m", "companion", "run", "--config", str(path), "--check"],
                          capture_output=True, text=True, timeout=60, start_new_session=True)
    assert proc.returncode == 0, proc.stderr
    assert "ok: agent 1" in proc.stdout


def test_mesh_endpoint_in_use_exits_1_before_touching_the_autopilot(tmp_path):
    import socket

    busy = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    busy.bind(("127.0.0.1", 0))
    busy.listen(1)
    vehicle = _udp_listener()
    try:
        text = GOOD.replace("udpin://127.0.0.1:14540", f"udpout://127.0.0.1:{vehicle.getsockname()[1]}")
        text = text.replace("tcp/127.0.0.1:7447", f"tcp/127.0.0.1:{busy.getsockname()[1]}")
        path = write(tmp_path, text)
        proc = subprocess.run([sys.executable, "-m", "companion", "run", "--config", str(path)],
                              capture_output=True, text=True, timeout=60, start_new_session=True)
        assert proc.returncode == 1
        assert "cannot start" in proc.stdout and "mesh" in proc.stdout
        with pytest.raises(socket.timeout):
            vehicle.recvfrom(2048)
    finally:
        busy.close()
        vehicle.close()
