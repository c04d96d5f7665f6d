"""The simulator's trajectories on every shipped scenario, compared with a golden file.

Each scenario of configs/scenarios/ runs through the batched engine with both algorithms (the
path-following scenario with its four safety / lag variants, as ``scripts/results-table``
runs it), a few trials, a shortened flight, every step recorded. The golden file holds, per
run, the final positions, positions at a few checkpoints and a SHA-256 digest of the whole
recorded trajectory (float64 bytes), so that a change to the control core that changes any
bit of any position is caught, and one that stays within ``TOLERANCE_M`` is measured.

The golden file was generated from the control core before it was rewritten for readability
(commit cf42024), with:

    .venv/bin/python tests/sim/test_trajectory_golden.py --write

Rerun that only when the behaviour is meant to change, and say why in the commit. The runs fly
the law as printed (delay compensation off, as the golden file was made before it existed);
the compensated law has its own per-agent bit-identity and outcome tests.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = Path(__file__).with_name("trajectory_golden.json")
TRIALS = 3
DURATION_S = 20.0  # long enough for every scenario's obstacle encounters to begin
CHECKPOINTS = 8  # evenly spaced recorded samples kept as numbers (besides the final one)
TOLERANCE_M = 1e-9  # the most any position may move when an expression is reassociated
# runs whose digest may differ (positions still within TOLERANCE_M), with the reason
REASSOCIATED: dict[str, str] = {}


def runs():
    """(name, scenario variant, algorithm) for every run, in the results table's order."""
    from companion.scenario import load_scenario, scenario_files
    from companion.sim.report import safety_variants

    out = []
    for f in scenario_files():
        sc = load_scenario(f)
        if sc.reference is not None:
            for v in safety_variants(sc):
                name = f"{sc.name}/safety-v{v.safety.version}/lag-{v.dynamics.lag_s:g}"
                out.append((name, v, v.algorithm))
            continue
        for alg in (1, 2):
            out.append((f"{sc.name}/algorithm-{alg}", sc, alg))
    return out


def simulate_run(sc, alg: int) -> np.ndarray:
    """Recorded positions (trials, R, N, 2) of one shortened run."""
    from companion.sim.engine import run, setup_from_scenario

    sc = dataclasses.replace(sc, compensation=dataclasses.replace(sc.compensation, enabled=False))
    setup = setup_from_scenario(sc, trials=TRIALS, algorithm=alg)
    steps = min(setup.steps, int(round(DURATION_S / setup.dt)))
    setup = dataclasses.replace(setup, steps=steps, record_every=1)
    return run(setup, scenario=sc.with_algorithm(alg)).positions


def summary(positions: np.ndarray) -> dict:
    pos = np.ascontiguousarray(positions, dtype="<f8")
    picks = np.linspace(0, pos.shape[1] - 1, CHECKPOINTS + 1).round().astype(int)
    return {"shape": list(pos.shape),
            "digest": hashlib.sha256(pos.tobytes()).hexdigest(),
            "checkpoints": picks.tolist(),
            "at_checkpoints": pos[:, picks].tolist(),
            "final": pos[:, -1].tolist()}


def write() -> None:
    golden = {"trials": TRIALS, "duration_s": DURATION_S,
              "command": "tests/sim/test_trajectory_golden.py --write", "runs": {}}
    for name, sc, alg in runs():
        print(name, file=sys.stderr, flush=True)
        golden["runs"][name] = summary(simulate_run(sc, alg))
    GOLDEN.write_text(json.dumps(golden, indent=0) + "\n", encoding="utf-8")


def _golden() -> dict:
    return json.loads(GOLDEN.read_text(encoding="utf-8"))


@pytest.mark.slow
def test_every_shipped_scenario_is_in_the_golden_file():
    assert sorted(name for name, _, _ in runs()) == sorted(_golden()["runs"])


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(_golden()["runs"]) if GOLDEN.exists() else [])
def test_trajectory_matches_golden(name):
    golden = _golden()
    assert golden["trials"] == TRIALS and golden["duration_s"] == DURATION_S
    want = golden["runs"][name]
    (_, sc, alg), = [r for r in runs() if r[0] == name]
    got = summary(simulate_run(sc, alg))
    assert got["shape"] == want["shape"]
    worst = max(float(np.max(np.abs(np.array(got[k]) - np.array(want[k]))))
                for k in ("final", "at_checkpoints"))
    assert worst <= TOLERANCE_M, f"{name}: positions moved by {worst:.3g} m"
    if name not in REASSOCIATED:
        assert got["digest"] == want["digest"], (
            f"{name}: trajectory not bit-identical (largest difference at the checkpoints "
            f"{worst:.3g} m)")


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit(__doc__)
    sys.path.insert(0, str(ROOT))
    write()
