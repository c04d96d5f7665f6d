"""The virtual OptiTrack, read as a NatNet client reads Motive 3.x (NatNet 4.1).

`Reader` below is written from the published packet layout on its own (it shares no code
with sitl/natnet.py); the companion's parser (companion.mocap.natnet, H4) must agree with it.
"""

import socket
import struct
import time

import pytest

from sitl.faults import send_fault

from sitl_procs import REPO, free_udp_block, run_sitl

pytestmark = pytest.mark.slow
SCENARIO = f"{REPO}/configs/scenarios/paper-test1.yaml"


class Reader:
    """Minimal NatNet 4.1 decoder: header, server info, rigid-body model defs and frames."""

    def __init__(self, data: bytes):
        self.message_id, n = struct.unpack_from("<HH", data)
        self.payload = data[4:4 + n]
        assert len(self.payload) == n, "byte count disagrees with the datagram"
        self.pos = 0

    def take(self, fmt):
        vals = struct.unpack_from("<" + fmt, self.payload, self.pos)
        self.pos += struct.calcsize("<" + fmt)
        return vals

    def cstr(self):
        end = self.payload.index(b"\0", self.pos)
        s = self.payload[self.pos:end].decode()
        self.pos = end + 1
        return s

    def server_info(self):
        name = self.payload[:256].split(b"\0")[0].decode()
        self.pos = 256
        app = self.take("4B")
        natnet = self.take("4B")
        clock, data_port, multicast = self.take("QHB")
        group = socket.inet_ntoa(self.payload[self.pos:self.pos + 4])
        return dict(name=name, app=app, natnet=natnet, clock=clock, data_port=data_port,
                    multicast=bool(multicast), group=group)

    def model_defs(self):
        (n,) = self.take("i")
        bodies = {}
        for _ in range(n):
            kind, size = self.take("ii")
            start = self.pos
            if kind == 1:
                name = self.cstr()
                rid, parent, ox, oy, oz, nmarkers = self.take("ii3fi")
                bodies[rid] = name
            self.pos = start + size
        return bodies

    def frame(self):
        (frame_number,) = self.take("i")
        blocks = {}
        for block in ("marker_sets", "legacy", "rigid_bodies", "skeletons", "assets", "labeled", "plates", "devices"):
            count, size = self.take("ii")
            if block == "rigid_bodies":
                end = self.pos + size
                bodies = {}
                for _ in range(count):
                    rid, x, y, z, qx, qy, qz, qw, err, params = self.take("i3f4ffh")
                    bodies[rid] = dict(p=(x, y, z), q=(qx, qy, qz, qw), err=err, tracked=bool(params & 1))
                assert self.pos == end, "rigid body block size disagrees with its bodies"
                blocks[block] = bodies
            else:
                assert count == 0
                self.pos += size
        tc, tcs, ts, mid, recv, tx, prec_s, prec_f, params, eod = self.take("IIdQQQIIhi")
        assert self.pos == len(self.payload), "bytes left after the frame suffix"
        return frame_number, blocks["rigid_bodies"], ts


def request(sock, port, message_id, want, timeout=2.0):
    sock.sendto(struct.pack("<HH", message_id, 0), ("127.0.0.1", port))
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        data, _ = sock.recvfrom(65536)
        r = Reader(data)
        if r.message_id == want:
            return r, data
    raise AssertionError(f"no NatNet message {want}")


def motive_from_world(x, y, z):
    return (x, z, -y)   # Motive Y-up: world x = Mx, world y = -Mz, world z = My


