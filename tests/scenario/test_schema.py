"""The one schema: every scalar parameter of a scenario is declared once (default, unit, bounds,
key), and the loader, the control core, the defaults, the docs table and the error messages all
come from that declaration."""

from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path

import pytest
import yaml

from companion.control.params import ControlParams, Param, SafetyParams, declared
from companion.errors import ConfigError, ParamError
from companion.limits import LIMITS
from companion.scenario import (DEFAULTS, FALLBACK_TOLERANCE_M, REQUIRED, SCHEMA,
                                convergence_radius_m, parse_scenario, schema_table,
                                success_tolerance_m)

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "configs" / "scenarios" / "README.md"
MINIMAL = {"name": "t", "signal": {"target": [6.0, 0.0]}, "agents": {"count": 4, "start": [0.0, 0.0]}}


def _load(doc: dict):
    return parse_scenario(yaml.safe_dump(doc), "s.yaml")


def _with(key: str, value) -> dict:
    doc = copy.deepcopy(MINIMAL)
    *path, leaf = key.split(".")
    node = doc
    for part in path:
        node = node.setdefault(part, {})
    node[leaf] = value
    return doc


def _layout_default(key: str):
    node = DEFAULTS
    for part in key.split("."):
        node = node[part]
    return node


def test_the_docs_table_is_the_schemas():
    text = README.read_text()
    start, end = "<!-- schema:start -->\n", "<!-- schema:end -->"
    assert start in text and end in text
    assert text[text.index(start) + len(start):text.index(end)] == schema_table(), (
        "configs/scenarios/README.md: regenerate the table with python -m companion.scenario --table")


def test_every_declared_key_has_its_default_in_the_file_layout():
    for key, p in SCHEMA.items():
        assert _layout_default(key) == p.default or (p.default is REQUIRED
                                                     and _layout_default(key) is REQUIRED), key


def test_a_file_that_sets_nothing_flies_the_cores_defaults():
    """Each default is written once: the scenario's empty file gives the core's own defaults."""
    params = _load(MINIMAL).control_params()
    core = ControlParams()
    for name, p in declared(ControlParams).items():
        if p.key is not None:
            assert getattr(params, name) == getattr(core, name), name
    for name, p in declared(SafetyParams).items():
        if p.key is not None:
            assert getattr(params.safety, name) == getattr(core.safety, name), name


def test_normalisation_default_is_the_selective_law_that_flies():
    assert ControlParams().normalisation == "selective"
    assert DEFAULTS["normalisation"]["strategy"] == "selective"
    assert _load(MINIMAL).normalisation.strategy == "selective"


def _bad_value(p: Param):
    """A value just outside the declaration, or of the wrong type."""
    if p.kind == "choice":
        return "nonsense"
    if p.kind == "boolean":
        return "yes"
    if p.kind == "point":
        return [1.0]
    if p.gt is not None:
        return p.gt
    if p.min is not None:
        return p.min - 1
    if p.lt is not None:
        return p.lt
    if p.max is not None:
        return p.max + 1
    if p.limit is not None:
        return LIMITS[p.limit].value * 10
    return "a string"


@pytest.mark.parametrize("key", sorted(SCHEMA))
def test_every_declared_key_is_checked_against_its_declaration(key):
    p = SCHEMA[key]
    with pytest.raises(ConfigError) as e:
        _load(_with(key, _bad_value(p)))
    assert e.value.key == key
    assert e.value.file == "s.yaml"
    with pytest.raises(ParamError) as direct:
        p.check(_bad_value(p), key)
    assert e.value.problem == direct.value.problem  # the message is the declaration's


def test_the_cores_refusal_carries_its_field():
    with pytest.raises(ParamError) as e:
        ControlParams(alpha=-1.0)
    assert e.value.field == "alpha"
    with pytest.raises(ParamError) as e:
        SafetyParams(danger_zone=0.5, safety_radius=0.6)
    assert e.value.field == "safety_radius"


@pytest.mark.parametrize("key, value, field_key", [
    # only the core knows these combinations: the key comes from the field's declaration
    ("avoidance.rho", 5e-5, "avoidance.rho"),
    ("safety.noncollision.safety_radius", 0.8, "safety.noncollision.safety_radius"),
    ("safety.boundary.safety_radius", 0.35, "safety.boundary.safety_radius"),
])
def test_cross_parameter_refusals_name_the_scenario_key(key, value, field_key):
    with pytest.raises(ConfigError) as e:
        _load(_with(key, value))
    assert e.value.key == field_key, str(e.value)


def test_the_table_prints_from_the_command_line():
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "companion.scenario", "--table"], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout
    assert out == schema_table()
    assert "| `gains.alpha` | 1.8 | m/s |" in out


# -- eq 14 and the success tolerance: one rule -----------------------------------------------


def test_eq14_all_to_all():
    # lambda_2 of the complete graph on N nodes is N
    eps = convergence_radius_m(1.8, 5.0, "all_to_all", None, [[0, 0], [1, 0], [0, 1], [1, 1]])
    assert eps == pytest.approx(2 * 1.8 * math.sqrt(4) / (5.0 * 4))


def test_eq14_range_graph_on_a_path():
    # a path of three agents 1 m apart, range 1.5 m: Laplacian eigenvalues 0, 1, 3
    eps = convergence_radius_m(1.0, 2.0, "range", 1.5, [[0, 0], [1, 0], [2, 0]])
    assert eps == pytest.approx(2 * 1.0 * math.sqrt(3) / (2.0 * 1.0))
    assert convergence_radius_m(1.0, 2.0, "range", 0.5, [[0, 0], [1, 0], [2, 0]]) == math.inf


def test_simulator_launcher_and_scenario_agree_on_eps():
    """Eq 14 on the unperturbed starts: the same number whatever the trials' perturbation."""
    from companion.sim.engine import eps_for, setup_from_scenario
    from companion.swarm.summary import eps_for_scenario

    sc = _load({**_with("comms", {"graph": "range", "range_m": 0.85}),
                "sim": {"perturbation": 0.3, "trials": 3}})
    eps = sc.eps_m()
    assert math.isfinite(eps)
    assert eps_for_scenario(sc) == eps
    for seed in (1, 2, 3):
        assert eps_for(setup_from_scenario(sc, seed=seed)) == eps


def test_success_tolerance_rule():
    assert success_tolerance_m(0.3, 0.7) == 0.3
    assert success_tolerance_m(None, 0.7) == 0.7
    assert success_tolerance_m(None, math.inf) == FALLBACK_TOLERANCE_M
    assert success_tolerance_m(None, None) == FALLBACK_TOLERANCE_M
    sc = _load(MINIMAL)
    assert sc.success_tolerance() == sc.eps_m()
    one = _load(_with("agents.count", 1))
    assert one.success_tolerance() == FALLBACK_TOLERANCE_M
    assert any("success.tolerance_m" in w and f"{FALLBACK_TOLERANCE_M:g} m" in w
               for w in one.warnings)
