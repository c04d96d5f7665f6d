"""NatNet packet parser: real Motive bytes, every block of a 4.1 frame, truncation fuzz.

The NatNet 3.0 fixture below is rebuilt field by field (with struct, not with our
encoder) from a packet captured from Motive 2.1 and published with the BSD-3 licensed
python_natnet project (mje-nz/python_natnet, test_data/mocapframe_packet_v3.bin,
values cross-checked there against OptiTrack's SampleClient). When that repository's
snapshot is on this machine the rebuilt bytes are also compared with the capture.
"""

import math
import struct
import subprocess
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.frames import Quaternion
from companion.mocap import natnet as nn

V30 = nn.NatNetVersion(3, 0)
V40 = nn.NatNetVersion(4, 0)
V41 = nn.NatNetVersion(4, 1)

# ------------------------------------------------------------------ Motive 2.1 capture

_LEGACY = [
    (0.12721621990203857, 1.5050275325775146, -0.8858283758163452),
    (0.20898520946502686, 1.4832806587219238, -0.7121866345405579),
    (-0.04574164003133774, 1.4310429096221924, -0.8313022255897522),
    (0.18133828043937683, 1.4358338117599487, -0.6535942554473877),
    (0.32139891386032104, 1.4146512746810913, -0.7529537677764893),
]
_RB = (2, 0.17444664239883423, 1.4471313953399658, -0.7343040108680725,
       -0.05459423363208771, 0.509948194026947, 0.04370357096195221, -0.8573576807975769,
       0.0005152203375473619, 1)
_LABELED = [
    (131073, *_LEGACY[0], 0.021439820528030396, 10, 0.00020748283714056015),
    (131074, *_LEGACY[1], 0.020884789526462555, 10, 0.000539067666977644),
    (131075, *_LEGACY[2], 0.020809074863791466, 10, 0.000689117528963834),
    (131076, *_LEGACY[3], 0.019269507378339767, 10, 0.0003837273397948593),
    (131077, *_LEGACY[4], 0.021224740892648697, 10, 0.0006357387755997479),
    (50007, 0.17081165313720703, 1.5076590776443481, -0.840234637260437, 0.0201573446393013, 18, 0.0005593782989308238),
]


def motive21_frame_packet() -> bytes:
    p = struct.pack("<i", 162734)
    p += struct.pack("<i", 0)  # marker sets
    p += struct.pack("<i", len(_LEGACY)) + b"".join(struct.pack("<3f", *m) for m in _LEGACY)
    p += struct.pack("<i", 1) + struct.pack("<i3f4ffh", *_RB)
    p += struct.pack("<i", 0)  # skeletons
    p += struct.pack("<i", len(_LABELED)) + b"".join(struct.pack("<i3ffhf", *m) for m in _LABELED)
    p += struct.pack("<ii", 0, 0)  # force plates, devices
    p += struct.pack("<IIdQQQh", 0, 0, 1356.1166666666666, 1416497730518, 1416497745808, 1416497748722, 0)
    p += struct.pack("<i", 0)  # end-of-data tag
    return struct.pack("<HH", 7, len(p)) + p


def motive21_server_info_packet() -> bytes:
    p = b"Motive".ljust(256, b"\0") + bytes([2, 1, 0, 0, 3, 0, 0, 0])
    p += struct.pack("<QHB4B", 3312787, 1511, 1, 239, 255, 42, 99)
    return struct.pack("<HH", 1, len(p)) + p


def _captured(name: str) -> bytes | None:
    repo = Path("/work/.mirror/mje-nz+python_natnet/repo")
    if not repo.exists():
        return None
    out = subprocess.run(["git", "--git-dir", str(repo), "show", f"HEAD:test_data/{name}"], capture_output=True)
    return out.stdout if out.returncode == 0 else None


def test_motive21_frame_fields():
    pkt = nn.split_packet(motive21_frame_packet())
    assert pkt.message_id == nn.MSG_FRAME_OF_DATA
    frame = nn.parse_frame_of_data(pkt.payload, V30)
    assert frame.frame_number == 162734
    assert frame.legacy_marker_count == 5 and frame.marker_set_names == ()
    (body,) = frame.rigid_bodies
    assert body.id == 2
    assert body.position == pytest.approx((0.1744466, 1.4471314, -0.7343040))
    # NatNet order qx qy qz qw -> Quaternion(w, x, y, z)
    assert body.orientation.as_xyzw() == pytest.approx((-0.05459423, 0.5099482, 0.04370357, -0.8573577))
    assert body.mean_error == pytest.approx(0.0005152203)
    assert body.tracking_valid
    assert len(frame.labeled_markers) == 6
    assert frame.labeled_markers[5].id == 50007 and frame.labeled_markers[5].params == 18
    assert frame.timestamp == pytest.approx(1356.117, abs=1e-3)
    assert frame.camera_mid_exposure == 1416497730518
    assert frame.transmit == 1416497748722
    assert frame.latency_s(3312787) == pytest.approx((1416497748722 - 1416497730518) / 3312787)
    assert frame.latency_s(None) is None
    assert not frame.recording and not frame.tracked_models_changed


