"""The PX4 side of the launcher without a PX4: build folder checks, instance allocation,
the agents' PX4 configs, the command line. Real PX4 flights: test_swarm_px4.py."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from companion.config import parse_drone_config
from companion.errors import ConfigError
from companion.geo import GeoOrigin, LatLon
from companion.swarm import px4
from companion.swarm.cli import add_arguments, parse_origin, px4_settings

from .conftest import REPO, SCENARIOS

PY = sys.executable

# Instances these tests may probe (never start): the range this machine gives the suite.
RANGE = px4.parse_instance_range(os.environ.get(px4.PX4_INSTANCES_ENV, "20-39"))


def fake_build(root: Path, *, flattened: bool = True) -> Path:
    """A folder with the layout of a PX4 SITL build; module commands as plain files when
    `flattened` (a build copied without its symlinks)."""
    (root / "bin").mkdir(parents=True)
    binary = root / "bin" / "px4"
    binary.write_text("#!/bin/sh\nexit 0\n")
    binary.chmod(0o755)
    for name in ("px4-param", "px4-commander"):
        if flattened:
            (root / "bin" / name).write_text("px4")
        else:
            (root / "bin" / name).symlink_to("px4")
    (root / "bin" / "px4-alias.sh").write_text("#!/bin/sh\n")
    init = root / "etc" / "init.d-posix"
    (init / "airframes").mkdir(parents=True)
    (init / "rcS").write_text("#!/bin/sh\n")
    (init / "px4-rc.sihsim").write_text("#!/bin/sh\n")
    (init / "airframes" / "10040_sihsim_quadx").write_text("#!/bin/sh\n")
    return root


# ---------------------------------------------------------------------------- the folder

def test_a_complete_build_folder_is_accepted(tmp_path):
    build = px4.find_px4_build(fake_build(tmp_path / "b"))
    assert build.binary == (tmp_path / "b" / "bin" / "px4").resolve()
    assert build.etc == (tmp_path / "b" / "etc").resolve()


@pytest.mark.parametrize("remove, says", [
    (None, "no such folder"),
    ("bin/px4", "has no bin/px4"),
    ("etc", "has no etc/init.d-posix/rcS"),
    ("etc/init.d-posix/px4-rc.sihsim", "has no etc/init.d-posix/px4-rc.sihsim"),
    ("etc/init.d-posix/airframes/10040_sihsim_quadx", "sihsim_quadx airframe"),
])
def test_a_bad_build_folder_is_refused_naming_what_is_missing(tmp_path, remove, says):
    import shutil

    root = fake_build(tmp_path / "b")
    if remove is None:
        root = tmp_path / "nowhere"
    elif (root / remove).is_dir():
        shutil.rmtree(root / remove)
    else:
        (root / remove).unlink()
    with pytest.raises(ConfigError) as err:
        px4.find_px4_build(root)
    assert str(err.value).startswith(f"{root}: --px4: ") and says in str(err.value), err.value


@pytest.mark.parametrize("flattened", [True, False])
def test_px4_is_started_through_links_that_give_it_its_module_commands(tmp_path, flattened):
    build = px4.find_px4_build(fake_build(tmp_path / "b", flattened=flattened))
    binary = px4.link_px4_commands(build, tmp_path / "run" / "bin")
    assert binary.resolve() == build.binary
    assert os.readlink(binary.parent / "px4-param") == "px4"
    assert (binary.parent / "px4-param").resolve() == build.binary
    assert (binary.parent / "px4-alias.sh").resolve() == build.root / "bin" / "px4-alias.sh"
    assert px4.px4_argv(binary, build, 23) == [str(binary), "-i", "23", "-d", str(build.etc)]


def test_the_px4_environment_selects_sih_and_places_home():
    env = px4.px4_env((47.1, 8.2, 489.4), {"PATH": "/bin"})
    assert env["PX4_SIM_MODEL"] == "sihsim_quadx" and env["PX4_SIMULATOR"] == "sihsim"
    assert (env["PX4_HOME_LAT"], env["PX4_HOME_LON"], env["PX4_HOME_ALT"]) == (
        "47.100000000", "8.200000000", "489.400")
    assert env["PATH"] == "/bin"


def test_each_vehicle_is_homed_at_its_agents_start_around_the_origin(tmp_path):
    origin = GeoOrigin()
    vs = px4.plan_vehicles([1, 2], [(3.0, -4.0), (0.0, 0.0)], origin, [21, 22], tmp_path)
    assert [v.instance for v in vs] == [21, 22] and [v.agent_id for v in vs] == [2, 3]
    assert origin.global_to_world(*vs[0].home[:2]) == pytest.approx((3.0, -4.0), abs=1e-6)
    assert vs[1].home == (origin.lat_deg, origin.lon_deg, origin.alt_m)
    assert vs[0].system_id == 22 and vs[0].workdir == tmp_path / "px4" / "instance-21"


# ----------------------------------------------------------------------------- instances

def test_instance_ranges_parse_and_bad_ones_say_why():
    assert px4.parse_instance_range("20-39") == (20, 39)
    assert px4.parse_instance_range("7") == (7, 7)
    for bad in ("x", "3-1", "1-300", "-1", "1-2-3"):
        with pytest.raises(ValueError, match="PX4 instance range"):
            px4.parse_instance_range(bad)


def test_the_agent_link_follows_px4s_port_rules():
    assert px4.agent_url(3) == "udpin://127.0.0.1:14543"   # PX4 sends to 14540+N
    assert px4.agent_url(9) == "udpin://127.0.0.1:14549"
    assert px4.agent_url(25) == "udpout://127.0.0.1:14605"  # above 9 all send to 14549
    assert px4.bound_udp_ports(25) == {"api": 14605, "gcs": 18595, "payload": 14305,
                                       "gimbal": 13055, "sih_display": 19475}


_HOLD = """
import fcntl, os, sys, time
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT, 0o666)
if sys.argv[2] == "fcntl":
    fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)   # PX4 v1.16: fcntl F_SETLK
