"""The mocap pose source against the SITL stub's virtual OptiTrack (NatNet 4.1 over loopback)."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from companion.app.pose import MocapPose
from companion.config import parse_drone_config

from .sitl_harness import REPO, Output


@pytest.mark.parametrize("unicast", [False, True], ids=["multicast", "unicast"])
def test_mocap_pose_tracks_the_named_body_in_the_world_frame(tmp_path, unicast):
    from companion.swarm.ports import PortAllocator

    alloc = PortAllocator()
    mav, cmd, data, ctl = alloc.many(4)
    alloc.release()
    argv = [sys.executable, "-m", "sitl.cli", "--vehicles", "2", "--spacing", "1.5", "--base-port", str(mav),
            "--control-port", str(ctl), "--natnet", "--natnet-command-port", str(cmd), "--natnet-data-port", str(data)]
    if unicast:
        argv.append("--natnet-unicast")
    sitl = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True)
    pose = None
    try:
        ready = json.loads(Output(sitl.stdout).wait_for('"event": "ready"', 20))
        vehicle = ready["vehicles"][1]
        cfg = parse_drone_config({
            "agent": {"id": 2, "slot": 1}, "swarm": {"name": "m", "members": [2]},
            "scenario": str(REPO / "configs" / "scenarios" / "paper-test1.yaml"),
            "autopilot": {"url": f"udpin://127.0.0.1:{mav + 1}", "system_id": 2},
            "pose": {"source": "mocap", "mocap": {
                "server_address": "127.0.0.1", "local_address": "127.0.0.1",
                "multicast_group": None if unicast else ready["natnet"]["multicast_group"],
                "command_port": cmd, "data_port": data, "rigid_body_name": vehicle["rigid_body_name"],
                "up_axis": "y", "forward_to_autopilot": False}},
            "mesh": {"listen": ["tcp/127.0.0.1:7447"]}, "flight": {"altitude_m": 1.0},
        })
        pose = MocapPose(cfg, flight=None)
        pose.open()
        deadline = time.monotonic() + 5
        while pose.latest() is None:
            assert time.monotonic() < deadline, "no pose from the virtual OptiTrack"
            time.sleep(0.05)
        sample = pose.latest()
        assert np.allclose(sample.position, vehicle["start"], atol=0.01)
        assert time.monotonic() - sample.t_rx < 0.5
    finally:
        if pose is not None:
            pose.close()
        os.killpg(sitl.pid, signal.SIGKILL)
        sitl.wait(5)


def test_obstacles_from_mocap_rigid_bodies(tmp_path):
    """The thesis' future work (3.1): obstacles tracked by OptiTrack instead of hard-coded."""
    from companion.scenario import load_scenario
    from companion.swarm.ports import PortAllocator

    scenario = REPO / "configs" / "scenarios" / "paper-test3.yaml"    # obstacles (2.5, 0.5), (4.2, -0.5)
    alloc = PortAllocator()
    mav, cmd, data, ctl = alloc.block(6)[0], alloc.one(), alloc.one(), alloc.one()
    alloc.release()
    sitl = subprocess.Popen([sys.executable, "-m", "sitl.cli", "--scenario", str(scenario), "--base-port", str(mav),
                             "--control-port", str(ctl), "--natnet", "--natnet-unicast",
                             "--natnet-command-port", str(cmd), "--natnet-data-port", str(data)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True)
    pose = None
    try:
        ready = json.loads(Output(sitl.stdout).wait_for('"event": "ready"', 20))
        names = [b["name"] for b in ready["natnet"]["rigid_bodies"] if b["name"].startswith("obstacle")]
        assert len(names) == 2
        cfg = parse_drone_config({
            "agent": {"id": 1, "slot": 0}, "swarm": {"name": "m", "members": [1]}, "scenario": str(scenario),
            "autopilot": {"url": f"udpin://127.0.0.1:{mav}"},
            "pose": {"source": "mocap", "mocap": {"multicast_group": None, "command_port": cmd, "data_port": data,
                                                  "rigid_body_id": 1, "forward_to_autopilot": False}},
            "sensing": {"obstacles_from_mocap": names},
            "mesh": {"listen": ["tcp/127.0.0.1:7447"]}, "flight": {"altitude_m": 1.0},
        })
        pose = MocapPose(cfg, flight=None)
        pose.open()
        deadline = time.monotonic() + 5
        while len(pose.obstacles()) < 2:
            assert time.monotonic() < deadline, f"obstacle bodies not seen: {pose.obstacles()}"
            time.sleep(0.05)
        got = dict(pose.obstacles())
        expected = load_scenario(scenario).obstacle_positions()
        assert sorted(got) == [1000, 1001]
        assert np.allclose(np.array([got[1000], got[1001]]), expected, atol=0.01)
    finally:
        if pose is not None:
            pose.close()
        os.killpg(sitl.pid, signal.SIGKILL)
        sitl.wait(5)
