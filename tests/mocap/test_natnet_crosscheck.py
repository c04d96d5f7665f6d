"""Cross-check against an independent NatNet parser from PyPI (new-natnet-client 4.1.2,
its DataUnpackerV4_1), when it is installed: the same 4.1 bytes must decode to the same
numbers in both. Not a dependency of the project; CI skips this unless it is installed:
    pip install --target DIR new-natnet-client==4.1.2 && PYTHONPATH=DIR pytest tests/mocap
"""

import logging

import pytest

from companion.frames import Quaternion
from companion.mocap import natnet as nn
from test_natnet_parser import full_41_frame_payload

unpackers = pytest.importorskip("new_natnet_client.Unpackers")
logging.getLogger().setLevel(logging.WARNING)  # that package configures DEBUG logging at import


def _compare(payload: bytes):
    ours = nn.parse_frame_of_data(payload, nn.NATNET_4_1)
    theirs = unpackers.DataUnpackerV4_1.unpack_mocap_data(payload)
    assert theirs.prefix_data.frame_number == ours.frame_number
    rbs = theirs.rigid_body_data.rigid_bodies
    assert [r.id for r in rbs] == [b.id for b in ours.rigid_bodies]
    for r, b in zip(rbs, ours.rigid_bodies):
        assert (r.pos.x, r.pos.y, r.pos.z) == b.position
        assert (r.rot.x, r.rot.y, r.rot.z, r.rot.w) == b.orientation.as_xyzw()
        assert r.err == b.mean_error and r.tracking == b.tracking_valid
    assert theirs.labeled_marker_data.num_markers == len(ours.labeled_markers)
    assert theirs.skeleton_data.num_skeletons == len(ours.skeletons)
    s = theirs.suffix_data
    assert (s.time_code, s.time_code_sub, s.timestamp) == (ours.timecode, ours.timecode_sub, ours.timestamp)
    assert (s.camera_mid_exposure, s.stamp_data, s.stamp_transmit) == (
        ours.camera_mid_exposure, ours.camera_data_received, ours.transmit)
    assert (s.recording, s.tracked_models_changed) == (ours.recording, ours.tracked_models_changed)
    return ours


def test_hand_built_41_frame_decodes_the_same():
    # without a skeleton: new-natnet-client 4.1.2 fails on skeletons (its Skeleton type lacks
    # the id field it passes); ours are checked in test_natnet_parser.test_full_41_frame
    ours = _compare(full_41_frame_payload(with_skeleton=False))
    assert ours.asset_count == 1 and ours.force_plate_count == 1 and ours.device_count == 1


def test_our_encoder_output_decodes_the_same():
    frame = nn.FrameOfData(
        9, tuple(nn.RigidBodySample(i, (0.1 * i, 1.5, -0.25), Quaternion(0.9, 0.1, 0.2, 0.3).normalized(), 0.001, i != 2)
                 for i in range(1, 4)),
        timestamp=3.5, camera_mid_exposure=100, camera_data_received=150, transmit=400,
        precision_timestamp_s=1700000000, precision_timestamp_frac=7, tracked_models_changed=True)
    _compare(nn.split_packet(nn.encode_frame_of_data(frame, nn.NATNET_4_1)).payload)
