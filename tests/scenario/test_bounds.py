"""Hostile and mistaken scenario files: every number that means memory or time is bounded,
YAML cannot expand, and `companion sim` refuses a run it cannot afford before it starts.

Each refusal is exit 2 with one line FILE: KEY: PROBLEM, from a load that takes well under a
second, in a process whose address space is capped so that a blow-up fails the test.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import pytest
import yaml

from companion.errors import ConfigError
from companion.limits import LIMITS, MAX_FILE_BYTES, MAX_YAML_NODES, load_yaml
from companion.scenario import load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[2]
PAPER1 = ROOT / "configs" / "scenarios" / "paper-test1.yaml"
MEMORY_CAP = 1 << 30  # address space of the child: a loader that grows fails here
MINIMAL = "name: t\nsignal: {target: [6.0, 0.0]}\nagents: {count: 4, start: [0.0, 0.0]}\n"


def _capped():
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_CAP, MEMORY_CAP))


def _sim(*args, timeout=8):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "companion", "sim", "--no-progress", *map(str, args)],
                       cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=env,
                       preexec_fn=_capped)
    return r, time.monotonic() - t0


def _refused(path, key, *args, words=()):
    """exit 2, one line naming the file and the key, from a load under a second, in bounded
    memory (the child's address space is capped)."""
    t0 = time.perf_counter()
    try:
        load_scenario(path)
        load_s = None
    except ConfigError:
        load_s = time.perf_counter() - t0
    r, wall = _sim(path, *args)
    assert r.returncode == 2, (r.returncode, r.stderr[-500:])
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr[-500:]
    assert lines[0].startswith(f"{path}: {key}: "), lines[0]
    for w in words:
        assert w in lines[0], lines[0]
    if load_s is not None:  # refused by the loader itself (not by the run's estimate)
        assert load_s < 1.0
    assert wall < 5.0  # interpreter and numpy start-up included, on a busy machine
    return lines[0]


def _file(tmp_path, text, name="s.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _paper1(tmp_path, old, new):
    text = PAPER1.read_text()
    assert old in text
    return _file(tmp_path, text.replace(old, new, 1))


# -- the cases of "Why" ------------------------------------------------------------------------

def test_ten_million_agents_refused_at_load(tmp_path):
    p = _file(tmp_path, MINIMAL.replace("count: 4", "count: 10000000"))
    _refused(p, "agents.count", words=["<= 1024"])


def test_ten_thousand_agents_refused_at_load(tmp_path):
    p = _file(tmp_path, MINIMAL.replace("count: 4", "count: 10000"))
    _refused(p, "agents.count")


def test_a_billion_trials_in_the_file_and_on_the_command_line(tmp_path):
    p = _file(tmp_path, MINIMAL + "sim: {trials: 1000000000}\n")
    _refused(p, "sim.trials", words=[str(LIMITS["trials"].value)])
    _refused(PAPER1, "--trials", "--trials", "1000000000")


@pytest.mark.parametrize("sim", ["{duration: 1.0e+9}", "{dt: 1.0e-9}", "{dt: 1.0e-6, duration: 60}"])
def test_durations_of_too_many_steps_refused(tmp_path, sim):
    p = _file(tmp_path, MINIMAL + f"sim: {sim}\n")
    _refused(p, "sim.duration", words=["steps"])


def test_duration_override_of_too_many_steps_refused():
    _refused(PAPER1, "--duration", "--duration", "1e9", words=["steps"])


def test_alias_bomb_in_description_refused_fast(tmp_path):
    lines = ["description:", "  a0: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    lines += [f"  a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 10)]
    p = _file(tmp_path, MINIMAL + "\n".join(lines) + "\n")
    _refused(p, "<root>", words=["expands to more than"])


def test_alias_bomb_at_top_level_refused(tmp_path):
    lines = ["a0: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 10)]
    _refused(_file(tmp_path, MINIMAL + "\n".join(lines) + "\n"), "<root>")


def test_description_must_be_a_string(tmp_path):
    p = _file(tmp_path, MINIMAL + "description: [1, 2, 3]\n")
    _refused(p, "description", words=["expected a string"])
    p = _file(tmp_path, MINIMAL + "description: " + "x" * 20000 + "\n")
    _refused(p, "description", words=["characters"])


@pytest.mark.parametrize("old, new, key", [
    ("radius: 0.5", "radius: 1.0e+300", "agents.radius"),
    ("target: [6.0, 0.0]", "target: [1.0e+300, 0.0]", "signal.target[0]"),
    ("alpha: 1.8", "alpha: 1.0e+300", "gains.alpha"),
    ("max_speed: 1.5", "max_speed: 1.0e+300", "max_speed"),
    ("kappa: 1.5", "kappa: 1.0e+300", "avoidance.kappa"),
])
def test_finite_but_overflowing_numbers_refused(tmp_path, old, new, key):
    _refused(_paper1(tmp_path, old, new), key, words=["1e+300"])


def test_one_agent_warns_what_it_cannot_do(tmp_path):
    p = _file(tmp_path, MINIMAL.replace("count: 4", "count: 1") + "sim: {trials: 1, duration: 0.5}\n")
    sc = load_scenario(p)
    assert any("agents.count" in w and "holds its place" in w for w in sc.warnings)
    assert any("success.tolerance_m" in w and "0.5 m" in w for w in sc.warnings)
    r, _ = _sim(p)
    assert r.returncode == 0, r.stderr
    assert f"warning: {p}: agents.count: one agent" in r.stderr
    assert f"warning: {p}: success.tolerance_m:" in r.stderr
    r = subprocess.run([sys.executable, "-m", "companion.scenario", str(p)], cwd=ROOT,
                       capture_output=True, text=True, timeout=20)
    assert r.returncode == 0 and "one agent" in r.stderr


def test_one_agent_with_a_tolerance_does_not_warn_about_it(tmp_path):
    p = _file(tmp_path, MINIMAL.replace("count: 4", "count: 1") + "success: {tolerance_m: 0.2}\n")
    warnings = load_scenario(p).warnings
    assert len(warnings) == 1 and "agents.count" in warnings[0]


def test_two_agents_warn_rank_one(tmp_path):
    sc = load_scenario(_file(tmp_path, MINIMAL.replace("count: 4", "count: 2")))
    assert len(sc.warnings) == 1 and "two agents" in sc.warnings[0] and "rank 1" in sc.warnings[0]
    sc = load_scenario(_file(tmp_path, MINIMAL.replace("count: 4", "count: 2") + "memory: 0\n"))
    assert "never valid" in sc.warnings[0]


def test_collinear_start_warns(tmp_path):
    text = ("name: t\nsignal: {target: [6.0, 0.0]}\n"
            "agents: {count: 3, positions: [[0, 0], [0.5, 0.5], [1, 1]]}\n")
    sc = load_scenario(_file(tmp_path, text))
    assert len(sc.warnings) == 1 and "agents.positions" in sc.warnings[0]
    assert "one line" in sc.warnings[0]
    r, _ = _sim(_file(tmp_path, text + "sim: {trials: 1, duration: 0.5}\n", "c.yaml"), "--json")
    assert r.returncode == 0 and "one line" in r.stdout  # in the JSON's warnings, not on stderr


def test_a_proper_swarm_has_no_warnings():
    assert load_scenario(PAPER1).warnings == ()


# -- what must stay right ----------------------------------------------------------------------

@pytest.mark.parametrize("text, key", [
    (MINIMAL.replace("count: 4", "count: four"), "agents.count"),
    (MINIMAL.replace("count: 4", "count: 4") + "max_speed: .nan\n", "max_speed"),
    (MINIMAL + "max_speed: .inf\n", "max_speed"),
    (MINIMAL + "sim: {dt: -0.02}\n", "sim.dt"),
    ("", "<root>"),
])
def test_wrong_values_and_empty_files_still_fast(tmp_path, text, key):
    p = _file(tmp_path, text)
    t0 = time.perf_counter()
    with pytest.raises(ConfigError) as e:
        load_scenario(p)
    assert time.perf_counter() - t0 < 0.5
    assert e.value.key == key and str(e.value).startswith(f"{p}: {key}: ")
    _refused(p, key)


def test_binary_file_and_directory_still_fast(tmp_path):
    b = tmp_path / "b.yaml"
    b.write_bytes(bytes(range(256)) * 4)
    for p in (b, tmp_path):
        t0 = time.perf_counter()
        with pytest.raises(ConfigError) as e:
            load_scenario(p)
        assert time.perf_counter() - t0 < 0.5 and e.value.key == "<root>"
        _refused(p, "<root>")


# -- the estimate before a run -----------------------------------------------------------------

def test_run_over_the_memory_limit_refused_with_the_estimate():
    line = _refused(PAPER1, "<root>", "--trials", "100000", "--max-memory", "1G",
                    words=["about", "GiB", "over --max-memory 1 GiB"])
    assert "100000 trials" in line


def test_run_over_the_time_limit_refused_with_the_estimate(tmp_path):
    p = _file(tmp_path, MINIMAL.replace("count: 4", "count: 1000").replace(
        "start: [0.0, 0.0]", "start: [0.0, 0.0], radius: 40"))
    _refused(p, "<root>", words=["1000 agents", "over --max-time"])
    _refused(PAPER1, "<root>", "--max-time", "1", words=["over --max-time"])


@pytest.mark.parametrize("value", ["lots", "--max-memory=-4G", "0"])
def test_bad_max_memory_refused(value):
    args = (value,) if value.startswith("--") else ("--max-memory", value)
    _refused(PAPER1, "--max-memory", *args)


def test_estimate_covers_a_measured_run():
    """The estimate is above what a small run really allocates, and not absurdly so."""
    from companion.sim.budget import estimate
    from companion.sim.engine import simulate

    doc = yaml.safe_load(MINIMAL)
    doc["agents"].update(count=24, radius=1.5)
    doc["sim"] = {"trials": 6, "duration": 0.2}
    sc = parse_scenario(yaml.safe_dump(doc))
    est = estimate(sc, trials=6, steps=10)
    tracemalloc.start()
    try:
        simulate(sc)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak <= est.bytes <= 20 * peak, (peak, est)


def test_estimate_grows_with_agents_squared_and_trials():
    from companion.sim.budget import estimate

    def est(n, t):
        doc = yaml.safe_load(MINIMAL)
        doc["agents"].update(count=n, radius=0.1 * n)
        return estimate(parse_scenario(yaml.safe_dump(doc)), trials=t, steps=3000)

    assert est(400, 10).parts["pairs x trials"] > 3.9 * est(200, 10).parts["pairs x trials"]
    assert est(100, 40).parts["agents x trials"] == pytest.approx(4 * est(100, 10).parts["agents x trials"])


# -- cases of our own --------------------------------------------------------------------------

def test_deep_nesting_refused(tmp_path):
    p = _file(tmp_path, MINIMAL + "description: " + "[" * 5000 + "]" * 5000 + "\n")
    _refused(p, "<root>", words=["nest"])


def test_recursive_alias_refused(tmp_path):
    _refused(_file(tmp_path, MINIMAL + "description: &a [*a]\n"), "<root>", words=["own enclosing"])


def test_integers_of_thousands_of_digits(tmp_path):
    _refused(_file(tmp_path, MINIMAL + "memory: " + "9" * 5000 + "\n"), "<root>")
    p = _file(tmp_path, MINIMAL.replace("start: [0.0, 0.0]", "start: [0.0, 0.0], radius: " + "9" * 400))
    _refused(p, "agents.radius", words=["400 digits"])


def test_file_over_the_size_limit_refused(tmp_path):
    p = _file(tmp_path, MINIMAL + "#" * (MAX_FILE_BYTES + 10) + "\n")
    _refused(p, "<root>", words=["larger than"])


@pytest.mark.skipif(not Path("/dev/zero").exists(), reason="no /dev/zero")
def test_a_file_that_never_ends_is_refused():
    _refused("/dev/zero", "<root>")


def test_too_many_obstacles_and_memory_depth(tmp_path):
    obstacles = "obstacles: [" + ", ".join(f"[{100 + i}, 50]" for i in range(2000)) + "]\n"
    _refused(_file(tmp_path, MINIMAL + obstacles), "obstacles", words=["2000 obstacles"])
    _refused(_file(tmp_path, MINIMAL + "memory: 100000\n", "m.yaml"), "memory")


def test_every_limit_reached_still_loads_fast(tmp_path):
    """1024 agents at explicit positions among 1024 obstacles given as mappings, every agent
    exempt from boundary avoidance listed: the file stays under the YAML and size limits and
    the loader's checks across agents and obstacles stay well under a second (vectorised)."""
    n = int(LIMITS["agents"].value)
    m = int(LIMITS["obstacles"].value)
    obstacles = "obstacles: [" + ", ".join(f"{{at: [{500 + (i % 32) * 2}, {500 + (i // 32) * 2}], "
                                           "radius: 0.1}" for i in range(m)) + "]\n"
    positions = "[" + ", ".join(f"[{(i % 32) * 0.5}, {(i // 32) * 0.5}]" for i in range(n)) + "]"
    text = ("name: t\nsignal: {target: [60.0, 0.0]}\n"
            f"agents: {{count: {n}, positions: {positions}}}\n" + obstacles
            + "boundary: {x: [-1000, 1000], y: [-1000, 1000]}\n"
            + "safety: {version: 2, boundary: {agents: [" + ", ".join(map(str, range(n))) + "]}}\n")
    p = _file(tmp_path, text)
    assert p.stat().st_size < MAX_FILE_BYTES
    t0 = time.perf_counter()
    sc = load_scenario(p)
    assert time.perf_counter() - t0 < 1.0
    assert sc.agents.count == n and len(sc.obstacles) == m and sc.warnings == ()


@pytest.mark.parametrize("section, key", [
    ("dynamics: {sensing_delay_s: 1.0e+9}", "dynamics.sensing_delay_s"),
    ("dynamics: {jitter_s: 1.0e+9}", "dynamics.jitter_s"),
    ("comms: {delay_steps: 1000000}", "comms.delay_steps"),
    ("compensation: {prior_delay_s: 1.0e+9}", "compensation.prior_delay_s"),
    ("compensation: {braking_decel: 1.0e+300}", "compensation.braking_decel"),
    ("reference: {semi_axes: [1, 1], period_s: 1.0e+300}", "reference.period_s"),
    ("comms: {graph: range, range_m: 1.0e+300}", "comms.range_m"),
])
def test_delay_and_compensation_keys_bounded(tmp_path, section, key):
    _refused(_file(tmp_path, MINIMAL + section + "\n"), key)


def test_long_values_are_cut_in_the_message(tmp_path):
    p = _file(tmp_path, MINIMAL + "max_speed: '" + "x" * 5000 + "'\n")
    with pytest.raises(ConfigError) as e:
        load_scenario(p)
    assert e.value.key == "max_speed" and len(str(e.value)) < 300


def test_aliases_of_shared_values_still_load():
    """yaml.safe_dump writes an alias for a value used twice; a small one loads as before."""
    pt = [0.0, 0.0]
    doc = yaml.safe_load(MINIMAL)
    doc["agents"]["start"] = pt
    doc["agents"]["center"] = None
    doc["obstacles"] = [[3.0, 3.0]]
    doc["reference"] = {"semi_axes": [1, 1], "center": pt}
    text = yaml.safe_dump(doc)
    assert "*id" in text
    assert parse_scenario(text).agents.start == (0.0, 0.0)
    assert load_yaml("a: &x 1\nb: *x\n") == {"a": 1, "b": 1}
    with pytest.raises(yaml.YAMLError):
        load_yaml("a: &x [" + ", ".join(["0"] * 1000) + "]\nb: [" + ", ".join(["*x"] * 200) + "]\n")
    assert MAX_YAML_NODES < 1000 * 200
    assert MAX_YAML_NODES >= 16_000  # a scenario at every limit


EXTREME = """name: extreme
signal: {kind: KIND, target: [10000, -10000], P: [[1000000, 0], [0, 1000000]],
         amplitude: 1000000, width_m: 10000, noise_std: 1000000}
agents: {count: 6, start: [-10000, 10000], radius: 10000}
obstacles: [[0, 0]]
gains: {alpha: 10000, beta: 10000}
max_speed: 1000
avoidance: {kappa: 10000, h: 10000, rho: 1.0e+8}
sim: {trials: 2, duration: 2}
"""


@pytest.mark.parametrize("kind", ["quadratic", "gaussian", "inverse_square"])
@pytest.mark.parametrize("algorithm", ["1", "2"])
def test_values_at_the_limits_stay_finite(tmp_path, kind, algorithm):
    """Every size and gain at its limit: the run raises no overflow or invalid-value warning
    (they are errors here) and prints finite metrics."""
    import json

    p = _file(tmp_path, EXTREME.replace("KIND", kind))
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-W", "error::RuntimeWarning", "-m", "companion", "sim",
                        str(p), "--json", "--no-progress", "--algorithm", algorithm],
                       cwd=ROOT, capture_output=True, text=True, timeout=30, env=env,
                       preexec_fn=_capped)
    assert r.returncode == 0, r.stderr[-800:]
    s = json.loads(r.stdout)
    assert s["max_final_centroid_error_m"] is not None and s["eps_m"] is not None