def test_motive21_server_info():
    info = nn.parse_server_info(nn.split_packet(motive21_server_info_packet()).payload)
    assert info.app_name == "Motive"
    assert info.app_version == nn.NatNetVersion(2, 1)
    assert info.natnet_version == nn.NatNetVersion(3, 0)
    assert info.clock_hz == 3312787
    assert (info.data_port, info.multicast, info.multicast_group) == (1511, True, "239.255.42.99")
    # our encoder writes the same bytes as Motive
    assert nn.encode_server_info(info) == motive21_server_info_packet()


def test_rebuilt_fixtures_equal_the_capture():
    frame = _captured("mocapframe_packet_v3.bin")
    info = _captured("serverinfo_packet_v3.bin")
    connect = _captured("connect_packet_v3.bin")
    if frame is None:
        pytest.skip("python_natnet snapshot not on this machine (the rebuilt fixture is still tested)")
    assert frame == motive21_frame_packet()
    # Motive leaves garbage after the name's NUL; compare the fields around it
    built = motive21_server_info_packet()
    assert info[:11] == built[:11] and info[260:] == built[260:]
    # NatNetLib's own connect request: the sender layout our encode_connect writes
    ours = nn.encode_connect("NatNetLib", nn.NatNetVersion(3, 0))
    assert len(connect) == len(ours) and connect[:4 + 256] == ours[:4 + 256] and connect[-4:] == ours[-4:]
    name, version = nn.parse_connect(nn.split_packet(connect).payload)
    assert (name, version) == ("NatNetLib", nn.NatNetVersion(3, 0))


def test_captured_occluded_frame_and_model_definitions():
    occluded = _captured("mocapframe_packet_occluded_v3.bin")
    modeldef = _captured("modeldef_packet_v3.bin")
    if occluded is None:
        pytest.skip("python_natnet snapshot not on this machine")
    frame = nn.parse_frame_of_data(nn.split_packet(occluded).payload, V30)
    assert frame.frame_number == 269007
    assert frame.marker_set_names == ("FakeTree", "all")
    defs = nn.parse_model_definitions(nn.split_packet(modeldef).payload, V30)
    assert defs.rigid_body_ids() == {"RaceQuad": 2}
    assert defs.marker_set_names == ("RaceQuad", "all")
    assert defs.rigid_bodies[0].marker_count == 5 and defs.complete


# ------------------------------------------------------------------ NatNet 4.1, every block


def _sized(count: int, body: bytes) -> bytes:
    return struct.pack("<ii", count, len(body)) + body


def full_41_frame_payload(with_skeleton: bool = True) -> bytes:
    """A 4.1 frame with something in every block, built by hand from the layout."""
    rb = lambda i, x: struct.pack("<i3f4ffh", i, x, 1.0, 2.0, 0.0, 0.0, 0.0, 1.0, 0.001, 1)  # noqa: E731
    p = struct.pack("<i", 4242)
    p += _sized(2, b"drone1\0" + struct.pack("<i", 2) + struct.pack("<6f", *range(6))
                + b"all\0" + struct.pack("<i", 1) + struct.pack("<3f", 9, 9, 9))
    p += _sized(3, struct.pack("<9f", *range(9)))  # legacy markers
    p += _sized(2, rb(7, 0.5) + struct.pack("<i3f4ffh", 9, -1.0, 0.0, 0.0, 0.1, 0.2, 0.3, 0.9, 0.002, 0))
    if with_skeleton:
        p += _sized(1, struct.pack("<ii", 3, 2) + rb(0x30001, 0.1) + rb(0x30002, 0.2))  # skeleton
    else:
        p += _sized(0, b"")
    p += _sized(1, struct.pack("<ii", 11, 1) + rb(1, 0.0) + struct.pack("<i", 1) + struct.pack("<i3ffhf", 5, 0, 0, 0, 0.01, 0, 0.0))
    p += _sized(1, struct.pack("<i3ffhf", 0x70002, 1.0, 2.0, 3.0, 0.02, 11, 0.0001))
    p += _sized(1, struct.pack("<ii", 1, 2) + struct.pack("<i2f", 2, 1.5, 2.5) + struct.pack("<i", 0))  # force plate
    p += _sized(1, struct.pack("<ii", 2, 1) + struct.pack("<i3f", 3, 0.1, 0.2, 0.3))  # device
    p += struct.pack("<IIdQQQ", 5, 6, 12.5, 1_000_000, 1_000_500, 1_002_000)
    p += struct.pack("<II", 1700000000, 123) + struct.pack("<h", 3) + struct.pack("<i", 0)
    return p


