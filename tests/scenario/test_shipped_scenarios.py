"""Every shipped scenario loads, says which thesis figure it stands for, and builds the control
core's parameters; the scenario's enumerated names agree with the control core's registries."""

from __future__ import annotations

import numpy as np
import pytest

from companion import scenario as scn
from companion.control import (BARRIER_FUNCTIONS, FORMATION_KINDS, NORMALISATIONS,
                               ControlParams)
from companion.control.params import SAFETY_VERSIONS
from companion.scenario import load_scenario, scenario_files

FILES = scenario_files()

EXPECTED = {  # DESIGN.md section 3 and issue 2 item 5
    "paper-test1", "paper-test2", "paper-test3", "paper-test4", "paper-test5", "paper-test6",
    "alg1-limitation", "lab-0", "lab-1", "lab-2", "lab-3", "lab-formation-flight",
    "boundary-ellipse", "boundary-ellipse-delay700", "three-agents",
    "paper-test1-flight",  # test 1 with the chapter-3 safety suite: what `companion swarm` flies
}


def test_every_design_scenario_is_shipped():
    assert {p.stem for p in FILES} == EXPECTED


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.stem)
def test_loads_names_its_figure_and_builds_params(path):
    sc = load_scenario(path)
    assert sc.name == path.stem
    head = "".join(l for l in path.read_text().splitlines(True) if l.startswith("#"))
    assert "Figure" in head and sc.figure and "Figure" in sc.figure
    for alg in (1, 2):
        p = sc.control_params(alg)
        assert isinstance(p, ControlParams) and p.algorithm == alg
        assert (p.alpha, p.beta, p.kappa, p.h, p.rho, p.mu, p.max_speed) == (
            sc.gains.alpha, sc.gains.beta, sc.avoidance.kappa, sc.avoidance.h, sc.avoidance.rho,
            sc.avoidance.mu, sc.max_speed)
        assert p.safety.version == sc.safety.version
    starts = sc.start_positions()
    assert starts.shape == (sc.agents.count, 2) and np.all(np.isfinite(starts))


def test_table2_gains():
    # Table 2: alpha per test, rho per test, A0 per test; the rest common.
    alpha = {1: 1.8, 2: 1.8, 3: 1.8, 4: 0.5, 5: 1.0, 6: 1.8}
    rho = {1: 0.4, 2: 0.2, 3: 0.4, 4: 0.4, 5: 0.4, 6: 0.2}
    a0 = {1: 0.5, 2: 0.5, 3: 0.5, 4: 0.5, 5: 0.5, 6: 1.0}
    for k in range(1, 7):
        sc = load_scenario(f"configs/scenarios/paper-test{k}.yaml")
        assert (sc.gains.alpha, sc.avoidance.rho, sc.agents.radius) == (alpha[k], rho[k], a0[k])
        assert (sc.memory, sc.gains.beta, sc.avoidance.kappa, sc.avoidance.h, sc.avoidance.mu,
                sc.max_speed) == (5, 5.0, 1.5, 0.4, 0.8, 1.5)
        assert sc.agents.count == 6 and sc.safety.version == 0


def test_test5_sub_swarms_start_apart_and_keep_their_offsets():
    sc = load_scenario("configs/scenarios/paper-test5.yaml")
    p = sc.start_positions()
    np.testing.assert_allclose(p[:3].mean(axis=0), [0.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(p[3:].mean(axis=0), [0.0, -2.0], atol=1e-12)
    off = sc.formation_offsets()
    np.testing.assert_allclose(p[1] - p[0], off[1] - off[0], atol=1e-12)


def test_start_is_the_formation_centroid():
    sc = load_scenario("configs/scenarios/lab-1.yaml")
    np.testing.assert_allclose(sc.start_positions().mean(axis=0), sc.agents.start)


def test_boundary_exemption_per_agent():
    sc = load_scenario("configs/scenarios/boundary-ellipse.yaml")
    assert sc.safety.boundary.agents == (0,)
    per = sc.agent_control_params()
    assert len(per) == 2 and per[0].safety.version == 1
    assert per[0].safety.boundary_margin == (0.5, 0.3)  # 3.2.1.3: avoidance off in |x|<=0.8, |y|<=0.2
    sc7 = load_scenario("configs/scenarios/boundary-ellipse-delay700.yaml")
    assert (sc.dynamics.delay_s, sc7.dynamics.delay_s) == (0.0, 0.7)


def test_names_agree_with_the_control_core():
    assert scn.BARRIERS == tuple(BARRIER_FUNCTIONS)
    assert set(scn.FORMATIONS) == set(FORMATION_KINDS)
    assert set(scn.NORMALISATIONS) == set(NORMALISATIONS)
    assert set(scn.SAFETY_VERSIONS) == set(SAFETY_VERSIONS)