def test_collinear_list_formation_warns_on_its_offsets(tmp_path):
    text = ("name: t\nsignal: {target: [6.0, 0.0]}\n"
            "agents: {count: 4, formation: list, start: [0, 0],\n"
            "         offsets: [[0, 0], [0.5, 0], [1, 0], [1.5, 0]]}\n")
    (w,) = load_scenario(_file(tmp_path, text)).warnings
    assert ": agents.offsets: the 4 agents start on one line" in w


def test_long_delay_rings_at_a_fine_dt_are_in_the_estimate(tmp_path):
    """A delay of seconds at a dt of a tenth of a millisecond is a ring of a hundred thousand
    steps per agent and trial: the estimate sees it and the run is refused before it starts."""
    p = _file(tmp_path, MINIMAL + "dynamics: {delay_s: 10, jitter_s: 10}\n"
                                  "sim: {dt: 0.0001, duration: 1, trials: 100}\n")
    _refused(p, "<root>", "--max-memory", "512M", words=["over --max-memory"])


def test_the_pure_python_parser_has_the_same_limits(monkeypatch):
    """Without libyaml the same event walk refuses the same documents."""
    import companion.limits as limits

    monkeypatch.setattr(limits, "_Loader", yaml.SafeLoader)
    lines = ["a0: &a0 [l, l, l, l, l, l, l, l, l]"]
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 6)]
    for text, words in [("\n".join(lines), "expands to more than"),
                        ("a: &x [*x]", "own enclosing"),
                        ("a: " + "[" * 100 + "]" * 100, "nested deeper")]:
        with pytest.raises(yaml.YAMLError, match=words):
            limits.load_yaml(text)
    assert limits.load_yaml("a: &x [1, 2]\nb: *x\n") == {"a": [1, 2], "b": [1, 2]}
    with pytest.raises(ConfigError) as e:
        parse_scenario(MINIMAL + "description: &d [*d]\n", "f.yaml")
    assert str(e.value).startswith("f.yaml: <root>: not valid YAML: line 4")
