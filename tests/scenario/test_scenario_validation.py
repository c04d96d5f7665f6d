"""Every class of scenario error names the file, the dotted key and what is wrong."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml

from companion.errors import ConfigError
from companion.scenario import BARRIERS, DEFAULTS, load_scenario, parse_scenario

BASE = {
    "name": "t",
    "algorithm": 2,
    "signal": {"kind": "quadratic", "target": [6.0, 0.0], "P": [[1, 0], [0, 1]]},
    "obstacles": [[3.0, 0.0]],
    "agents": {"count": 6, "formation": "circle", "radius": 0.5, "start": [0.0, 0.0]},
    "gains": {"alpha": 1.8, "beta": 5.0},
    "memory": 5,
    "avoidance": {"kappa": 1.5, "h": 0.4, "rho": 0.4, "mu": 0.8,
                  "barrier": "strongly_scaled_inverse_squared"},
    "max_speed": 1.5,
    "boundary": None,
    "sim": {"dt": 0.02, "duration": 60.0, "trials": 20, "perturbation": 0.1, "seed": 1},
}


def _write(tmp_path, doc, name="s.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(doc) if not isinstance(doc, str) else doc)
    return p


def _edit(path: str, value):
    """BASE with the dotted ``path`` set to ``value`` (``_DELETE`` removes it)."""
    doc = copy.deepcopy(BASE)
    keys = path.split(".")
    d = doc
    for k in keys[:-1]:
        d = d[k]
    if value is _DELETE:
        del d[keys[-1]]
    else:
        d[keys[-1]] = value
    return doc


_DELETE = object()


def _error(tmp_path, doc) -> ConfigError:
    p = _write(tmp_path, doc)
    with pytest.raises(ConfigError) as info:
        load_scenario(p)
    err = info.value
    assert err.file == str(p)
    line = str(err)
    assert "\n" not in line and line.startswith(f"{p}: {err.key}: ")
    return err


def test_base_loads_with_the_stable_keys(tmp_path):
    sc = load_scenario(_write(tmp_path, BASE))
    assert sc.name == "t" and sc.algorithm == 2 and sc.path.endswith("s.yaml")
    assert sc.signal.target == (6.0, 0.0) and sc.signal.P == ((1.0, 0.0), (0.0, 1.0))
    assert sc.obstacles[0].at == (3.0, 0.0) and sc.obstacles[0].radius == 0.1
    assert (sc.agents.count, sc.agents.formation, sc.agents.radius) == (6, "circle", 0.5)
    assert (sc.gains.alpha, sc.gains.beta, sc.memory) == (1.8, 5.0, 5)
    a = sc.avoidance
    assert (a.kappa, a.h, a.rho, a.mu, a.barrier) == (1.5, 0.4, 0.4, 0.8,
                                                      "strongly_scaled_inverse_squared")
    assert sc.max_speed == 1.5 and sc.boundary is None
    assert (sc.sim.dt, sc.sim.duration, sc.sim.trials, sc.sim.perturbation, sc.sim.seed) == (
        0.02, 60.0, 20, 0.1, 1)
    # additions take the documented defaults
    assert sc.safety.version == DEFAULTS["safety"]["version"] == 0
    assert sc.normalisation.strategy == "selective" and sc.normalisation.threshold == 0.1
    assert sc.success.tolerance_m is None and sc.dynamics.delay_s == 0.0
    assert sc.comms.graph == "all_to_all"


@pytest.mark.parametrize(
    "path, value, key, words",
    [
        # unknown keys, with a did-you-mean
        ("avoidance.barier", "scaled_log", "avoidance.barier", ["unknown key", "'barrier'"]),
        ("gains.alhpa", 1.0, "gains.alhpa", ["unknown key", "'alpha'"]),
        ("sim.trails", 3, "sim.trails", ["unknown key", "'trials'"]),
        ("obstacels", [], "obstacels", ["unknown key", "'obstacles'"]),
        # wrong types
        ("gains.alpha", "fast", "gains.alpha", ["expected a number", "'fast'"]),
        ("agents.count", 2.5, "agents.count", ["expected an integer"]),
        ("memory", True, "memory", ["expected an integer"]),
        ("gains.formation_switching", "yes", "gains.formation_switching", ["true or false"]),
        ("signal.target", [1.0], "signal.target", ["expected a point"]),
        ("signal.target", [1.0, "x"], "signal.target[1]", ["expected a number"]),
        ("sim", [1, 2], "sim", ["expected a mapping"]),
        ("obstacles", {"at": [1, 1]}, "obstacles", ["expected a list"]),
        ("max_speed", float("nan"), "max_speed", ["finite"]),
        # negative / zero where it makes no sense
        ("agents.radius", -0.5, "agents.radius", ["must be >= 0", "negative"]),
        ("gains.beta", -1, "gains.beta", ["negative"]),
        ("sim.duration", -5.0, "sim.duration", ["must be > 0"]),
        ("sim.dt", 0, "sim.dt", ["must be > 0"]),
        ("avoidance.kappa", -1.5, "avoidance.kappa", ["must be > 0"]),
        ("avoidance.rho", 0.0, "avoidance.rho", ["must be > 0"]),
        ("avoidance.mu", 1.2, "avoidance.mu", ["must be < 1"]),
        ("max_speed", 0, "max_speed", ["must be > 0"]),
        ("memory", -1, "memory", ["must be >= 0"]),
        ("obstacles", [{"at": [3, 0], "radius": -0.1}], "obstacles[0].radius", ["negative"]),
        ("comms", {"drop_rate": 1.5}, "comms.drop_rate", ["must be < 1"]),
        ("dynamics", {"delay_s": -0.7}, "dynamics.delay_s", ["negative"]),
        # unknown names
        ("avoidance.barrier", "inverse_cubed", "avoidance.barrier",
         ["unknown value 'inverse_cubed'", "strongly_scaled_inverse_squared"]),
        ("agents.formation", "cirle", "agents.formation", ["'circle'"]),
        ("normalisation", {"strategy": "sometimes"}, "normalisation.strategy",
         ["unknown value", "selective"]),
        ("safety", {"version": 3}, "safety.version", ["unknown value 3", "0, 1, 2"]),
        ("algorithm", 3, "algorithm", ["unknown value 3", "1, 2"]),
        ("signal.kind", "linear", "signal.kind", ["unknown value", "quadratic"]),
        ("comms", {"graph": "mesh"}, "comms.graph", ["unknown value 'mesh'"]),
        ("sim.perturb", ["agents", "walls"], "sim.perturb[1]", ["unknown value 'walls'"]),
        # required keys
        ("name", _DELETE, "name", ["required key is missing"]),
        ("signal.target", _DELETE, "signal.target", ["required key is missing"]),
        ("agents.count", _DELETE, "agents.count", ["required key is missing"]),
        # boundary intervals
        ("boundary", {"x": [7.7, 0.1], "y": [-3.7, -0.5]}, "boundary.x", ["lo must be < hi"]),
        ("boundary", {"x": [0.0, 9.0], "y": [1.0, 1.0]}, "boundary.y", ["lo must be < hi"]),
        ("boundary", {"x": [0.0, 9.0]}, "boundary.y", ["required key is missing"]),
        ("boundary", {"x": [0.0, 5.0], "y": [-2.0, 2.0]}, "signal.target",
         ["outside the boundary"]),
        ("boundary", {"x": [-1.0, 7.0], "y": [-2.0, 2.0], "z": [0, 2]}, "boundary.z",
         ["unknown key"]),
        # the signal matrix
        ("signal.P", [[1, 0], [0, -1]], "signal.P", ["positive definite"]),
        ("signal.P", [[1, 0.5], [0, 1]], "signal.P", ["symmetric"]),
        ("signal.P", [[1, 0, 0], [0, 1, 0]], "signal.P[0]", ["3 columns, expected 2"]),
        ("signal.P", [[1, 0]], "signal.P", ["1 rows, expected 2"]),
        # placement of agents
        ("agents.positions", [[0, 0]] * 6, "agents.start", ["exactly one of"]),
        ("agents.start", _DELETE, "agents.start", ["exactly one of", "got none"]),
        ("obstacles", [[3.0, 0.0], [3.0, 0.0]], "obstacles[1]", ["same point"]),
        ("obstacles", [[0.5, 0.0]], "agents.start", ["agent 5 starts", "inside obstacles[0]"]),
        ("safety", {"noncollision": {"danger_zone": 0.5, "safety_radius": 0.6}},
         "safety.noncollision.safety_radius", ["must be < danger_zone"]),
        ("safety", {"version": 2, "boundary": {"radius_of_effect": -0.3}},
         "safety.boundary.radius_of_effect", ["must be > 0"]),
        ("comms", {"graph": "range"}, "comms.range_m", ["needs range_m"]),
        ("reference", {"semi_axes": [1.0, 0.0]}, "reference.semi_axes", ["> 0"]),
        ("sim.dt", 100.0, "sim.dt", ["must be <= sim.duration"]),
    ],
)
def test_error_names_file_key_and_problem(tmp_path, path, value, key, words):
    err = _error(tmp_path, _edit(path, value))
    assert err.key == key, str(err)
    for w in words:
        assert w in err.problem, str(err)


def test_formation_list_with_wrong_rows_and_columns(tmp_path):
    doc = _edit("agents.formation", "list")
    doc["agents"]["offsets"] = [[0, 0]] * 5
    err = _error(tmp_path, doc)
    assert err.key == "agents.offsets" and "5 rows, expected 6" in err.problem
    doc["agents"]["offsets"] = [[0, 0]] * 5 + [[0, 0, 1]]
    err = _error(tmp_path, doc)
    assert err.key == "agents.offsets[5]" and "3 columns, expected 2" in err.problem
    del doc["agents"]["offsets"]
    err = _error(tmp_path, doc)
    assert err.key == "agents.offsets" and "one [x, y] per agent" in err.problem


def test_formation_list_and_positions_load(tmp_path):
    doc = _edit("agents.formation", "list")
    offsets = [[i * 0.5, (i % 2) * 0.5] for i in range(6)]
    doc["agents"]["offsets"] = offsets
    del doc["agents"]["start"]
    doc["agents"]["positions"] = [[x - 1.0, y] for x, y in offsets]
    sc = load_scenario(_write(tmp_path, doc))
    np.testing.assert_allclose(sc.formation_offsets(), offsets)
    np.testing.assert_allclose(sc.start_positions(), doc["agents"]["positions"])
    doc["agents"]["positions"] = doc["agents"]["positions"][:4]
    err = _error(tmp_path, doc)
    assert err.key == "agents.positions" and "4 rows, expected 6" in err.problem


def test_asymmetric4_needs_four_agents(tmp_path):
    err = _error(tmp_path, _edit("agents.formation", "asymmetric4"))
    assert err.key == "agents.count" and "4 agents" in err.problem


def test_start_groups_cover_every_agent_once(tmp_path):
    doc = copy.deepcopy(BASE)
    del doc["agents"]["start"]
    doc["agents"]["start_groups"] = [{"agents": [0, 1, 2], "at": [0, 2]}, {"agents": [3, 4], "at": [0, -2]}]
    err = _error(tmp_path, doc)
    assert err.key == "agents.start_groups" and "[5]" in err.problem
    doc["agents"]["start_groups"][1]["agents"] = [2, 3, 4, 5]
    err = _error(tmp_path, doc)
    assert err.key == "agents.start_groups[1].agents" and "already in group 0" in err.problem
    doc["agents"]["start_groups"][1]["agents"] = [3, 4, 9]
    err = _error(tmp_path, doc)
    assert "index 9 >= agents.count 6" in err.problem


def test_obstacle_entries_as_points_or_mappings(tmp_path):
    doc = _edit("obstacles", [[3.0, 0.0], {"at": [4.0, 1.0], "radius": 0.25}])
    doc["obstacle_radius"] = 0.15
    sc = load_scenario(_write(tmp_path, doc))
    assert [(o.at, o.radius) for o in sc.obstacles] == [((3.0, 0.0), 0.15), ((4.0, 1.0), 0.25)]
    err = _error(tmp_path, _edit("obstacles", [{"at": [1, 1], "radius": 0.1, "h": 0.3}]))
    assert err.key == "obstacles[0].h" and "unknown key" in err.problem
    err = _error(tmp_path, _edit("obstacles", [{"radius": 0.1}]))
    assert err.key == "obstacles[0].at" and "required" in err.problem


def test_yaml_syntax_error_and_non_mapping_and_missing_file(tmp_path):
    err = _error(tmp_path, "name: t\nsignal: {target: [1, 2]\n")
    assert err.key == "<root>" and "not valid YAML" in err.problem and "line" in err.problem
    err = _error(tmp_path, "- 1\n- 2\n")
    assert err.key == "<root>" and "expected a mapping" in err.problem
    with pytest.raises(ConfigError) as info:
        load_scenario(tmp_path / "nope.yaml")
    assert str(info.value) == f"{tmp_path / 'nope.yaml'}: <root>: file not found"


def test_configerror_is_one_line():
    e = ConfigError("a.yaml", "sim.dt", "two\nlines   here")
    assert str(e) == "a.yaml: sim.dt: two lines here"
    assert isinstance(e, ValueError) and (e.file, e.key) == ("a.yaml", "sim.dt")


def test_shorthand_normalisation_and_per_axis_radius_of_effect():
    text = yaml.safe_dump(_edit("normalisation", "saturate")) + (
        "safety: {version: 1, boundary: {radius_of_effect: {x: 0.5, y: 0.3}}}\n")
    sc = parse_scenario(text, "mem.yaml")
    assert sc.normalisation.strategy == "saturate"
    assert sc.safety.boundary.radius_of_effect == (0.5, 0.3)
    assert sc.path == "mem.yaml"


def test_every_table1_barrier_name_loads():
    for name in BARRIERS:
        sc = parse_scenario(yaml.safe_dump(_edit("avoidance.barrier", name)))
        assert sc.avoidance.barrier == name


def test_scenario_is_frozen():
    sc = parse_scenario(yaml.safe_dump(BASE))
    with pytest.raises(AttributeError):
        sc.name = "x"  # type: ignore[misc]
    with pytest.raises(AttributeError):
        sc.gains.alpha = 0.0  # type: ignore[misc]
