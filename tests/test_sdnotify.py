"""sd_notify client against real AF_UNIX datagram sockets (a path and an abstract name)."""

from __future__ import annotations

import os
import socket

import pytest

from edgeagent.sdnotify import Notifier, watchdog_interval_s


@pytest.fixture
def listener(tmp_path):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    path = tmp_path / "notify.sock"
    sock.bind(str(path))
    sock.settimeout(2.0)
    yield str(path), sock
    sock.close()


def test_messages_reach_the_socket(listener):
    path, sock = listener
    n = Notifier(path)
    assert n.enabled
    assert n.ready("loaded bundle, 3 cameras")
    assert sock.recv(4096) == b"READY=1\nSTATUS=loaded bundle, 3 cameras"
    assert n.watchdog() and sock.recv(4096) == b"WATCHDOG=1"
    assert n.status("cam rtsp://u:secret@h/1 down\nsecond line")
    assert sock.recv(4096) == b"STATUS=cam rtsp://u:***@h/1 down second line"
    assert n.stopping() and sock.recv(4096) == b"STOPPING=1"
    n.close()


def test_abstract_namespace_socket():
    name = f"edgeagent-test-{os.getpid()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(2.0)
    try:
        assert Notifier("@" + name).ready()
        assert sock.recv(4096) == b"READY=1"
    finally:
        sock.close()


def test_environment_is_read(listener, monkeypatch):
    path, sock = listener
    monkeypatch.setenv("NOTIFY_SOCKET", path)
    assert Notifier().watchdog() and sock.recv(4096) == b"WATCHDOG=1"


def test_no_socket_is_a_no_op(monkeypatch, tmp_path):
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    n = Notifier()
    assert not n.enabled and n.ready() is False
    # A socket that went away is not an exception, just False (and the next call retries).
    gone = Notifier(str(tmp_path / "nobody-listens.sock"))
    assert gone.ready() is False and gone.watchdog() is False


def test_watchdog_interval():
    assert watchdog_interval_s({"WATCHDOG_USEC": "30000000"}, pid=5) == 15.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "30000000", "WATCHDOG_PID": "5"}, pid=5) == 15.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "30000000", "WATCHDOG_PID": "6"}, pid=5) is None
    assert watchdog_interval_s({}, pid=5) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "zero"}, pid=5) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "0"}, pid=5) is None
