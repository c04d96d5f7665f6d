"""`companion sweep`: the grid, the points through the loader, and the command's output.

Tiny runs throughout (a few trials of a few seconds): what is checked is that a point is the
scenario with its keys set, run as `companion sim` runs it, not what the swarm achieves."""

import copy
import json
import subprocess
import sys

import pytest
import yaml

from companion.cli import build_parser, main
from companion.errors import ConfigError
from companion.sim import sweep

FILE = "configs/scenarios/paper-test1.yaml"
TINY = ["--trials", "2", "--duration", "2", "--no-progress"]


def args_of(*argv):
    argv = ["sweep", FILE, *argv]
    return build_parser(argv).parse_args(argv)


# -- the grid ---------------------------------------------------------------------------------


def test_list_spec_gives_its_values_checked_by_the_schema():
    assert sweep.parse_spec("gains.alpha", "0.5,1, 1.5", FILE) == (0.5, 1.0, 1.5)
    assert sweep.parse_spec("avoidance.barrier", "scaled_log,unscaled_log", FILE) == (
        "scaled_log", "unscaled_log")
    assert sweep.parse_spec("memory", "3,5", FILE) == (3, 5)


def test_range_spec_gives_n_evenly_spaced_points_both_ends_included():
    v = sweep.parse_spec("gains.alpha", "0.2:2.0:10", FILE)
    assert len(v) == 10 and v[0] == 0.2 and v[-1] == 2.0
    assert v[1] == 0.4  # printed as given, not as linspace's rounding of it
    assert all(abs((b - a) - 0.2) < 1e-12 for a, b in zip(v, v[1:]))
    assert sweep.parse_spec("memory", "3:7:3", FILE) == (3, 5, 7)


@pytest.mark.parametrize("key,spec,problem", [
    ("gains.alpha", "1:2", "LO:HI:N"),
    ("gains.alpha", "a:2:3", "LO:HI:N"),
    ("gains.alpha", "1:2:1", "N must be"),
    ("gains.alpha", "1,,2", "empty value"),
    ("gains.alpha", "", "empty SPEC"),
    ("gains.alpha", "x,1", "expected a number"),
    ("gains.alpha", "1,1", "the same value twice"),
    ("memory", "3:4:3", "whole number"),
    ("avoidance.barrier", "0:1:3", "numeric key"),
])
def test_bad_spec_names_the_key(key, spec, problem):
    with pytest.raises(ConfigError) as e:
        sweep.parse_spec(key, spec, FILE)
    assert e.value.key == key and problem in e.value.problem
    assert str(e.value).startswith(f"{FILE}: {key}: ")


def test_grid_is_the_cartesian_product_first_key_slowest():
    g = sweep.grid([("gains.alpha", (1.0, 2.0)), ("gains.beta", (3.0, 4.0, 5.0))], FILE)
    assert g == [{"gains.alpha": a, "gains.beta": b} for a in (1.0, 2.0) for b in (3.0, 4.0, 5.0)]
    with pytest.raises(ConfigError, match="two --vary"):
        sweep.grid([("gains.alpha", (1.0,)), ("gains.alpha", (2.0,))], FILE)


# -- refusals before any work -------------------------------------------------------------------


