"""The lab scenarios' obstacle placement rules (DESIGN.md section 3, Figure 28), checked numerically.

A virtual box [-h, h]^2 may be rotated to any angle at detection, so its worst-case reach from
the obstacle point is h*sqrt(2); the barrier is non-zero within sqrt(rho) of the box (z is a
squared distance). The rules:
- no two virtual boxes touch, whatever their rotation;
- no box reaches into a wall's radius of effect (the safety suite and the box would fight);
- no agent sits inside a repulsion region at the start or at rest around the target (else the
  formation gain is switched off at rest and the swarm never settles);
- formation neighbours at rest sit outside the non-collision danger zone (3.6.1.1), and the
  start and rest positions are inside the room, clear of the walls' radius of effect.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.scenario import load_scenario, scenario_files

LAB_FILES = [p for p in scenario_files() if p.stem.startswith("lab-")]
OBSTACLE_LABS = [p for p in LAB_FILES if load_scenario(p).obstacles]

# Shape [16] in units of A0, written out here independently of the control core.
SHAPE_16 = np.array([[1.0, 2.0 / 3.0], [0.5, 1.1], [0.0, 0.0], [-0.5, 0.5]])


def _offsets(sc) -> np.ndarray:
    if sc.agents.formation == "asymmetric4":
        return SHAPE_16 * sc.agents.radius
    n = sc.agents.count
    i = np.arange(1, n + 1)
    return sc.agents.radius * np.c_[np.cos(2 * np.pi * i / n), np.sin(2 * np.pi * i / n)]


def _rest_positions(sc, centre) -> np.ndarray:
    off = _offsets(sc)
    return np.asarray(centre) + off - off.mean(axis=0)


def test_lab_files_exist():
    names = {p.stem for p in LAB_FILES}
    assert {"lab-0", "lab-1", "lab-2", "lab-3", "lab-formation-flight"} <= names
    assert [len(load_scenario(f"configs/scenarios/lab-{k}.yaml").obstacles) for k in range(4)] == [
        0, 1, 2, 3]


@pytest.mark.parametrize("path", OBSTACLE_LABS, ids=lambda p: p.stem)
def test_boxes_never_touch(path):
    sc = load_scenario(path)
    reach = sc.avoidance.h * math.sqrt(2)
    margin = 2 * sc.sim.perturbation * math.sqrt(2)  # both obstacles perturbed, worst case
    pts = sc.obstacle_positions()
    for i in range(len(pts)):
        for j in range(i):
            d = float(np.linalg.norm(pts[i] - pts[j]))
            assert d > 2 * reach + margin, f"obstacles {j} and {i} are {d:.2f} m apart"


@pytest.mark.parametrize("path", OBSTACLE_LABS, ids=lambda p: p.stem)
def test_no_box_reaches_a_wall_radius_of_effect(path):
    sc = load_scenario(path)
    reach = sc.avoidance.h * math.sqrt(2)
    rx, ry = sc.safety.boundary.radius_of_effect
    b = sc.boundary
    margin = sc.sim.perturbation
    for k, (x, y) in enumerate(sc.obstacle_positions()):
        clear = min(x - b.x[0] - rx, b.x[1] - rx - x, y - b.y[0] - ry, b.y[1] - ry - y)
        assert clear > reach + margin, f"obstacle {k}: box reaches within {reach - clear:.2f} m of a wall zone"


@pytest.mark.parametrize("path", OBSTACLE_LABS, ids=lambda p: p.stem)
def test_no_agent_in_a_repulsion_region_at_start_or_rest(path):
    sc = load_scenario(path)
    reach = sc.avoidance.h * math.sqrt(2) + math.sqrt(sc.avoidance.rho)
    margin = sc.sim.perturbation * math.sqrt(2) * 2  # agents and obstacles both perturbed
    for label, pos in (("start", _rest_positions(sc, sc.agents.start)),
                       ("rest", _rest_positions(sc, sc.signal.target))):
        for k, c in enumerate(sc.obstacle_positions()):
            d = np.linalg.norm(pos - c, axis=1)
            assert d.min() > reach + margin, (
                f"{label}: agent {int(d.argmin())} is {d.min():.2f} m from obstacle {k}, "
                f"repulsion reaches {reach:.2f} m (+{margin:.2f} m perturbation)")


@pytest.mark.parametrize("path", LAB_FILES, ids=lambda p: p.stem)
def test_formation_at_rest_is_outside_the_danger_zone_and_inside_the_room(path):
    sc = load_scenario(path)
    assert sc.safety.version == 2, "lab scenarios run the safety suite as flight does"
    assert (sc.boundary.x, sc.boundary.y) == ((0.1, 7.7), (-3.7, -0.5)), "Table 6 room"
    off = _offsets(sc)
    d = np.linalg.norm(off[:, None] - off[None], axis=2)[np.triu_indices(len(off), 1)]
    assert d.min() > sc.safety.noncollision.danger_zone + 0.1, (
        f"closest formation pair {d.min():.2f} m is inside the danger zone")
    rx, ry = sc.safety.boundary.radius_of_effect
    b = sc.boundary
    for label, pos in (("start", _rest_positions(sc, sc.agents.start)),
                       ("rest", _rest_positions(sc, sc.signal.target))):
        inside = ((pos[:, 0] >= b.x[0] + rx) & (pos[:, 0] <= b.x[1] - rx)
                  & (pos[:, 1] >= b.y[0] + ry) & (pos[:, 1] <= b.y[1] - ry))
        if label == "rest" and sc.agents.formation == "rotating_circle":
            continue  # a rotating circle centred at the room centre is squeezed by design (3.3)
        assert inside.all(), f"{label}: agents {np.flatnonzero(~inside).tolist()} in a wall zone"
