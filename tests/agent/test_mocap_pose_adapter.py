"""MocapPose over companion.mocap.client.NatNetClient, against an in-process virtual OptiTrack
(sitl.natnet, written by another hand) on loopback: only tracked frames are fresh, mocap
obstacles age out after failsafe.pose_stale_hold_s, vision goes to the autopilot at most every
VISION_PERIOD_S, and a failing vision call is counted, never raised."""

import asyncio
import time

import numpy as np
import pytest

from companion import frames
from companion.swarm.ports import PortAllocator
from companion.app.pose import MOCAP_OBSTACLE_ID_BASE, VISION_PERIOD_S, MocapPose
from companion.config import parse_drone_config

from .sitl_harness import REPO

sitl_natnet = pytest.importorskip("sitl.natnet")

# the project's allocator: never the same port twice, free for TCP and UDP, below the
# ephemeral range; reservations released at once so that the servers can bind them
PORTS = PortAllocator()


def _ports(n):
    ports = PORTS.many(n)
    PORTS.release()
    return ports

HOLD_S = 0.3


class World:
    """This drone ("RP1", id 1) and an obstacle ("pillar", id 7), served in Motive's Y-up axes."""

    def __init__(self):
        self.positions = {1: np.array([1.0, 2.0, 1.5]), 7: np.array([2.5, -0.5, 1.0])}
        self.tracked = {1: True, 7: True}

    def definitions(self):
        return [sitl_natnet.RigidBodyDef(1, "RP1", 0), sitl_natnet.RigidBodyDef(7, "pillar")]

    def bodies(self):
        q = frames.world_quat_to_motive(frames.euler_zyx_to_quat(0.0, 0.0, 0.5))
        return [sitl_natnet.RigidBodySample(i, tuple(frames.world_to_motive(p)), (q.x, q.y, q.z, q.w),
                                            tracked=self.tracked[i]) for i, p in self.positions.items()]


class RecordingFlight:
    """The flight edge's vision call only (unit test of the adapter; the real MAVSDK path is
    flown in test_flight_sitl)."""

    def __init__(self, fail=False):
        self._mocap = object()
        self.sent = []
        self.fail = fail

    def send_vision(self, position, q, time_usec):
        self.sent.append((time.monotonic(), np.array(position), q))
        if self.fail:
            raise RuntimeError("link down")


def config(cmd, data, *, multicast, forward=False):
    return parse_drone_config({
        "agent": {"id": 1, "slot": 0}, "swarm": {"name": "m", "members": [1]},
        "scenario": str(REPO / "configs" / "scenarios" / "paper-test1.yaml"),
        "autopilot": {"url": "udpin://127.0.0.1:14540"},
        "pose": {"source": "mocap", "mocap": {
            "multicast_group": sitl_natnet.MULTICAST_GROUP if multicast else None,
            "command_port": cmd, "data_port": data, "rigid_body_name": "RP1", "forward_to_autopilot": forward}},
        "sensing": {"obstacles_from_mocap": ["pillar"]},
        "failsafe": {"pose_stale_hold_s": HOLD_S, "pose_stale_land_s": 1.0},
        "mesh": {"listen": ["tcp/127.0.0.1:7447"]}, "flight": {"altitude_m": 1.0},
    })


def run_with_server(multicast, body):
    async def main():
        cmd, data = _ports(2)
        world = World()
        server = sitl_natnet.NatNetServer(world.definitions, world.bodies, command_port=cmd, data_port=data,
                                          multicast=multicast, rate_hz=200.0)
        await server.start()
        try:
            await body(world, cmd, data)
        finally:
            await server.stop()

    asyncio.run(main())


