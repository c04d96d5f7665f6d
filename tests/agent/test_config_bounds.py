"""Drone configs under the same bounds as scenarios: YAML that cannot expand, every wait
bounded, every list of members bounded; `companion run --check` exits 2 with one line, fast,
in a capped address space."""

from __future__ import annotations

import resource
import subprocess
import sys
import time

import pytest

from companion.config import load_drone_config
from companion.errors import ConfigError
from companion.limits import MAX_FILE_BYTES

from tests.agent.test_config import GOOD  # the one valid config the config tests start from


def _capped():
    resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30))


def _refused(tmp_path, text, key, words=()):
    path = tmp_path / "drone.yaml"
    path.write_text(text)
    t0 = time.perf_counter()
    with pytest.raises(ConfigError) as e:
        load_drone_config(path)
    assert time.perf_counter() - t0 < 1.0
    assert e.value.key == key, str(e.value)
    for w in words:
        assert w in str(e.value), str(e.value)
    proc = subprocess.run([sys.executable, "-m", "companion", "run", "--config", str(path), "--check"],
                          capture_output=True, text=True, timeout=10, cwd=tmp_path,
                          preexec_fn=_capped, start_new_session=True)
    assert proc.returncode == 2, proc.stderr[-500:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f"{path}: {key}: " in lines[0], proc.stderr[-500:]


def test_alias_bomb_refused(tmp_path):
    lines = ["a0: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 10)]
    _refused(tmp_path, GOOD + "\n".join(lines) + "\n", "<root>", ["expands to more than"])


def test_alias_bomb_inside_a_section_refused(tmp_path):
    bomb = ("records:\n  a0: &a0 [l, l, l, l, l, l, l, l, l]\n"
            + "".join(f"  a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]\n" for i in range(1, 10)))
    _refused(tmp_path, GOOD + bomb, "<root>")


def test_deep_nesting_and_huge_integers_refused(tmp_path):
    _refused(tmp_path, GOOD + "extra: " + "[" * 5000 + "]" * 5000 + "\n", "<root>", ["nest"])
    _refused(tmp_path, GOOD.replace("system_id: 1", "system_id: " + "9" * 5000), "<root>")
    _refused(tmp_path, GOOD.replace("altitude_m: 1.0", "altitude_m: " + "9" * 400), "flight.altitude_m",
             ["finite"])


def test_file_over_the_size_limit_refused(tmp_path):
    _refused(tmp_path, GOOD + "#" * (MAX_FILE_BYTES + 1) + "\n", "<root>", ["larger than"])


@pytest.mark.parametrize("old, new, key", [
    ("flight: {altitude_m: 1.0}", "flight: {altitude_m: 1.0, mission_timeout_s: 1.0e+300}",
     "flight.mission_timeout_s"),
    ("flight: {altitude_m: 1.0}", "flight: {altitude_m: 1.0}\nfailsafe: {land_timeout_s: 1.0e+9}",
     "failsafe.land_timeout_s"),
    ("flight: {altitude_m: 1.0}", "flight: {altitude_m: 1.0}\nstart: {barrier_timeout_s: 1.0e+9}",
     "start.barrier_timeout_s"),
    ("members: [1, 2]", "members: [1, 100000]", "swarm.members"),
    ("members: [1, 2]", "members: [" + ", ".join(str(i) for i in range(1, 5001)) + "]", "swarm.members"),
    ('listen: ["tcp/127.0.0.1:7447"]', "listen: [" + ", ".join(['"tcp/127.0.0.1:7447"'] * 2000) + "]",
     "mesh.listen"),
])
def test_waits_and_lists_bounded(tmp_path, old, new, key):
    assert old in GOOD
    _refused(tmp_path, GOOD.replace(old, new), key)


def test_long_values_are_cut_in_the_message(tmp_path):
    path = tmp_path / "drone.yaml"
    path.write_text(GOOD.replace("altitude_m: 1.0", "altitude_m: '" + "x" * 5000 + "'"))
    with pytest.raises(ConfigError) as e:
        load_drone_config(path)
    assert e.value.key == "flight.altitude_m" and len(str(e.value)) < 300


def test_binary_and_empty_files_and_directories_still_fast(tmp_path):
    (tmp_path / "b.yaml").write_bytes(bytes(range(256)) * 4)
    (tmp_path / "e.yaml").write_text("")
    for p in (tmp_path / "b.yaml", tmp_path / "e.yaml", tmp_path):
        t0 = time.perf_counter()
        with pytest.raises(ConfigError) as e:
            load_drone_config(p)
        assert time.perf_counter() - t0 < 0.5 and e.value.key == "<root>"


def test_the_good_config_still_loads(tmp_path):
    path = tmp_path / "drone.yaml"
    path.write_text(GOOD)
    assert load_drone_config(path).members == (1, 2)
