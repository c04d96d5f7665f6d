"""Every YAML file the project reads by hand goes through the one bounded loader
(companion.limits.load_yaml): a scenario, a drone config, a vehicles file."""

from __future__ import annotations

import re
import time
from pathlib import Path

import pytest

from companion.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]
BOMB = "".join([f'a{i}: &a{i} [' + ",".join([f"*a{i - 1}"] * 9) + "]\n" for i in range(1, 9)])
BOMB = 'a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n' + BOMB


def test_no_loader_but_the_bounded_one():
    """yaml.load / yaml.safe_load / yaml.full_load appear only in companion/limits.py."""
    call = re.compile(r"\byaml\.(safe_load|load|full_load|unsafe_load|load_all|safe_load_all)\(")
    found = [f"{p.relative_to(ROOT)}:{i}" for d in ("companion", "sitl")
             for p in sorted((ROOT / d).rglob("*.py")) if p.name != "limits.py" or d != "companion"
             for i, line in enumerate(p.read_text().splitlines(), 1) if call.search(line)]
    assert found == []


def test_vehicles_file_alias_bomb_refused_fast(tmp_path):
    from sitl.layout import file_layout

    f = tmp_path / "v.yaml"
    f.write_text("vehicles:\n  - start: [0, 0]\nnote:\n  " + BOMB.replace("\n", "\n  "))
    t0 = time.perf_counter()
    with pytest.raises(ConfigError) as e:
        file_layout(str(f))
    assert time.perf_counter() - t0 < 1.0
    assert e.value.key == "<root>" and "expands to more than" in e.value.problem


@pytest.mark.parametrize("text, key", [
    ("vehicles:\n  - start: [1.0e+300, 0]\n", "vehicles[0].start"),
    ("vehicles:\n  - start: [0, 0]\n    name: [1, 2, 3]\n", "vehicles[0].name"),
    ("vehicles:\n  - start: [0, 0]\ntarget: [0, 1.0e+300]\n", "target"),
])
def test_vehicles_file_values_checked_before_use(tmp_path, text, key):
    from sitl.layout import file_layout

    f = tmp_path / "v.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as e:
        file_layout(str(f))
    assert e.value.key == key, str(e.value)