def test_full_41_frame():
    frame = nn.parse_frame_of_data(full_41_frame_payload(), V41)
    assert frame.frame_number == 4242
    assert frame.marker_set_names == ("drone1", "all")
    assert frame.legacy_marker_count == 3
    assert [b.id for b in frame.rigid_bodies] == [7, 9]
    assert frame.rigid_bodies[0].position == (0.5, 1.0, 2.0) and frame.rigid_bodies[0].tracking_valid
    assert not frame.rigid_bodies[1].tracking_valid
    q = frame.rigid_bodies[1].orientation
    assert q.as_xyzw() == pytest.approx((0.1, 0.2, 0.3, 0.9))
    assert frame.skeletons[0].id == 3 and [b.id for b in frame.skeletons[0].bones] == [0x30001, 0x30002]
    assert frame.asset_count == 1 and frame.force_plate_count == 1 and frame.device_count == 1
    assert frame.labeled_markers[0].id == 0x70002
    assert (frame.timecode, frame.timecode_sub, frame.timestamp) == (5, 6, 12.5)
    assert (frame.precision_timestamp_s, frame.precision_timestamp_frac) == (1700000000, 123)
    assert frame.recording and frame.tracked_models_changed
    assert frame.latency_s(1_000_000) == pytest.approx(0.002)


def test_41_block_size_mismatch_is_an_error():
    bad = bytearray(full_41_frame_payload())
    # rigid-body block: count at a known offset; grow its declared size by 2
    off = bad.find(struct.pack("<ii", 2, 76))
    assert off > 0
    struct.pack_into("<ii", bad, off, 2, 78)
    with pytest.raises(nn.NatNetParseError):
        nn.parse_frame_of_data(bytes(bad), V41)


def test_model_definitions_41_skip_unknown_by_size():
    rb_body = b"drone_4\0" + struct.pack("<ii3f", 4, -1, 0, 0, 0) + struct.pack("<i", 1) + struct.pack("<3f", 0.1, 0, 0) + struct.pack("<i", 0) + b"Marker1\0"
    cam = b"cam0\0" + struct.pack("<7f", *range(7))
    ms = b"drone_4\0" + struct.pack("<i", 1) + b"Marker1\0"
    p = struct.pack("<i", 3)
    p += struct.pack("<ii", nn.DATASET_MARKER_SET, len(ms)) + ms
    p += struct.pack("<ii", nn.DATASET_CAMERA, len(cam)) + cam
    p += struct.pack("<ii", nn.DATASET_RIGID_BODY, len(rb_body)) + rb_body
    defs = nn.parse_model_definitions(p, V41)
    assert defs.rigid_body_ids() == {"drone_4": 4}
    assert defs.marker_set_names == ("drone_4",)
    assert defs.skipped == 1 and defs.complete


def test_model_definitions_pre41_stop_at_unsizable_type():
    rb_body = b"a\0" + struct.pack("<ii3f", 1, -1, 0, 0, 0) + struct.pack("<i", 0)
    p = struct.pack("<i", 2) + struct.pack("<i", nn.DATASET_RIGID_BODY) + rb_body + struct.pack("<i", nn.DATASET_FORCE_PLATE) + b"\0" * 40
    defs = nn.parse_model_definitions(p, V40)
    assert defs.rigid_body_ids() == {"a": 1} and not defs.complete


# ------------------------------------------------------------------ encoder round trips


def _frame(n_bodies=2):
    bodies = tuple(
        nn.RigidBodySample(i + 1, (0.25 * i, 1.5, -0.5), Quaternion(1.0, 0.0, 0.0, 0.0), 0.0005, i % 2 == 0)
        for i in range(n_bodies)
    )
    return nn.FrameOfData(77, bodies, camera_mid_exposure=10, camera_data_received=20, transmit=30, timestamp=1.25)


