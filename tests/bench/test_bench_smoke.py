"""Smoke test of the benchmark suite: it runs end to end and writes well-formed results.

No timing assertions (these are benchmarks, the machine is shared): only that the suite runs,
that the JSON has the documented shape, that every number is finite and carries a unit, and
that the README table is rendered from it. `--quick` keeps the run to seconds.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.bench.readme import END, START, render_table, rewrite_readme
from companion.bench.results import BenchmarkResult, Measurement, Target, judge

REPO = Path(__file__).resolve().parents[2]
STATS = ("median", "mean", "min", "max", "p5", "p25", "p50", "p75", "p90", "p99")


def _check_numbers_finite(obj, where="results"):
    if isinstance(obj, float):
        assert math.isfinite(obj), f"{where} is not finite"
    elif isinstance(obj, dict):
        for k, v in obj.items():
            _check_numbers_finite(v, f"{where}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            _check_numbers_finite(v, f"{where}[{i}]")


@pytest.fixture(scope="module")
def quick_results(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "results.json"
    readme = out.parent / "README.md"
    readme.write_text(f"# x\n\nbefore\n{START}\nold table\n{END}\nafter\n")
    proc = subprocess.run(
        [sys.executable, "-m", "companion", "bench", "--quick", "--no-profile", "--quiet",
         "--output", str(out), "--readme", str(readme),
         "--only", "control_tick", "batched_sim", "mesh_traffic"],
        capture_output=True, text=True, timeout=120, cwd=REPO,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(out.read_text()), readme.read_text()


def test_quick_run_writes_documented_shape(quick_results):
    results, _ = quick_results
    assert results["schema"] == 1 and results["quick"] is True
    machine = results["machine"]
    for key in ("cpu_model", "cores", "python", "numpy", "date_utc"):
        assert machine[key], key
    assert set(results["benchmarks"]) == {"control_tick", "batched_sim", "mesh_traffic"}
    for name, bench in results["benchmarks"].items():
        # every piece these three measure has landed: a skip now means a broken import
        assert bench["status"] == "ok", (name, bench["reason"], bench.get("notes"))
        for key, m in bench["measurements"].items():
            assert m["unit"], f"{key} has no unit"
            assert m["n"] >= 1
            for stat in STATS:
                assert isinstance(m[stat], float), f"{key}.{stat} missing or not a number"
            assert m["min"] <= m["median"] <= m["max"]
        for t in bench["targets"]:
            assert t["op"] in ("<=", ">=") and t["verdict"]
            if t["measured"] is not None:
                assert t["met"] in (True, False)
    _check_numbers_finite(results)


def test_measured_benchmarks_have_numbers(quick_results):
    results, _ = quick_results
    for name, bench in results["benchmarks"].items():
        if bench["status"] == "ok":
            assert bench["measurements"], f"{name} ran but measured nothing"


def test_readme_block_rewritten_and_nothing_else(quick_results):
    results, readme = quick_results
    assert readme.startswith("# x\n\nbefore\n" + START + "\n")
    assert readme.endswith(END + "\nafter\n")
    assert "old table" not in readme
    assert "| Benchmark | Measured | Target | Result |" in readme
    assert render_table(results).strip() in readme


def test_judge_says_by_how_much_a_target_is_missed():
    m = Measurement.of("tick", "us", [60.0, 62.0, 58.0])
    missed = judge(Target("tick", "tick", "median", "<=", 50.0, "us"), {"tick": m})
    assert missed.met is False and missed.measured == 60.0
    assert missed.verdict.startswith("missed by 10.0 us (20 %)")
    met = judge(Target("rate", "tick", "median", ">=", 30.0, "us"), {"tick": m})
    assert met.met is True and "2x" in met.verdict
    absent = judge(Target("x", "nope", "median", "<=", 1.0, "us"), {}, "piece not landed")
    assert absent.met is None and "piece not landed" in absent.verdict


def test_percentiles_are_over_the_samples():
    m = Measurement.of("x", "ms", range(1, 101))
    assert m.stat("median") == 50.5
    assert m.stat("p99") == pytest.approx(99.01)
    assert m.to_json()["p90"] == pytest.approx(90.1)


def test_rewrite_readme_without_markers_leaves_file_alone(tmp_path):
    p = tmp_path / "README.md"
    p.write_text("no markers here\n")
    assert rewrite_readme(p, "table") is False
    assert p.read_text() == "no markers here\n"


def test_skipped_benchmark_still_lists_its_targets():
    r = BenchmarkResult("x", "skipped", "piece not landed", targets=[Target("t", "k", "median", "<=", 1.0, "us")])
    out = r.to_json()
    assert out["targets"][0]["met"] is None
    assert "piece not landed" in out["targets"][0]["verdict"]


# ---- the SITL flight benchmark's analysis, on made-up records (the flight itself is too slow
# ---- for a smoke test: `scripts/bench --quick` flies two agents)

def _flight_with_ticks():
    from companion.bench.flight import Flight

    fl = Flight(agents=2, window_s=1.0)
    period = 0.05
    for aid in (1, 2):
        rows = []
        for k in range(100):
            late = aid == 2 and k == 50
            rows.append({"t": 1.0 + k * period, "agent": aid, "action": "FLY",
                         "pose_age_s": 0.010, "compute_s": 0.001, "neighbour_age_s": 0.020,
                         "loop_dt_s": 0.09 if late else period, "overruns": 1 if (aid == 2 and k >= 50) else 0})
        rows.append({"t": 0.2, "agent": aid, "action": "FLY", "pose_age_s": 9.0, "compute_s": 9.0,
                     "neighbour_age_s": 9.0, "loop_dt_s": 9.0, "overruns": 0})  # before skip_s: ignored
        fl.ticks[aid] = rows
    return fl


def test_flight_latency_and_missed_deadlines_from_records():
    from companion.bench.flight import missed_fraction, tick_arrays

    fl = _flight_with_ticks()
    a = tick_arrays(fl, skip_s=1.0)
    assert a["pose_age_s"].size == 200
    assert float((a["pose_age_s"] + a["compute_s"]).max()) == pytest.approx(0.011)
    late, overruns, ticks = missed_fraction(fl, skip_s=1.0)
    assert ticks == 200 and late == pytest.approx(1 / 200) and overruns == pytest.approx(1 / 200)


def test_pose_to_setpoint_is_the_measured_span_when_the_record_has_it():
    """An event-driven agent records pose receipt -> setpoint handed to MAVSDK itself; the bench
    uses that, and judges lateness from when each tick was due, not from its interval (a tick
    that waits for a late pose is not a missed deadline of ours)."""
    from companion.bench.flight import missed_fraction, tick_arrays

    fl = _flight_with_ticks()
    for aid, rows in fl.ticks.items():
        for k, r in enumerate(rows):
            r.update(pose_to_setpoint_s=0.0015, trigger="deadline" if k == 3 else "pose",
                     late_s=0.03 if (aid == 1 and k == 10) else 0.0, pose_fresh=not (aid == 1 and k == 3))
        rows[3]["pose_to_setpoint_s"] = 0.07     # agent 1 reuses its pose there: not a new latency
    a = tick_arrays(fl, skip_s=1.0)
    assert a["pose_to_setpoint_s"].size == 199 and a["pose_to_setpoint_s"].max() == pytest.approx(0.07)
    assert np.allclose(np.sort(a["pose_to_setpoint_s"])[:-1], 0.0015)   # agent 2's fresh one at k=3 counts
    assert a["on_deadline"].sum() == 2
    late, _overruns, ticks = missed_fraction(fl, skip_s=1.0)
    assert ticks == 200 and late == pytest.approx(1 / 200)   # agent 1's late start; agent 2's long interval is not


def test_startup_excludes_the_wait_for_start():
    from companion.bench.flight import startup_times

    fl = _flight_with_ticks()
    fl.start_cmd_wall = 110.0
    for aid in (1, 2):
        fl.started_wall[f"agent-{aid}"] = 100.0
        fl.events[aid] = [(102.0, "ready: waiting for `companion mission start`"),
                          (115.0, "offboard: flying the control law")]
    # 2 s to ready, 8 s waiting for the others, 5 s to offboard: 7 s of its own
    assert startup_times(fl) == [pytest.approx(7.0), pytest.approx(7.0)]


def test_pyspy_collapsed_stacks_summarised_by_own_and_inclusive_time():
    from companion.bench.flight import summarise_collapsed

    text = "main;loop;step 30\nmain;loop;send 10\nmain;idle 60\n"
    lines = summarise_collapsed(text, top=3)
    assert lines[0].startswith("-- py-spy: 100 samples")
    assert "60.0 %  idle" in lines[1]
    assert any("40.0 %  loop" in ln for ln in lines)
