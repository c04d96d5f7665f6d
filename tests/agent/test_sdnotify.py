"""sd_notify against a real AF_UNIX datagram socket (path and abstract), as systemd listens."""

import os
import socket
import uuid

import pytest

from companion.app.sdnotify import SystemdNotifier


def _listen(address):
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(address)
    s.settimeout(2.0)
    return s


def test_ready_watchdog_status_stopping_over_a_path_socket(tmp_path):
    path = str(tmp_path / "notify.sock")
    server = _listen(path)
    try:
        n = SystemdNotifier(path)
        assert n.enabled
        assert n.ready("waiting for members [1, 2]")
        assert server.recv(4096) == b"READY=1\nSTATUS=waiting for members [1, 2]"
        assert n.watchdog()
        assert server.recv(4096) == b"WATCHDOG=1"
        assert n.status("flying\noffboard")
        assert server.recv(4096) == b"STATUS=flying offboard"
        assert n.stopping("exit 0")
        assert server.recv(4096) == b"STOPPING=1\nSTATUS=exit 0"
        n.close()
    finally:
        server.close()


def test_abstract_socket_name_with_at_sign():
    name = f"companion-test-{uuid.uuid4().hex}"
    server = _listen("\0" + name)
    try:
        n = SystemdNotifier("@" + name)
        assert n.watchdog()
        assert server.recv(4096) == b"WATCHDOG=1"
    finally:
        server.close()


def test_environment_variable_and_no_systemd(monkeypatch, tmp_path):
    path = str(tmp_path / "n.sock")
    server = _listen(path)
    try:
        monkeypatch.setenv("NOTIFY_SOCKET", path)
        assert SystemdNotifier().ready()
        assert server.recv(4096) == b"READY=1"
    finally:
        server.close()
    monkeypatch.delenv("NOTIFY_SOCKET")
    n = SystemdNotifier()
    assert not n.enabled and not n.ready() and not n.watchdog()


def test_a_vanished_socket_is_counted_not_raised(tmp_path):
    n = SystemdNotifier(str(tmp_path / "gone.sock"))
    assert not n.watchdog()
    assert n.errors == 1


def test_watchdog_interval_is_half_of_watchdog_usec_for_this_pid(monkeypatch):
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    assert SystemdNotifier.watchdog_interval_s() == pytest.approx(1.0)
    monkeypatch.setenv("WATCHDOG_PID", "1")
    assert SystemdNotifier.watchdog_interval_s() is None
    monkeypatch.delenv("WATCHDOG_USEC")
    assert SystemdNotifier.watchdog_interval_s() is None
