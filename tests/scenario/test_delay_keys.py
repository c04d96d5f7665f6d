"""The delay keys of a scenario (dynamics, comms.delay_steps, compensation), the delay margins
that `python -m companion.scenario` and `companion run --check` print, and the refusal to fly a
configured latency beyond them."""

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from companion.config import check_against_scenario, load_drone_config
from companion.errors import ConfigError
from companion.scenario import load_scenario, parse_scenario

REPO = Path(__file__).resolve().parents[2]
BASE = """
name: t
signal: {target: [6, 0]}
agents: {count: 6, start: [0, 0]}
"""


def test_defaults_are_realistic_and_compensated():
    sc = parse_scenario(BASE)
    assert sc.comms.delay_steps == 1
    assert sc.compensation.enabled is True
    assert sc.dynamics.sensing_delay_s == 0.0 and sc.dynamics.jitter_s == 0.0
    p = sc.control_params()
    assert p.compensation.enabled and p.compensation.max_delay_s == sc.compensation.max_delay_s


@pytest.mark.parametrize("extra, key", [
    ("comms: {delay_steps: -1}", "comms.delay_steps"),
    ("comms: {delay_steps: 1000}", "comms.delay_steps"),
    ("dynamics: {jitter_s: -0.1}", "dynamics.jitter_s"),
    ("dynamics: {sensing_delay_s: .nan}", "dynamics.sensing_delay_s"),
    ("compensation: {enabled: 1}", "compensation.enabled"),
    ("compensation: {prior_delay_s: 2.0, max_delay_s: 1.0}", "compensation.prior_delay_s"),
    ("compensation: {braking_decel: 0}", "compensation.braking_decel"),
    ("compensation: {prior_dealy_s: 0.1}", "compensation.prior_dealy_s"),
])
def test_bad_delay_keys_name_the_key(extra, key):
    with pytest.raises(ConfigError) as e:
        parse_scenario(BASE + extra + "\n", "f.yaml")
    assert e.value.key == key


def test_the_chapter2_files_fly_the_thesis_law_as_printed():
    for name in ("paper-test1", "paper-test4", "three-agents", "alg1-limitation"):
        assert load_scenario(REPO / f"configs/scenarios/{name}.yaml").compensation.enabled is False
    for name in ("paper-test1-flight", "lab-0", "lab-2"):
        assert load_scenario(REPO / f"configs/scenarios/{name}.yaml").compensation.enabled is True


def test_margins_of_table2_gains_on_six_agents():
    """beta = 5 all-to-all on six agents: lambda_max 6, pi / (2 * 30) = 52 ms (DESIGN 2a)."""
    sc = load_scenario(REPO / "configs/scenarios/paper-test1.yaml")
    m = sc.delay_margins(lag_s=0.0)
    assert m.formation_s == pytest.approx(0.0524, abs=1e-4)
    assert m.gradient_s == pytest.approx(3.14159 / (2 * 3.6), abs=1e-4)  # selective, 2 alpha
    assert m.tick_coefficient == pytest.approx(0.5)
    assert not m.compensated
    assert "gains.beta" in m.problem(0.2)
    assert m.problem(0.01) is None


def test_scenario_cli_prints_the_margins():
    out = subprocess.run([sys.executable, "-m", "companion.scenario",
                          str(REPO / "configs/scenarios/lab-2.yaml")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "formation loop delay margin" in out.stdout and "gradient loop" in out.stdout


def _drone(tmp_path, scenario: Path, latency: float) -> Path:
    p = tmp_path / "d.yaml"
    p.write_text(textwrap.dedent(f"""
        agent: {{id: 1, slot: 0}}
        swarm: {{name: t, members: [1]}}
        scenario: {scenario}
        autopilot: {{url: "udpin://127.0.0.1:14540"}}
        pose: {{source: autopilot, origin: {{lat_deg: 47.397742, lon_deg: 8.545594}}}}
        mesh: {{listen: ["tcp/127.0.0.1:7447"]}}
        flight: {{altitude_m: 1.0, latency_s: {latency}}}
    """))
    return p


def test_a_configured_latency_beyond_the_margin_stops_before_takeoff(tmp_path):
    printed = REPO / "configs/scenarios/paper-test1.yaml"  # compensation off
    cfg = load_drone_config(_drone(tmp_path, printed, 0.3))
    with pytest.raises(ConfigError) as e:
        check_against_scenario(cfg, load_scenario(printed))
    assert e.value.key == "flight.latency_s" and "gains.beta" in str(e.value)
    out = subprocess.run([sys.executable, "-m", "companion", "run", "--check", "--config",
                          str(_drone(tmp_path, printed, 0.3))],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "flight.latency_s" in out.stderr
    # the compensated law flies the thesis' 0.7 s
    flown = REPO / "configs/scenarios/paper-test1-flight.yaml"
    cfg = load_drone_config(_drone(tmp_path, flown, 0.7))
    check_against_scenario(cfg, load_scenario(flown))
