"""The asyncio NatNet client against real UDP sockets on loopback: the SITL stub's virtual
OptiTrack (an independent NatNet 4.1 server written by another hand), multicast and
unicast, names, Y-up mapping, occlusion, and garbage packets counted and dropped."""

import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion import frames
from companion.swarm.ports import PortAllocator
from companion.mocap import natnet as nn
from companion.mocap.client import NatNetClient, NatNetConfig

sitl_natnet = pytest.importorskip("sitl.natnet")

# the project's allocator: never the same port twice, free for TCP and UDP, below the
# ephemeral range; reservations released at once so that the servers can bind them
PORTS = PortAllocator()


def _ports(n):
    ports = PORTS.many(n)
    PORTS.release()
    return ports

ROOT = Path(__file__).resolve().parents[2]


class World:
    """Bodies in the world frame, served in Motive's Y-up axes as the SITL stub does."""

    def __init__(self):
        self.positions = {1: np.array([1.0, 2.0, 1.5]), 2: np.array([-0.5, 0.25, 1.0])}
        self.yaw = {1: 0.5, 2: -1.0}
        self.tracked = {1: True, 2: True}

    def definitions(self):
        return [sitl_natnet.RigidBodyDef(1, "RP1", 0), sitl_natnet.RigidBodyDef(2, "RP2", 1)]

    def bodies(self):
        out = []
        for i, p in self.positions.items():
            q = frames.world_quat_to_motive(frames.euler_zyx_to_quat(0.0, 0.0, self.yaw[i]))
            out.append(sitl_natnet.RigidBodySample(i, tuple(frames.world_to_motive(p)), (q.x, q.y, q.z, q.w),
                                                   tracked=self.tracked[i]))
        return out


async def _serve(multicast: bool, **server_kw):
    cmd_port, data_port = _ports(2)
    world = World()
    server = sitl_natnet.NatNetServer(world.definitions, world.bodies, command_port=cmd_port, data_port=data_port,
                                      multicast=multicast, rate_hz=200.0, **server_kw)
    await server.start()
    cfg = NatNetConfig(multicast_group=nn.DEFAULT_MULTICAST_GROUP if multicast else None,
                       command_port=cmd_port, data_port=data_port, connect_timeout_s=6.0, keepalive_s=0.2)
    return world, server, cfg


@pytest.mark.parametrize("multicast", [True, False], ids=["multicast", "unicast"])
def test_reads_bodies_by_name_and_id_in_world_frame(multicast):
    async def main():
        world, server, cfg = await _serve(multicast)
        try:
            async with NatNetClient(cfg) as mocap:
                assert mocap.server_info is not None and mocap.version == nn.NatNetVersion(4, 1)
                assert mocap.body_id("RP2") == 2
                pose = await mocap.wait_for_body("RP1", 8.0)
                assert np.allclose(pose.position, world.positions[1], atol=1e-6)
                assert pose.name == "RP1" and pose.tracking_valid
                _, _, yaw = frames.quat_to_euler_zyx(pose.orientation)
                assert yaw == pytest.approx(0.5, abs=1e-6)
                pose2 = await mocap.wait_for_body(2, 8.0)
                assert np.allclose(pose2.position, world.positions[2], atol=1e-6)
                assert pose.motive_latency_s is None or pose.motive_latency_s >= 0
                # the stream keeps coming: frame numbers advance
                f0 = pose.frame_number
                world.positions[1] = np.array([1.5, 2.0, 1.5])
                for _ in range(100):
                    await asyncio.sleep(0.01)
                    if mocap.latest("RP1").frame_number > f0 + 3:
                        break
                assert mocap.latest("RP1").frame_number > f0
                assert np.allclose(mocap.latest("RP1").position, [1.5, 2.0, 1.5], atol=1e-6)
                assert mocap.stats.dropped.get("parse_error", 0) == 0
        finally:
            await server.stop()

    asyncio.run(main())


def test_unicast_keepalive_keeps_frames_coming():
    async def main():
        world, server, cfg = await _serve(False, unicast_ttl_s=0.3)  # server forgets silent clients after 0.3 s
        try:
            async with NatNetClient(cfg) as mocap:  # keep-alive every 0.2 s
                await mocap.wait_for_body("RP1", 8.0)
                await asyncio.sleep(1.0)
                assert mocap.latest("RP1").age_s() < 0.1
        finally:
            await server.stop()

    asyncio.run(main())


def test_occluded_body_ages_instead_of_repeating():
    async def main():
        world, server, cfg = await _serve(True)
        try:
            async with NatNetClient(cfg) as mocap:
                await mocap.wait_for_body("RP1", 8.0)
                world.tracked[1] = False
                await asyncio.sleep(0.05)
                t_lost = mocap.latest("RP1").received_at
                await asyncio.sleep(0.2)
                assert mocap.latest("RP1").received_at == t_lost      # no fresh tracked pose
                assert mocap.latest("RP1").age_s() >= 0.2
                raw = mocap.latest("RP1", tracked_only=False)
                assert raw.received_at > t_lost and not raw.tracking_valid
                assert mocap.stats.bodies_untracked > 0
                world.tracked[1] = True
                await asyncio.sleep(0.05)
                assert mocap.latest("RP1").age_s() < 0.05
        finally:
            await server.stop()

    asyncio.run(main())