@pytest.mark.parametrize("version", [V30, V40, V41])
def test_encoder_round_trip(version):
    frame = _frame()
    out = nn.parse_frame_of_data(nn.split_packet(nn.encode_frame_of_data(frame, version)).payload, version)
    assert out.frame_number == 77
    assert [(b.id, b.position, b.tracking_valid) for b in out.rigid_bodies] == [
        (b.id, b.position, b.tracking_valid) for b in frame.rigid_bodies
    ]
    assert (out.camera_mid_exposure, out.transmit, out.timestamp) == (10, 30, 1.25)


def test_model_definitions_round_trip():
    bodies = [nn.RigidBodyDescription("RP1", 2, -1, (0.0, 0.0, 0.0)), nn.RigidBodyDescription("obstacle_a", 9, -1, (0.0, 0.0, 0.0))]
    for version in (V30, V41):
        defs = nn.parse_model_definitions(nn.split_packet(nn.encode_model_definitions(bodies, version)).payload, version)
        assert defs.rigid_body_ids() == {"RP1": 2, "obstacle_a": 9}


def test_connect_round_trip():
    name, version = nn.parse_connect(nn.split_packet(nn.encode_connect("companion", V41)).payload)
    assert (name, version) == ("companion", V41)
    assert nn.split_packet(nn.encode_request_model_definitions()) == nn.Packet(nn.MSG_REQUEST_MODEL_DEFS, b"")


# ------------------------------------------------------------------ hostile input


def test_header_errors():
    with pytest.raises(nn.NatNetParseError, match="header"):
        nn.split_packet(b"\x07")
    with pytest.raises(nn.NatNetParseError, match="declares"):
        nn.split_packet(struct.pack("<HH", 7, 100) + b"\0" * 10)


def test_implausible_count_is_an_error_not_a_huge_loop():
    p = struct.pack("<i", 1) + struct.pack("<i", 0) + struct.pack("<i", 0) + struct.pack("<i", 2**30)
    with pytest.raises(nn.NatNetParseError, match="implausible"):
        nn.parse_frame_of_data(p, V30)


def test_old_versions_refused_clearly():
    with pytest.raises(nn.NatNetParseError, match="not supported"):
        nn.parse_frame_of_data(b"", nn.NatNetVersion(2, 9))


_GOOD_PAYLOADS = [
    (nn.split_packet(motive21_frame_packet()).payload, V30),
    (full_41_frame_payload(), V41),
]


@pytest.mark.parametrize("payload,version", _GOOD_PAYLOADS)
def test_every_truncation_is_a_parse_error(payload, version):
    # Cutting anywhere before the suffix's params must fail cleanly, never crash.
    minimal = len(payload) - 4  # the end-of-data tag is optional
    for cut in range(minimal):
        with pytest.raises(nn.NatNetParseError):
            nn.parse_frame_of_data(payload[:cut], version)
    nn.parse_frame_of_data(payload[:minimal], version)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    which=st.sampled_from(range(len(_GOOD_PAYLOADS))),
    flips=st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), max_size=8),
    cut=st.integers(0, 10_000),
)
def test_fuzzed_frames_parse_or_raise_parse_error(which, flips, cut):
    payload, version = _GOOD_PAYLOADS[which]
    buf = bytearray(payload)
    for pos, val in flips:
        buf[pos % len(buf)] = val
    data = bytes(buf[: cut % (len(buf) + 1)])
    try:
        frame = nn.parse_frame_of_data(data, version)
    except nn.NatNetParseError:
        return
    for rb in frame.rigid_bodies:  # whatever parsed has the right shape
        assert len(rb.position) == 3 and isinstance(rb.tracking_valid, bool)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600), st.sampled_from([V30, V40, V41]))
def test_random_bytes_never_crash_any_parser(data, version):
    for parse in (
        lambda d: nn.parse_frame_of_data(d, version),
        lambda d: nn.parse_model_definitions(d, version),
        nn.parse_server_info,
        nn.split_packet,
    ):
        try:
            parse(data)
        except nn.NatNetParseError:
            pass


def test_is_finite_sample():
    good = nn.RigidBodySample(1, (0.0, 0.0, 0.0), Quaternion.identity(), 0.0, True)
    bad = nn.RigidBodySample(1, (math.nan, 0.0, 0.0), Quaternion.identity(), 0.0, True)
    assert nn.is_finite_sample(good) and not nn.is_finite_sample(bad)
