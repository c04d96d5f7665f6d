import subprocess
import sys

import pytest

from companion.errors import ConfigError
from sitl.layout import file_layout, row_layout, scenario_layout
from sitl_procs import REPO


def test_row_layout_is_px4_style_ports_and_sysids():
    lay = row_layout(3, spacing_m=2.0)
    assert [v.sysid for v in lay.vehicles] == [1, 2, 3]
    assert [v.start for v in lay.vehicles] == [(0.0, 0.0, 0.0), (0.0, 2.0, 0.0), (0.0, 4.0, 0.0)]


def test_vehicles_file_makes_a_heterogeneous_swarm(tmp_path):
    f = tmp_path / "swarm.yaml"
    f.write_text("""
vehicles:
  - {start: [0, 0], name: quad1}
  - start: [1, 0, 0.5]
    dynamics: {model: first_order, lag_s: 0.6, delay_s: 0.7}
    params: {MPC_XY_VEL_MAX: 1.0}
obstacles: [[3, 0]]
target: [6, 0]
""")
    lay = file_layout(str(f))
    quad, hexa = lay.vehicles
    assert quad.body_name == "quad1" and hexa.body_name == "drone2"
    assert hexa.start == (1.0, 0.0, 0.5)
    assert hexa.dynamics.lag_s == 0.6 and hexa.dynamics.delay_s == 0.7
    assert quad.dynamics.lag_s != hexa.dynamics.lag_s
    assert hexa.params == {"MPC_XY_VEL_MAX": 1.0}
    assert lay.obstacles == ((3.0, 0.0),) and lay.target == (6.0, 0.0)


@pytest.mark.parametrize("text, key", [
    ("vehicles: []", "vehicles"),
    ("vehicles: [{start: [0]}]", "vehicles[0].start"),
    ("vehicles: [{start: [0, .nan]}]", "vehicles[0].start"),
    ("vehicles: [{start: [0, 0], params: {NOT_A_PARAM: 1}}]", "vehicles[0].params.NOT_A_PARAM"),
    ("vehicles: [{start: [0, 0], dynamics: {model: warp}}]", "vehicles[0].dynamics"),
])
def test_bad_vehicles_files_name_the_key(tmp_path, text, key):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as e:
        file_layout(str(f))
    assert e.value.key == key


def test_scenario_layout_uses_its_starts_obstacles_and_target():
    lay = scenario_layout(f"{REPO}/configs/scenarios/paper-test1.yaml")
    assert len(lay.vehicles) == 6 and lay.obstacles == ((3.0, 0.0),) and lay.target == (6.0, 0.0)


def test_cli_bad_scenario_exits_2_with_the_file_named():
    out = subprocess.run([sys.executable, "-m", "sitl.cli", "--scenario", "/nonexistent.yaml"], cwd=REPO,
                         capture_output=True, text=True, timeout=20)
    assert out.returncode == 2 and "/nonexistent.yaml" in out.stderr


def test_vision_vehicles_make_only_those_vision_only():
    from sitl.cli import _layout, build_parser

    lay = _layout(build_parser().parse_args(["--vehicles", "3", "--vision-vehicles", "0,2", "--param", "COM_OF_LOSS_T=0.5"]))
    ev = [v.params.get("EKF2_EV_CTRL", 0) for v in lay.vehicles]
    gps = [v.params.get("EKF2_GPS_CTRL", 7) for v in lay.vehicles]
    assert ev == [1, 0, 1] and gps == [0, 7, 0]
    assert all(v.params["COM_OF_LOSS_T"] == 0.5 for v in lay.vehicles)


def test_delay_and_lag_flags_override_a_scenarios_dynamics():
    from sitl.cli import _layout, build_parser

    scenario = f"{REPO}/configs/scenarios/paper-test1-flight.yaml"
    plain = _layout(build_parser().parse_args(["--scenario", scenario]))
    slow = _layout(build_parser().parse_args(["--scenario", scenario, "--delay-s", "0.3", "--lag-s", "0.2",
                                              "--sense-delay-s", "0.05"]))
    assert [v.start for v in slow.vehicles] == [v.start for v in plain.vehicles]
    for v in slow.vehicles:
        d = v.dynamics
        assert (d.model, d.lag_s, d.delay_s, d.sense_delay_s) == ("first_order", 0.2, 0.3, 0.05)


def test_vehicles_file_takes_per_vehicle_command_and_sensing_delay(tmp_path):
    f = tmp_path / "v.yaml"
    f.write_text("vehicles:\n  - {start: [0, 0], dynamics: {delay_s: 0.3, lag_s: 0.2}}\n"
                 "  - {start: [1, 0], dynamics: {sense_delay_s: 0.1}}\n")
    a, b = file_layout(str(f)).vehicles
    assert (a.dynamics.delay_s, a.dynamics.lag_s, a.dynamics.sense_delay_s) == (0.3, 0.2, 0.0)
    assert (b.dynamics.delay_s, b.dynamics.sense_delay_s) == (0.0, 0.1)