def test_garbage_packets_counted_and_dropped_stream_goes_on():
    async def main():
        world, server, cfg = await _serve(False)
        try:
            async with NatNetClient(cfg) as mocap:
                await mocap.wait_for_body("RP1", 8.0)
                addr = mocap._command.get_extra_info("sockname")
                good = nn.encode_frame_of_data(nn.FrameOfData(1, (nn.RigidBodySample(
                    1, (0.0, 0.0, 0.0), frames.Quaternion.identity(), 0.0, True),)))
                junk = [b"", b"\x07", b"\x07\x00\xff\xff", good[:-9], good[:20], os.urandom(300),
                        struct_nan_frame()]
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                    for j in junk:
                        s.sendto(j, addr)
                await asyncio.sleep(0.1)
                assert mocap.stats.dropped["parse_error"] >= 5
                assert mocap.stats.dropped["non_finite_body"] >= 1
                frames_before = mocap.stats.frames
                await asyncio.sleep(0.1)
                assert mocap.stats.frames > frames_before          # still streaming
                assert np.allclose(mocap.latest("RP1").position, world.positions[1], atol=1e-6)
        finally:
            await server.stop()

    asyncio.run(main())


def struct_nan_frame():
    return nn.encode_frame_of_data(nn.FrameOfData(2, (nn.RigidBodySample(
        1, (float("nan"), 0.0, 0.0), frames.Quaternion.identity(), 0.0, True),)))


def test_no_server_is_not_fatal_and_wait_says_what_it_saw():
    async def main():
        cmd_port, data_port = _ports(2)
        cfg = NatNetConfig(command_port=cmd_port, data_port=data_port, connect_timeout_s=0.2)
        async with NatNetClient(cfg) as mocap:
            assert mocap.server_info is None and mocap.version == nn.NATNET_4_1
            with pytest.raises(TimeoutError, match="no tracked pose of rigid body 'RP9'"):
                await mocap.wait_for_body("RP9", 0.2)

    asyncio.run(main())


def test_sitl_process_virtual_optitrack_round_trip():
    """`sitl --natnet` in its own process group on free ports: our client reads each vehicle's
    body where the ready line says the vehicle starts."""
    cmd_port, data_port = _ports(2)
    mav = PORTS.block(2)  # consecutive: vehicle i sends to base + i
    PORTS.release()
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl.cli", "--vehicles", "2", "--base-port", str(mav[0]), "--natnet",
         "--natnet-command-port", str(cmd_port), "--natnet-data-port", str(data_port), "--control-port", "0"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        ready = json.loads(proc.stdout.readline())
        assert ready["event"] == "ready", ready
        starts = {v["index"] + 1: v["start"] for v in ready["vehicles"]}

        async def main():
            cfg = NatNetConfig(command_port=cmd_port, data_port=data_port,
                               multicast_group=(ready["natnet"] or {}).get("multicast_group", nn.DEFAULT_MULTICAST_GROUP))
            async with NatNetClient(cfg) as mocap:
                for body_id, start in starts.items():
                    pose = await mocap.wait_for_body(body_id, 5.0)
                    assert np.allclose(pose.position, start, atol=0.05), (body_id, pose.position, start)
                return mocap.model_definitions

        defs = asyncio.run(main())
        assert defs is not None and len(defs.rigid_bodies) >= 2
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def test_packets_from_a_sender_other_than_the_server_are_dropped_and_counted():
    """A well-formed frame from another host (127.0.0.2 here) must not move a body."""
    async def main():
        world, server, cfg = await _serve(False)
        try:
            async with NatNetClient(cfg) as mocap:
                await mocap.wait_for_body("RP1", 8.0)
                addr = mocap._command.get_extra_info("sockname")
                spoof = nn.encode_frame_of_data(nn.FrameOfData(1, (nn.RigidBodySample(
                    1, (9.0, 9.0, 9.0), frames.Quaternion.identity(), 0.0, True),)))
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                    s.bind(("127.0.0.2", 0))
                    for _ in range(5):
                        s.sendto(spoof, addr)
                        await asyncio.sleep(0.01)
                await asyncio.sleep(0.05)
                assert mocap.stats.dropped["foreign_sender"] == 5
                for body in (mocap.latest("RP1"), mocap.latest("RP1", tracked_only=False)):
                    assert np.allclose(body.position, world.positions[1], atol=1e-6)
                # the same frame from the server's address is read (the filter is by sender, not content)
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                    s.bind(("127.0.0.1", 0))
                    s.sendto(spoof, addr)
                    await asyncio.sleep(0.002)
                assert mocap.stats.dropped["foreign_sender"] == 5
        finally:
            await server.stop()

    asyncio.run(main())


def test_on_frame_sees_each_frame_and_a_failing_callback_is_counted():
    async def main():
        world, server, cfg = await _serve(True)
        seen = []

        def on_frame(poses, now):
            seen.append((sorted(poses), now))
            if len(seen) % 2:
                raise RuntimeError("consumer bug")

        try:
            async with NatNetClient(cfg, on_frame=on_frame) as mocap:
                await mocap.wait_for_body("RP1", 8.0)
                await asyncio.sleep(0.1)
                assert len(seen) == mocap.stats.frames and len(seen) > 5
                assert seen[-1][0] == [1, 2]
                assert mocap.stats.dropped["on_frame_error"] == (len(seen) + 1) // 2
                assert mocap.latest("RP1").age_s() < 0.05          # the stream goes on
        finally:
            await server.stop()

    asyncio.run(main())
