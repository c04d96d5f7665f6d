"""`companion sim` through a real subprocess: exit codes, one JSON object, plots."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
JSON_KEYS = {"scenario", "algorithm", "trials", "located", "collisions", "keepout_entries",
             "agent_collisions", "median_time_to_locate_s", "max_final_centroid_error_m",
             "min_obstacle_distance_m", "min_agent_separation_m", "eps_m"}


def _sim(*args, timeout=60):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "companion", "sim", *map(str, args)],
                          cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=env)


def test_unusable_scenario_exits_2_with_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    text = (ROOT / "configs/scenarios/paper-test1.yaml").read_text()
    bad.write_text(text.replace("barrier: strongly_scaled_inverse_squared", "barier: scaled_log"))
    r = _sim(bad, "--json")
    assert r.returncode == 2
    assert r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert lines == [f"{bad}: avoidance.barier: unknown key (did you mean 'barrier'?)"]


def test_negative_radius_and_missing_file_exit_2(tmp_path):
    bad = tmp_path / "neg.yaml"
    text = (ROOT / "configs/scenarios/paper-test1.yaml").read_text()
    bad.write_text(text.replace("radius: 0.5", "radius: -0.5"))
    r = _sim(bad)
    assert r.returncode == 2 and "agents.radius" in r.stderr and "negative" in r.stderr
    r = _sim(tmp_path / "missing.yaml")
    assert r.returncode == 2 and "file not found" in r.stderr
    r = _sim("configs/scenarios/paper-test1.yaml", "--trials", "0")
    assert r.returncode == 2 and "--trials" in r.stderr


def test_json_run_prints_exactly_one_object_and_plots(tmp_path):
    out = tmp_path / "p1.png"
    r = _sim("configs/scenarios/paper-test1.yaml", "--trials", "2", "--seed", "3",
             "--duration", "6", "--json", "--plot", out)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)  # exactly one JSON document, nothing else on stdout
    assert isinstance(summary, dict)
    assert JSON_KEYS <= set(summary)
    assert summary["scenario"] == "paper-test1" and summary["algorithm"] == 2
    assert summary["trials"] == 2
    assert 0 <= summary["located"] <= 2 and 0 <= summary["collisions"] <= 2
    assert summary["eps_m"] > 0
    for p in summary["plots"]:
        data = Path(p).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    assert {Path(p).name for p in summary["plots"]} == {
        "p1.png", "p1-centroid.png", "p1-gradient.png"}


def test_human_summary_and_algorithm_override():
    r = _sim("configs/scenarios/lab-1.yaml", "--algorithm", "1", "--trials", "1",
             "--duration", "3")
    assert r.returncode == 0, r.stderr
    assert "lab-1" in r.stdout and "algorithm 1" in r.stdout and "located" in r.stdout


def test_progress_bar_draws_on_stderr(capsys):
    from companion.sim.cli import _ProgressBar

    bar = _ProgressBar("demo", width=10)
    bar(0, 100)
    bar(100, 100)
    bar.close()
    err = capsys.readouterr().err
    assert "demo [##########] 100.0%" in err and err.endswith("\n")


def test_plot_paths():
    from companion.sim.cli import plot_paths

    assert plot_paths("out/a.png") == ("out/a.png", "out/a-centroid.png", "out/a-gradient.png")
    assert plot_paths("b") == ("b.png", "b-centroid.png", "b-gradient.png")


def test_soft_problem_is_a_warning_not_an_error(tmp_path):
    sc = tmp_path / "k.yaml"
    sc.write_text((ROOT / "configs/scenarios/paper-test1.yaml").read_text()
                  .replace("kappa: 1.5", "kappa: 0.9"))
    r = _sim(sc, "--trials", "1", "--duration", "1", "--json")
    assert r.returncode == 0, r.stderr
    (w,) = json.loads(r.stdout)["warnings"]
    assert "kappa 0.9" in w and str(sc) in w
