"""The results-table script rewrites only the block between the README markers."""

from __future__ import annotations

import numpy as np
import pytest

from companion.errors import ConfigError
from companion.scenario import load_scenario
from companion.sim import report


def test_replace_block_touches_only_the_block():
    text = "# T\nintro\n<!-- results:start -->\nold\nrows\n<!-- results:end -->\ntail\n"
    out = report.replace_block(text, "| new |\n")
    assert out == "# T\nintro\n<!-- results:start -->\n| new |\n<!-- results:end -->\ntail\n"
    assert report.replace_block(out, "| new |") == out  # idempotent
    with pytest.raises(ConfigError, match="markers"):
        report.replace_block("no markers", "x", "R.md")


def test_boundary_overshoot_per_agent():
    sc = load_scenario("configs/scenarios/boundary-ellipse.yaml")  # box |x|<=1.3, |y|<=0.5
    p = np.zeros((3, 2, 2))
    p[1, 0] = [1.5, 0.0]  # agent 1: 0.2 m beyond x max
    p[2, 1] = [1.6, 0.9]  # agent 2: (0.3, 0.4) beyond the corner -> 0.5 m
    assert report.boundary_overshoot(sc, [p]) == pytest.approx([0.2, 0.5])


def test_markdown_rows():
    sc = load_scenario("configs/scenarios/lab-1.yaml")
    s = {"trials": 20, "located": 19, "collisions": 0, "keepout_entries": 1,
         "agent_collisions": 0, "median_time_to_locate_s": 11.23, "max_residual_speed_mps": 0.004,
         "eps_m": 0.25}
    md = report.markdown([report.Row(scenario=sc, algorithm=2, summary=s)], command="x")
    assert "| lab-1 | Figure 28 (1) / 29 / 30 / 31 | 2 | 19/20 | 0 | 1 | 0 | 11.2 | 0.004 | 0.25 |" in md


def test_safety_variants_cover_both_versions_with_and_without_lag():
    sc = load_scenario("configs/scenarios/boundary-ellipse-delay700.yaml")
    v = report.safety_variants(sc)
    assert [(s.safety.version, s.dynamics.lag_s) for s in v] == [
        (1, 0.0), (1, report.VARIANT_LAG_S), (2, 0.0), (2, report.VARIANT_LAG_S)]
    assert all(s.dynamics.delay_s == 0.7 and s.safety.boundary.agents == (0,) for s in v)