def test_unicast_connect_model_defs_and_frames_from_a_scenario():
    cmd_port = free_udp_block(8)
    data_port, base = cmd_port + 1, cmd_port + 2
    with run_sitl("--scenario", SCENARIO, "--base-port", str(base), "--natnet", "--natnet-unicast",
                  "--natnet-command-port", str(cmd_port), "--natnet-data-port", str(data_port)) as s:
        nat = s.ready["natnet"]
        assert nat["command_port"] == cmd_port and nat["multicast_group"] is None
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.settimeout(2.0)
        sock.bind(("127.0.0.1", 0))
        try:
            r, _ = request(sock, cmd_port, 0, 1)
            info = r.server_info()
            assert info["natnet"] == (4, 1, 0, 0) and info["data_port"] == data_port and not info["multicast"]
            r, _ = request(sock, cmd_port, 4, 5)
            bodies = r.model_defs()
            assert [bodies[i] for i in range(1, 7)] == [f"drone{i}" for i in range(1, 7)]
            assert bodies[101] == "obstacle1" and bodies[200] == "target"
            # frames stream to the client's command socket (unicast)
            seen = []
            while len(seen) < 5:
                data, _ = sock.recvfrom(65536)
                r = Reader(data)
                if r.message_id == 7:
                    seen.append((data, r.frame()))
            numbers = [f[1][0] for f in seen]
            assert numbers == sorted(numbers) and len(set(numbers)) == 5
            raw, (_, rbs, ts) = seen[-1]
            starts = [v["start"] for v in s.ready["vehicles"]]
            for i, start in enumerate(starts):
                assert rbs[i + 1]["p"] == pytest.approx(motive_from_world(*start), abs=1e-5)
                assert rbs[i + 1]["tracked"]
            assert rbs[101]["p"] == pytest.approx(motive_from_world(3.0, 0.0, 0.0), abs=1e-6)
            assert rbs[200]["p"] == pytest.approx(motive_from_world(6.0, 0.0, 0.0), abs=1e-6)
            # the companion's own parser (H4) reads the same numbers
            natnet = pytest.importorskip("companion.mocap.natnet")
            frame = natnet.parse_frame_of_data(natnet.split_packet(raw).payload, natnet.NATNET_4_1)
            theirs = {rb.id: rb for rb in frame.rigid_bodies}
            assert set(theirs) == set(rbs)
            for rid, rb in rbs.items():
                assert theirs[rid].position == pytest.approx(rb["p"])
                assert theirs[rid].tracking_valid == rb["tracked"]

            # a stopped body: untracked (kept, valid bit cleared), then absent, then back
            send_fault(s.control_port, 0, "stop_mocap")
            assert not latest_frame(sock)[1]["tracked"]
            send_fault(s.control_port, 0, "stop_mocap", mode="absent")
            assert 1 not in latest_frame(sock)
            send_fault(s.control_port, 0, "restore")
            assert latest_frame(sock)[1]["tracked"]
        finally:
            sock.close()


def latest_frame(sock):
    """Rigid bodies of the newest frame, after dropping those sent before a fault took effect."""
    end = time.monotonic() + 0.3
    got = None
    while time.monotonic() < end:
        data, _ = sock.recvfrom(65536)
        r = Reader(data)
        if r.message_id == 7:
            got = r.frame()[1]
    return got


def test_multicast_on_loopback():
    cmd_port = free_udp_block(3)
    data_port, base = cmd_port + 1, cmd_port + 2
    with run_sitl("--vehicles", "1", "--base-port", str(base), "--natnet",
                  "--natnet-command-port", str(cmd_port), "--natnet-data-port", str(data_port)) as s:
        group = s.ready["natnet"]["multicast_group"]
        assert group == "239.255.42.99"
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(("", data_port))
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                        socket.inet_aton(group) + socket.inet_aton("127.0.0.1"))
        sock.settimeout(2.0)
        try:
            r = Reader(sock.recvfrom(65536)[0])
            assert r.message_id == 7
            _, rbs, _ = r.frame()
            assert rbs[1]["p"] == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
        finally:
            sock.close()


def test_an_independent_natnet_client_from_pypi_reads_the_stream():
    """natnet (PyPI, MIT, T. Schneider) as a third reader; skipped where it is not installed."""
    natnet = pytest.importorskip("natnet")
    cmd_port = free_udp_block(4)
    with run_sitl("--vehicles", "2", "--base-port", str(cmd_port + 2), "--natnet", "--natnet-unicast",
                  "--natnet-command-port", str(cmd_port), "--natnet-data-port", str(cmd_port + 1)):
        frames, descs = [], []
        client = natnet.NatNetClient(server_ip_address="127.0.0.1", local_ip_address="127.0.0.1",
                                     command_port=cmd_port, data_port=cmd_port + 1, use_multicast=False)
        client.on_data_description_received_event.handlers.append(descs.append)
        client.on_data_frame_received_event.handlers.append(frames.append)
        with client:
            client.request_modeldef()
            for _ in range(10):
                time.sleep(0.1)
                client.update_sync()
        assert frames and descs
        assert [(d.name, d.id_num) for d in descs[-1].rigid_bodies] == [("drone1", 1), ("drone2", 2)]
        bodies = {rb.id_num: rb for rb in frames[-1].rigid_bodies}
        assert bodies[2].pos == pytest.approx(motive_from_world(0.0, 1.0, 0.0), abs=1e-6)
        assert bodies[1].tracking_valid and bodies[2].tracking_valid
