"""Shared pieces of the SITL integration tests: real processes (SITL stub, one `companion run`
per agent), real MAVSDK, real Zenoh, all on 127.0.0.1 with ports from the swarm allocator.

Every test here that flies needs the whole stack; until a piece has landed the test is
skipped with the missing module named (never faked).
"""

from __future__ import annotations

import importlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SCENARIOS = REPO / "configs" / "scenarios"

STACK = (
    "sitl.cli",             # H3: the SITL world
    "sitl.faults",          # H3: fault injection
    "companion.app.cli",    # H5: the agent
    "companion.app.mesh_adapter",  # H5/H4: the agent's mesh
    "companion.mesh",       # H4: the mesh
    "companion.sim.metrics",  # H1: evaluate_trajectory, summarize
)


def missing_pieces(modules=STACK) -> list[str]:
    missing = []
    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError as exc:
            missing.append(f"{name} ({exc})")
    return missing


def require_stack(*extra: str) -> None:
    """Every piece has landed: a missing one is a broken import, which must fail, not skip."""
    missing = missing_pieces(STACK + extra)
    if missing:
        pytest.fail("cannot import the stack: " + "; ".join(missing))


def report(name: str, **numbers) -> None:
    """Print a measurement (shown with -s / in -ra output) and append it to the JSON-lines
    file named by $SWARM_TEST_REPORT, if set, so that a run's numbers can be quoted."""
    line = {"test": name, **numbers}
    print(f"\n[measured] {json.dumps(line, default=float)}")
    path = os.environ.get("SWARM_TEST_REPORT")
    if path:
        with open(path, "a", encoding="utf-8") as f:
            f.write(json.dumps(line, default=float) + "\n")


def truth_min_separation(result) -> float | None:
    """The closest two stub vehicles flown in OFFBOARD came in the plane, in truth [m] (None:
    the stub did not say)."""
    world = (result.notes.get("sitl_status_at_end") or {}).get("world") or {}
    return world.get("min_separation_m")


def assert_no_agent_collision(result, ctx: str) -> None:
    """No two vehicles closer than two agent radii, judged on the stub's truth: in the plane
    while both fly the law (the thesis' collision), in space whenever both are airborne."""
    world = (result.notes.get("sitl_status_at_end") or {}).get("world") or {}
    contact = 2.0 * result.scenario.agents.agent_radius
    for key in ("min_separation_m", "min_separation_3d_m"):
        sep = world.get(key)
        assert sep is not None, (f"the stub reported no {key}", ctx)
        assert sep >= contact, (f"{key}: vehicles came {sep:.3f} m apart (contact at {contact:.2f} m)", ctx)


def failure_context(result) -> str:
    """What to read when a flight test fails: phases, exit codes, last lines of each log."""
    out = [f"exit {result.exit_code}, error {result.error!r}, run dir {result.run_dir}",
           f"agent exit codes {result.agent_exit_codes}, sitl {result.sitl_exit_code}",
           f"phases {result.phases}"]
    m = result.metrics
    if m is not None:
        out.append(f"final centroid error {m.final_centroid_error_m:.3f} m (eps {result.eps_m}), "
                   f"residual speed {m.residual_speed_mps:.3f} m/s, time in tolerance from "
                   f"{m.time_to_locate_s} s, min obstacle distance {m.min_obstacle_distance_m}")
    for name, path in sorted(result.logs.items()):
        try:
            lines = Path(path).read_text(errors="replace").splitlines()[-12:]
        except OSError:
            lines = ["(no log)"]
        out.append(f"--- {name}\n" + "\n".join(lines))
    return "\n".join(out)