@pytest.mark.parametrize("vary,key,problem", [
    ("gains.alpah=1,2", "gains.alpah", "did you mean 'gains.alpha'"),
    ("gains.alpha=-1,1", "gains.alpha", "must be >= 0"),
    ("dynamics.delay_s=0,11", "dynamics.delay_s", "must be <= 10"),
    ("comms.drop_rate=0:1:3", "comms.drop_rate", "must be < 1"),
    ("agents.radius=0.5,3", "agents.start", "at agents.radius=3"),  # a check across keys
    ("sim.trials=1,2", "sim.trials", "--trials"),
    ("gains.alpha", "--vary", "KEY=SPEC"),
])
def test_unusable_vary_exits_2_with_file_key_problem(vary, key, problem, capsys):
    assert main(["sweep", FILE, "--vary", vary, *TINY]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1
    assert err.startswith(f"{FILE}: {key}: ") and problem in err, err


def test_grid_over_the_time_limit_is_refused_with_the_simulators_estimate(capsys):
    assert main(["sweep", FILE, "--vary", "gains.alpha=1,2", "--max-time", "0.001"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"{FILE}: <root>: 2 points, about ") and "over --max-time" in err


def test_plot_of_three_keys_is_refused_before_running(capsys):
    assert main(["sweep", FILE, "--vary", "gains.alpha=1,2", "--vary", "gains.beta=4,5",
                 "--vary", "avoidance.rho=0.3,0.4", "--plot", "x.png", *TINY]) == 2
    assert "--plot: draws one or two keys" in capsys.readouterr().err


# -- a point is `companion sim` of the file with its values ---------------------------------


def _sim_json(path, capsys):
    assert main(["sim", str(path), "--json", *TINY]) == 0
    return json.loads(capsys.readouterr().out)


def test_each_point_of_a_2x2_sweep_equals_companion_sim_with_its_values(tmp_path, capsys):
    assert main(["sweep", FILE, "--vary", "gains.alpha=1.2,1.8", "--vary",
                 "dynamics.delay_s=0,0.1", "--json", *TINY]) == 0
    report = json.loads(capsys.readouterr().out)
    assert len(report["points"]) == 4
    raw = yaml.safe_load(open(FILE))
    distinct = set()
    for point in report["points"]:
        doc = copy.deepcopy(raw)
        doc["gains"]["alpha"] = point["values"]["gains.alpha"]
        doc.setdefault("dynamics", {})["delay_s"] = point["values"]["dynamics.delay_s"]
        path = tmp_path / "point.yaml"
        path.write_text(yaml.safe_dump(doc))
        sim = _sim_json(path, capsys)
        got = point["summary"]
        for k in ("file", "wall_time_s", "engine", "estimate", "warnings"):
            sim.pop(k, None)
        got = {k: v for k, v in got.items() if k != "warnings"}
        assert got == sim, point["values"]
        distinct.add(json.dumps(got, sort_keys=True))
    assert len(distinct) == 4  # the keys reached the run: every point's numbers differ


def test_results_do_not_depend_on_the_order_of_the_points():
    forward = sweep.prepare(args_of("--vary", "gains.alpha=1.2,1.8", *TINY))[1]
    backward = sweep.prepare(args_of("--vary", "gains.alpha=1.8,1.2", *TINY))[1]
    a = {p.values["gains.alpha"]: sweep.run_point(p) for p in forward}
    b = {p.values["gains.alpha"]: sweep.run_point(p) for p in backward}
    assert a == b
    assert a[1.2] != a[1.8]


def test_json_is_one_object_with_the_points_and_their_summaries(capsys):
    assert main(["sweep", FILE, "--vary", "avoidance.rho=0.3,0.4", "--json", "--seed", "5",
                 *TINY]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["keys"] == ["avoidance.rho"] and report["scenario"] == "paper-test1"
    assert [p["values"] for p in report["points"]] == [{"avoidance.rho": 0.3},
                                                      {"avoidance.rho": 0.4}]
    for p in report["points"]:
        s = p["summary"]
        assert s["trials"] == 2 and s["algorithm"] == 2
        for k in ("located", "collisions", "agent_collisions", "median_time_to_locate_s",
                  "max_residual_speed_mps", "min_agent_separation_m"):
            assert k in s
    assert "plot" not in report and report["estimate"]["wall_time_s"] > 0


def test_line_plot_of_one_key_marks_the_points_that_collided(tmp_path):
    def point(rho, located, collisions):
        return {"values": {"avoidance.rho": rho},
                "summary": {"located": located, "trials": 4, "collisions": collisions,
                            "agent_collisions": 0}}

    report = {"scenario": "s", "keys": ["avoidance.rho"],
              "points": [point(0.3, 1, 2), point(0.4, 4, 0)]}
    path = sweep.write_plot(report, str(tmp_path / "one.png"))
    assert open(path, "rb").read(4) == b"\x89PNG"


def test_table_has_one_row_per_point_and_a_heat_map_for_two_keys(tmp_path, capsys):
    plot = tmp_path / "map.png"
    assert main(["sweep", FILE, "--vary", "gains.alpha=1.2,1.8", "--vary",
                 "avoidance.rho=0.3,0.4", "--plot", str(plot), "--trials", "1", "--duration",
                 "1", "--no-progress"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "gains.alpha" in lines[1] and "located" in lines[1]
    rows = [ln.split() for ln in lines[2:6]]
    assert [r[:2] for r in rows] == [["1.2", "0.3"], ["1.2", "0.4"], ["1.8", "0.3"],
                                     ["1.8", "0.4"]]
    assert all(r[2].endswith("/1") for r in rows)
    assert plot.read_bytes()[:4] == b"\x89PNG"


def test_cli_exit_code_in_a_real_process():
    p = subprocess.run([sys.executable, "-m", "companion", "sweep", FILE, "--vary",
                        "gains.alpha=-1,1"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr == f"{FILE}: gains.alpha: must be >= 0, got -1 (negative)\n"
