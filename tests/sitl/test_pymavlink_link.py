"""pymavlink (an independent MAVLink implementation with its own PX4 mode table) on the wire."""

import time

import pytest
from pymavlink import mavutil

M = mavutil.mavlink
pytestmark = pytest.mark.slow


def connect(port):
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=250, source_component=190)
    hb = m.wait_heartbeat(timeout=10)
    assert hb is not None
    return m, hb


def ack_for(m, command, timeout=2.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        msg = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
        if msg and msg.command == command:
            return msg
    return None


def mode_after(m, seconds, setpoint=None):
    """The last heartbeat mode name seen within `seconds` (streaming `setpoint` if given)."""
    end = time.monotonic() + seconds
    mode = None
    while time.monotonic() < end:
        if setpoint:
            setpoint()
        msg = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.05)
        if msg and msg.get_srcComponent() == 1:
            mode = mavutil.mode_string_v10(msg)
    return mode


def test_heartbeat_identity_and_an_ack_for_every_command(sitl_factory):
    with sitl_factory(2) as s:
        m, hb = connect(s.port(1))
        assert m.target_system == 2 and hb.get_srcComponent() == 1     # vehicle 1 is sysid 2
        assert hb.autopilot == M.MAV_AUTOPILOT_PX4 and hb.type == M.MAV_TYPE_QUADROTOR
        assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert mavutil.mode_string_v10(hb) == "LOITER"
        sysid = m.target_system
        # (command, params) -> expected result; unknown and not-flown commands are UNSUPPORTED, never silence
        cases = [
            (M.MAV_CMD_REQUEST_MESSAGE, (M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,), M.MAV_RESULT_ACCEPTED),
            (M.MAV_CMD_REQUEST_MESSAGE, (M.MAVLINK_MSG_ID_HOME_POSITION,), M.MAV_RESULT_ACCEPTED),
            (M.MAV_CMD_SET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50000), M.MAV_RESULT_ACCEPTED),
            (M.MAV_CMD_GET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,), M.MAV_RESULT_ACCEPTED),
            (M.MAV_CMD_DO_SET_MODE, (1, 4, 3), M.MAV_RESULT_ACCEPTED),                  # hold
            (M.MAV_CMD_DO_SET_MODE, (1, 4, 4), M.MAV_RESULT_UNSUPPORTED),               # mission: not flown
            (M.MAV_CMD_COMPONENT_ARM_DISARM, (1,), M.MAV_RESULT_ACCEPTED),
            (M.MAV_CMD_COMPONENT_ARM_DISARM, (0,), M.MAV_RESULT_ACCEPTED),              # on the ground: ok
            (M.MAV_CMD_NAV_LOITER_UNLIM, (), M.MAV_RESULT_UNSUPPORTED),
            (M.MAV_CMD_DO_FLIGHTTERMINATION, (1,), M.MAV_RESULT_DENIED),                # disarmed
            (31999, (), M.MAV_RESULT_UNSUPPORTED),
        ]
        for command, params, want in cases:
            p = list(params) + [0.0] * (7 - len(params))
            m.mav.command_long_send(sysid, 1, command, 0, *p)
            ack = ack_for(m, command)
            assert ack is not None, f"no COMMAND_ACK for {command}"
            assert ack.result == want, (command, params, ack.result)
            assert (ack.target_system, ack.target_component) == (250, 190)
        m.mav.command_long_send(sysid, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                0, 0, 0, 0, 0, 0)
        av = m.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=2)
        assert av is not None and av.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        # a command for another system id gets no answer from this vehicle
        m.mav.command_long_send(7, 1, 31998, 0, 0, 0, 0, 0, 0, 0, 0)
        assert ack_for(m, 31998, timeout=1.0) is None
        m.close()


def test_offboard_loss_failsafe_falls_to_position_mode(sitl_factory):
    with sitl_factory(1, "--param", "COM_OF_LOSS_T=0.5") as s:
        m, _ = connect(s.port(0))
        sysid = m.target_system

        def setpoint():
            m.mav.set_position_target_local_ned_send(0, sysid, 1, M.MAV_FRAME_LOCAL_NED, 0x9C7,
                                                     0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        m.mav.command_long_send(sysid, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        # without setpoints, armed: offboard is refused
        m.mav.command_long_send(sysid, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
        assert ack_for(m, M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_TEMPORARILY_REJECTED
        mode_after(m, 0.5, setpoint)
        m.mav.command_long_send(sysid, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
        assert mode_after(m, 1.5, setpoint) == "OFFBOARD"
        t0 = time.monotonic()
        left = None
        while time.monotonic() - t0 < 3.0 and left is None:
            msg = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.05)
            if msg and msg.get_srcComponent() == 1 and mavutil.mode_string_v10(msg) != "OFFBOARD":
                left = (time.monotonic() - t0, mavutil.mode_string_v10(msg))
        assert left is not None and left[1] == "POSCTL"
        assert 0.4 < left[0] < 1.5            # COM_OF_LOSS_T = 0.5 s (slack for a loaded CI machine)
        m.close()


def test_gcs_link_carries_every_vehicle_to_one_port():
    from sitl_procs import free_udp_block, run_sitl

    base = free_udp_block(3)
    with run_sitl("--vehicles", "2", "--base-port", str(base), "--gcs-port", str(base + 2)):
        m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{base + 2}", source_system=255, source_component=190)
        try:
            seen = set()
            end = time.monotonic() + 3.0
            while time.monotonic() < end and seen != {1, 2}:
                hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
                if hb:
                    seen.add(hb.get_srcSystem())
            assert seen == {1, 2}      # QGroundControl tells them apart by system id
        finally:
            m.close()