def thesis_test1(tmp_path):
    """Thesis test 1 as shipped, flown as everything that flies is: with delay compensation
    (the shipped file keeps the law as printed for the chapter-2 figures, and the real-time
    loop's own ticks of telemetry and neighbour age, let alone a busy machine, make that law
    ring around the target). The thesis' own normalisation (2.2.2: g/|g| when |g| >= 0.1, else
    g), the scenario default: `saturate` would be a position gain of 2 alpha / 0.1 = 36 1/s
    near the target. The simulator comparison reads the same file."""
    from companion.scenario import load_scenario

    src = SCENARIOS / "paper-test1.yaml"
    assert load_scenario(src).normalisation.strategy == "selective", "see the docstring"
    path = Path(tmp_path) / "paper-test1.yaml"
    path.write_text(src.read_text(encoding="utf-8").replace(
        "compensation: {enabled: false}", "compensation: {enabled: true}"), encoding="utf-8")
    assert load_scenario(path).compensation.enabled
    return path


def processes_mentioning(text: str) -> list[tuple[int, str]]:
    """Live processes whose command line contains `text` (zombies excluded)."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                cmd = f.read().replace(b"\0", b" ").decode(errors="replace")
            with open(f"/proc/{entry}/stat", encoding="ascii", errors="replace") as f:
                state = f.read().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if text in cmd and state not in ("Z", "X"):
            out.append((int(entry), cmd))
    return out


# --------------------------------------------------------------------------- CPU load

HOG_COUNT = 2          # one per core of the smallest machine the suite must hold on
HOG_LIMIT_S = 400.0    # a hog ends by itself after this, whatever happens to the test run

# Spins on the clock so that its own limit holds even if nobody ever signals it.
_HOG = "import sys, time\nend = time.monotonic() + float(sys.argv[1])\nwhile time.monotonic() < end:\n    pass\n"


@pytest.fixture
def cpu_hogs():
    """Two busy processes of ordinary priority for the length of one test: the machine is
    as busy as a shared CI runner or a companion computer that also runs a logger.

    Each hog is its own process group (so nothing it might start outlives it) with a hard
    time limit inside itself; teardown ends each by its process group id and reaps it.
    Yields the Popen objects."""
    hogs: list[subprocess.Popen] = []
    try:
        for _ in range(HOG_COUNT):
            hogs.append(subprocess.Popen([sys.executable, "-c", _HOG, str(HOG_LIMIT_S)],
                                         stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                         stderr=subprocess.DEVNULL, start_new_session=True))
        yield hogs
    finally:
        for hog in hogs:
            if hog.poll() is None:
                try:
                    os.killpg(hog.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        for hog in hogs:
            hog.wait(timeout=10)


def busy_while(hogs) -> bool:
    """Whether every hog was still running (so the load was really there throughout)."""
    return all(h.poll() is None for h in hogs)


# Journal lines that mean a failsafe acted. In a flight where nothing failed, any of them is a
# false one: the link, the pose and the loop were only late.
FALSE_FAILSAFE_MARKERS = (
    "autopilot link lost", "pose stale", "control loop stalled", "control loop silent",
    "no neighbours", "failsafe: STOP", "timed out", "refused", "emergency", "internal error",
)


def false_failsafes(result) -> dict[str, list[str]]:
    """Per agent log, the journal lines of failsafes that acted (empty when none did)."""
    out: dict[str, list[str]] = {}
    for name, path in sorted(result.logs.items()):
        if not name.startswith("agent-"):
            continue
        try:
            text = Path(path).read_text(errors="replace")
        except OSError:
            out[name] = ["(no log)"]
            continue
        hits = [line for line in text.splitlines() if any(m in line for m in FALSE_FAILSAFE_MARKERS)]
        if hits:
            out[name] = hits[:10]
    return out


def load_average() -> float:
    """The 1-minute load average (what the machine was like while the flight ran)."""
    return os.getloadavg()[0]


def wait_for_load(hogs, seconds: float = 3.0) -> None:
    """Let the hogs get going before the flight starts (the first seconds are the start-up)."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and busy_while(hogs):
        time.sleep(0.2)
