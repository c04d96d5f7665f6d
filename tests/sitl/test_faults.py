"""Fault injection through the control port, from Python and from `sitl fault`."""

import json
import subprocess
import sys
import time

import pytest
from pymavlink import mavutil

from sitl.faults import FaultError, query_status, send_fault
from sitl_procs import REPO

pytestmark = pytest.mark.slow


def heartbeats(m, seconds, sysid):
    n = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        msg = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1)
        if msg and msg.get_srcSystem() == sysid:
            n += 1
    return n


def test_drop_delay_freeze_kill_restore(sitl_factory):
    with sitl_factory(2) as s:
        port = s.control_port
        m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{s.port(0)}", source_system=250, source_component=190)
        try:
            assert m.wait_heartbeat(timeout=5)
            send_fault(port, 0, "drop_link", duration_s=1.5)
            time.sleep(0.2)
            m.recv_match(type="HEARTBEAT", blocking=False)       # flush
            assert heartbeats(m, 1.0, 1) == 0
            time.sleep(0.5)                                      # duration elapses: link back by itself
            assert heartbeats(m, 1.5, 1) >= 1

            # delay: a request's answer arrives about twice the one-way delay late
            send_fault(port, 0, "delay_link", delay_s=0.3)
            time.sleep(0.4)
            while m.recv_match(blocking=False):
                pass
            t0 = time.monotonic()
            m.mav.command_long_send(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)
            ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
            assert ack is not None and 0.55 < time.monotonic() - t0 < 2.0   # 2 x 0.3 s, slack for load
            send_fault(port, 0, "restore")

            send_fault(port, 1, "freeze")
            status = query_status(port)["vehicles"]
            assert status[1]["faults"]["frozen"] and not status[0]["faults"]["frozen"]
            send_fault(port, 1, "restore")

            reply = send_fault(port, 0, "kill")
            assert reply["faults"]["killed"]
            time.sleep(0.3)
            while m.recv_match(blocking=False):
                pass
            assert heartbeats(m, 1.2, 1) == 0
            with pytest.raises(FaultError, match="killed"):
                send_fault(port, 0, "restore")
            with pytest.raises(FaultError, match="does not exist"):
                send_fault(port, 5, "freeze")
            with pytest.raises(FaultError, match="delay_s"):
                send_fault(port, 1, "delay_link")
        finally:
            m.close()


def test_cli_fault_command(sitl_factory):
    with sitl_factory(1) as s:
        out = subprocess.run([sys.executable, "-m", "sitl.cli", "fault", "--control-port", str(s.control_port),
                              "--vehicle", "0", "stop_mocap", "--mode", "absent"],
                             cwd=REPO, capture_output=True, text=True, timeout=20)
        assert out.returncode == 0, out.stderr
        assert json.loads(out.stdout)["faults"]["mocap"] == "absent"
        out = subprocess.run([sys.executable, "-m", "sitl.cli", "fault", "--control-port", str(s.control_port),
                              "--vehicle", "3", "freeze"], cwd=REPO, capture_output=True, text=True, timeout=20)
        assert out.returncode == 1 and "does not exist" in out.stderr