else:
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)   # older PX4: flock
print("held", flush=True)
time.sleep(60)
"""


@pytest.mark.parametrize("kind", ["fcntl", "flock"])
def test_an_instance_whose_lock_a_running_process_holds_is_busy(tmp_path, kind):
    lo = RANGE[0]
    holder = subprocess.Popen([PY, "-c", _HOLD, str(px4.lock_path(lo, tmp_path)), kind],
                              stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        assert px4.lock_held(lo, tmp_path)
        assert "held by a running PX4" in px4.instance_busy(lo, tmp_path)
        got = px4.allocate_instances(1, (lo, lo + 1), lock_dir=tmp_path)
        assert got == [lo + 1]
        with pytest.raises(px4.Px4StartError, match=f"only 0 free in {lo}-{lo}.*{lo}: "):
            px4.allocate_instances(1, (lo, lo), lock_dir=tmp_path)
    finally:
        os.killpg(holder.pid, 9)
        holder.wait(timeout=10)
    # A lock file left by a PX4 that is gone holds nothing.
    assert px4.lock_path(lo, tmp_path).exists() and not px4.lock_held(lo, tmp_path)


def test_an_instance_whose_port_is_taken_is_busy(tmp_path):
    import socket

    n = RANGE[1]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", px4.bound_udp_ports(n)["gcs"]))
        assert f"UDP port {18570 + n} (gcs link) is in use" == px4.instance_busy(n, tmp_path)
        assert n not in px4.allocate_instances(1, (n - 1, n), lock_dir=tmp_path)


# ------------------------------------------------------------------------ drone configs

def _configs(tmp_path, links):
    from companion.scenario import load_scenario
    from companion.swarm.configs import validate_drone_config, write_drone_configs
    from companion.swarm.ports import allocate_swarm_ports

    sc = load_scenario(SCENARIOS / "paper-test1-flight.yaml")
    plans = write_drone_configs(
        scenario=sc, scenario_path=Path(sc.path), ports=allocate_swarm_ports(sc.agents.count),
        run_dir=tmp_path, swarm_name="t", mocap_agents=0, natnet=None, mission_timeout_s=60.0,
        links=links)
    return sc, plans, [validate_drone_config(p.config_path, sc) for p in plans]


def test_px4_agents_get_their_instance_link_system_id_and_the_swarm_origin(tmp_path):
    from companion.swarm.configs import AutopilotLink

    link = AutopilotLink(px4.agent_url(25), 26)
    sc, plans, cfgs = _configs(tmp_path, {5: link})
    assert [p.autopilot for p in plans] == ["stub"] * 5 + ["px4"]
    assert cfgs[5].autopilot_url == "udpout://127.0.0.1:14605" and cfgs[5].system_id == 26
    # one world: the stub's georeference is the swarm origin, PX4's EKF origins sit around it
    assert all(c.world_origin == LatLon(47.397742, 8.545594) for c in cfgs)
    assert cfgs[0].autopilot_url.startswith("udpin://127.0.0.1:") and cfgs[0].system_id == 1


@pytest.mark.parametrize("origin, key", [
    ({"lat_deg": 91.0, "lon_deg": 0.0}, "pose.origin.lat_deg"),
    ({"lat_deg": 0.0, "lon_deg": -181.0}, "pose.origin.lon_deg"),
    ({"lat_deg": 0.0}, "pose.origin.lon_deg"),
    ({"lat_deg": 0.0, "lon_deg": 0.0, "alt": 3}, "pose.origin.alt"),
    ("47,8", "pose.origin"),
])
def test_a_bad_pose_origin_is_refused_by_key(tmp_path, origin, key):
    _, plans, _ = _configs(tmp_path, {})
    data = yaml.safe_load(plans[0].config_path.read_text())
    data["pose"]["origin"] = origin
    with pytest.raises(ConfigError) as err:
        parse_drone_config(data, str(plans[0].config_path))
    assert f": {key}: " in str(err.value), err.value


# ---------------------------------------------------------------------------- command line

def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_arguments(p)
    return p.parse_args(list(argv))


def test_px4_is_chosen_by_flag_and_its_folder_by_flag_or_environment():
    env = {px4.PX4_DIR_ENV: "/opt/px4/build"}
    assert px4_settings(_args(), env) == (None, px4.DEFAULT_INSTANCES)   # the variable alone: stub
    assert px4_settings(_args("--px4"), env)[0] == Path("/opt/px4/build")
    assert px4_settings(_args("--px4", "/x"), env)[0] == Path("/x")
    assert px4_settings(_args("--px4-agents", "2"), env)[0] == Path("/opt/px4/build")
    assert px4_settings(_args("--px4-instances", "20-39"), {})[1] == (20, 39)
    assert px4_settings(_args(), {px4.PX4_INSTANCES_ENV: "5-6"})[1] == (5, 6)
    with pytest.raises(ValueError, match="--px4: give a PX4 SITL build folder"):
        px4_settings(_args("--px4"), {})


def _swarm(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    full = {k: v for k, v in os.environ.items() if k != px4.PX4_DIR_ENV}
    return subprocess.run([PY, "-m", "companion", "swarm", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=60, env={**full, **(env or {})}, start_new_session=True)


def test_swarm_with_a_bad_px4_folder_exits_2_before_starting_anything(tmp_path):
    run_dir = tmp_path / "run"
    t0 = time.monotonic()
    done = _swarm("--px4", str(tmp_path / "none"), "--run-dir", str(run_dir))
    assert done.returncode == 2, done
    assert done.stderr.strip().splitlines()[-1].startswith(f"{tmp_path / 'none'}: --px4: no such folder")
    assert not run_dir.exists()
    done = _swarm("--px4")
    assert done.returncode == 2 and "set COMPANION_PX4_DIR" in done.stderr, done
    assert time.monotonic() - t0 < 40


def test_px4_and_mocap_agents_must_fit_the_swarm(tmp_path):
    build = fake_build(tmp_path / "b")
    done = _swarm("--px4", str(build), "--px4-agents", "5", "--mocap-agents", "2",
                  "--run-dir", str(tmp_path / "run"))
    assert done.returncode == 2 and "--px4-agents: 5 PX4 agents and 2 mocap agents" in done.stderr, done
    assert not (tmp_path / "run" / "logs").exists()


def test_the_origin_flag_parses_and_bad_ones_say_why():
    assert parse_origin(None) == GeoOrigin()
    assert parse_origin("-33.9,151.2") == GeoOrigin(-33.9, 151.2)
    assert parse_origin("1,2,3.5") == GeoOrigin(1.0, 2.0, 3.5)
    for bad, says in (("1", "LAT,LON"), ("x,2", "could not convert"), ("95,0", "lat_deg")):
        with pytest.raises(ValueError, match=f"--origin .*{says}"):
            parse_origin(bad)


def test_a_mixed_swarm_refuses_an_origin_the_stub_does_not_share(tmp_path):
    build = fake_build(tmp_path / "b")
    done = _swarm("--px4", str(build), "--px4-agents", "2", "--origin", "10,20",
                  "--run-dir", str(tmp_path / "run"))
    assert done.returncode == 2 and ": origin: a swarm mixing PX4 and the stub needs" in done.stderr, done
    assert not (tmp_path / "run" / "logs").exists()


def test_readiness_is_read_from_px4s_console_and_a_lost_instance_number_is_an_error():
    assert px4.ready_line("INFO  [commander] \x1b[32mReady for takeoff!\x1b[0m")
    assert not px4.ready_line("INFO  [init] SIH simulator")
    with pytest.raises(px4.Px4StartError, match="another PX4 took the instance number first"):
        px4.ready_line("INFO  [px4] PX4 server already running for instance 21")


def test_a_run_directory_given_again_gets_fresh_links_and_working_folders(tmp_path):
    build = px4.find_px4_build(fake_build(tmp_path / "b"))
    px4.link_px4_commands(build, tmp_path / "run" / "bin")
    binary = px4.link_px4_commands(build, tmp_path / "run" / "bin")  # again: no FileExistsError
    assert binary.resolve() == build.binary
    work = tmp_path / "run" / "instance-21"
    px4.fresh_dir(work)
    (work / "parameters.bson").write_text("old")
    px4.fresh_dir(work)
    assert work.is_dir() and not any(work.iterdir())


def test_a_settled_centroid_is_inside_the_tolerance_and_nets_no_more_than_rest_speed():
    import numpy as np

    from companion.swarm.trajectory import centroid_settled

    t = np.arange(0.0, 10.0, 0.1)
    target = (6.0, 0.0)
    # hovering about the target: +-0.1 m of wander at 1 Hz, no net motion over the window
    wander = np.stack([6.0 + 0.1 * np.sin(2 * np.pi * t), 0.1 * np.cos(2 * np.pi * t)], 1)
    assert centroid_settled(t, wander, target, 0.4, 0.05, 5.0)
    # drifting through the target at 0.1 m/s: always inside, but going somewhere
    drift = np.stack([5.7 + 0.06 * t, np.zeros_like(t)], 1)
    assert np.all(np.abs(drift[50:, 0] - 6.0) <= 0.4)
    assert not centroid_settled(t, drift, target, 0.4, 0.05, 5.0)
    # at rest, but one excursion outside the tolerance within the window
    out = wander.copy()
    out[70, 0] = 6.5
    assert not centroid_settled(t, out, target, 0.4, 0.05, 5.0)
    assert centroid_settled(t[:70], wander[:70], target, 0.4, 0.05, 5.0)
    # a flight shorter than the window, or a gap in the centroid, is not settled
    assert not centroid_settled(t[:40], wander[:40], target, 0.4, 0.05, 5.0)
    gap = wander.copy()
    gap[80] = np.nan
    assert not centroid_settled(t, gap, target, 0.4, 0.05, 5.0)


def test_only_a_swarm_with_px4_members_may_be_judged_by_its_settled_centroid():
    import numpy as np

    from companion.scenario import load_scenario
    from companion.sim.metrics import evaluate_trajectory
    from companion.swarm.launcher import _LocatedJudge

    sc = load_scenario(SCENARIOS / "paper-test1-flight.yaml")
    t = np.arange(0.0, 10.0, 0.1)
    n = sc.agents.count
    # every agent hovers 0.1 m about its place on a circle around the target, out of phase
    ang = 2 * np.pi * np.arange(n) / n
    base = np.stack([6.0 + 0.5 * np.cos(ang), 0.5 * np.sin(ang)], 1)
    jitter = 0.1 * np.stack([np.sin(2 * np.pi * t[:, None] + ang), np.cos(2 * np.pi * t[:, None] + ang)], -1)
    pos = base[None] + jitter
    members = np.ones(n, bool)
    m = evaluate_trajectory(sc, t, pos)
    assert not m.located                      # each agent moves: not at rest by the simulator's rule
    assert _LocatedJudge(sc).verdict(m, t, pos, members) is None
    assert _LocatedJudge(sc, by_centroid=True).verdict(m, t, pos, members) == "centroid settled"


def test_truth_is_judged_by_the_simulators_collision_rules():
    import numpy as np

    from companion.swarm.px4_truth import truth_judgement

    t = np.linspace(0.0, 1.0, 11)
    a = np.stack([t, np.zeros_like(t)], 1)                 # agent 1 flies along x
    b = np.stack([np.ones_like(t), 0.5 - 0.35 * t], 1)      # agent 2 comes to 0.15 m of (1, 0)
    pos = np.stack([a, b], 1)
    j = truth_judgement(pos, np.array([[3.0, 0.0]]), np.array([0.1]), 0.1, t)
    assert j["min_agent_separation_m"] == pytest.approx(0.15) and j["min_agent_separation_t_s"] == 1.0
    assert j["agent_collision"] is True                     # closer than two agent radii
    assert j["min_obstacle_distance_m"] == pytest.approx(2.0)
    assert j["collision"] is False
    j = truth_judgement(pos, np.array([[0.5, 0.15]]), np.array([0.1]), 0.1)   # agent 1 passes under it
    assert j["min_obstacle_distance_m"] == pytest.approx(0.15) and j["collision"] is True
    # a vehicle whose truth was never heard counts for nothing (NaN), not as a collision
    pos[:, 1] = np.nan
    j = truth_judgement(pos, np.zeros((0, 2)), np.zeros(0), 0.1)
    assert j["min_agent_separation_m"] is None and j["agent_collision"] is False


def test_truth_is_interpolated_to_the_track_and_nan_outside_its_record():
    import numpy as np

    from companion.geo import GeoOrigin
    from companion.swarm.px4_truth import Px4Truth, TruthTrack

    truth = Px4Truth(GeoOrigin())
    truth.tracks[0] = TruthTrack(times=[10.0, 11.0, 12.0], xy=[(0.0, 0.0), (1.0, 2.0), (2.0, 2.0)])
    p = truth.positions_at(np.array([9.0, 10.5, 11.5, 13.0]), [0, 1])
    assert np.isnan(p[0, 0]).all() and np.isnan(p[3, 0]).all()
    assert p[1, 0] == pytest.approx([0.5, 1.0]) and p[2, 0] == pytest.approx([1.5, 2.0])
    assert np.isnan(p[:, 1]).all()                          # agent 1 has no truth at all


def test_the_closest_pair_is_found_with_its_time():
    import numpy as np

    from companion.swarm.trajectory import closest_pair

    t = np.arange(5) * 0.5
    p = np.zeros((5, 3, 2))
    p[:, 1, 0] = [2.0, 1.5, 0.3, 1.0, 2.0]      # agent 1 comes to 0.3 m of agent 0 at t = 1.0
    p[:, 2, 1] = 5.0
    assert closest_pair(t, p) == (pytest.approx(0.3), 1.0, 0, 1)
    p[2, 1] = np.nan                             # an unheard sample is not a pair
    assert closest_pair(t, p)[0] == pytest.approx(1.0)
    assert closest_pair(t, p[:, :1]) is None