async def wait_until(cond, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, what
        await asyncio.sleep(0.01)


@pytest.mark.parametrize("multicast", [True, False], ids=["multicast", "unicast"])
def test_tracked_frames_only_are_fresh_and_obstacles_age_out(multicast):
    async def body(world, cmd, data):
        pose = MocapPose(config(cmd, data, multicast=multicast), flight=None)
        pose.open()
        try:
            await wait_until(lambda: pose.latest() is not None and pose.obstacles(), 3.0, "no mocap pose/obstacle")
            s = pose.latest()
            assert np.allclose(s.position, world.positions[1], atol=1e-6)
            assert time.monotonic() - s.t_rx < 0.1
            assert np.allclose(s.q_wxyz, frames.euler_zyx_to_quat(0.0, 0.0, 0.5).as_wxyz(), atol=1e-6)
            (oid, p2), = pose.obstacles()
            assert oid == MOCAP_OBSTACLE_ID_BASE and np.allclose(p2, world.positions[7][:2], atol=1e-6)

            # own body occluded: the pose stops being renewed (it ages; the failsafe decides)
            world.tracked[1] = False
            await asyncio.sleep(0.05)
            t_lost = pose.latest().t_rx
            await asyncio.sleep(0.2)
            assert pose.latest().t_rx == t_lost
            assert pose.stats.bodies_untracked > 0
            world.tracked[1] = True
            await wait_until(lambda: time.monotonic() - pose.latest().t_rx < 0.05, 1.0, "pose not fresh again")

            # obstacle occluded: kept while younger than pose_stale_hold_s, then no longer trusted
            # (judged by the age of its last tracked frame around each call: robust to a loaded machine)
            world.tracked[7] = False
            await asyncio.sleep(0.05)
            kept = gone = 0
            deadline = time.monotonic() + HOLD_S + 1.0
            while not gone:
                assert time.monotonic() < deadline, "an untracked obstacle is trusted forever"
                rx = pose.client.latest("pillar").received_at
                t_before = time.monotonic()
                present = bool(pose.obstacles())
                t_after = time.monotonic()
                if t_after - rx < HOLD_S:
                    assert present, f"obstacle dropped at age {t_after - rx:.3f} s < {HOLD_S} s"
                    kept += 1
                elif t_before - rx > HOLD_S:
                    assert not present, f"obstacle still trusted at age {t_before - rx:.3f} s > {HOLD_S} s"
                    gone += 1
                await asyncio.sleep(0.01)
            assert kept > 0
            world.tracked[7] = True
            await wait_until(lambda: len(pose.obstacles()) == 1, 1.0, "obstacle not back once tracked")
        finally:
            pose.close()

    run_with_server(multicast, body)


def test_vision_forwarded_at_most_every_vision_period_and_only_tracked():
    async def body(world, cmd, data):
        flight = RecordingFlight()
        pose = MocapPose(config(cmd, data, multicast=True, forward=True), flight=flight)
        pose.open()
        try:
            await wait_until(lambda: len(flight.sent) > 2, 3.0, "no vision estimate sent")
            await asyncio.sleep(0.5)                       # 200 Hz stream, 50 Hz forwarding
            times = np.array([t for t, _, _ in flight.sent])
            # gated on receive times, recorded here at the call: allow scheduling jitter, not a
            # 200 Hz pass-through (5 ms apart)
            assert np.all(np.diff(times) >= 0.8 * VISION_PERIOD_S)
            rate = (len(times) - 1) / (times[-1] - times[0])
            assert 25.0 < rate <= 1.05 / VISION_PERIOD_S
            assert pose.frames > 1.5 * len(times)
            _, p, q = flight.sent[-1]
            assert np.allclose(p, world.positions[1], atol=1e-6)
            assert np.allclose(q.as_wxyz(), frames.euler_zyx_to_quat(0.0, 0.0, 0.5).as_wxyz(), atol=1e-6)
            world.tracked[1] = False
            await asyncio.sleep(0.05)
            n = len(flight.sent)
            await asyncio.sleep(0.2)
            assert len(flight.sent) == n, "an untracked frame went to the autopilot"
        finally:
            pose.close()
        assert pose.vision_sent == len(flight.sent) and pose.vision_errors == 0

    run_with_server(True, body)


def test_failing_vision_call_is_counted_and_the_pose_goes_on():
    async def body(world, cmd, data):
        flight = RecordingFlight(fail=True)
        pose = MocapPose(config(cmd, data, multicast=False, forward=True), flight=flight)
        pose.open()
        try:
            await wait_until(lambda: pose.vision_errors >= 3, 3.0, "vision errors not counted")
            assert pose.vision_sent == 0
            assert time.monotonic() - pose.latest().t_rx < 0.1
        finally:
            pose.close()

    run_with_server(False, body)


def test_open_names_the_address_it_cannot_bind_and_close_is_idempotent():
    cmd, data = _ports(2)
    cfg = config(cmd, data, multicast=False)
    import dataclasses
    bad = dataclasses.replace(cfg, mocap=dataclasses.replace(cfg.mocap, local_address="192.0.2.1"))
    pose = MocapPose(bad, flight=None)
    with pytest.raises(OSError, match="192.0.2.1"):
        pose.open()
    pose.close()
    assert pose.latest() is None and pose.obstacles() == []
