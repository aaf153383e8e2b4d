"""The metrics endpoint cannot starve the daemon: idle connections under the systemd fd limit, slowloris
clients, IPv6 loopback and the non-loopback guard (issue: hard to break). Loopback only."""

from __future__ import annotations

import logging
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from prometheus_client import CollectorRegistry, Gauge

from edgeagent.config import parse_config
from edgeagent.errors import ConfigError
from edgeagent.http import MetricsServer, parse_listen

ROOT = Path(__file__).resolve().parents[2]


def _registry() -> CollectorRegistry:
    registry = CollectorRegistry()
    Gauge("edgeagent_probe", "a fixed gauge", registry=registry).set(1)
    return registry


def _get(url: str, timeout: float = 10.0) -> tuple[int, str]:
    with urllib.request.urlopen(url, timeout=timeout) as r:
        return r.status, r.read().decode()


@pytest.mark.skipif(shutil.which("prlimit") is None, reason="needs prlimit (util-linux)")
def test_1000_idle_connections_under_fd_limit_1024_starve_nothing():
    proc = subprocess.Popen(
        ["prlimit", "--nofile=1024", sys.executable, str(ROOT / "tests/http/limited_server.py")],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    idle: list[socket.socket] = []
    try:
        assert proc.stdout is not None and proc.stdin is not None
        first = proc.stdout.readline().split()
        assert first[:1] == ["port"], first
        port = int(first[1])
        for _ in range(1000):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.settimeout(5.0)
            try:
                s.connect(("127.0.0.1", port))
            except OSError:
                s.close()  # a full backlog may refuse some: they are still 1000 attempts
                continue
            idle.append(s)
        time.sleep(0.5)  # let the server take them all in
        t0 = time.monotonic()
        code, text = _get(f"http://127.0.0.1:{port}/metrics")
        elapsed = time.monotonic() - t0
        assert code == 200 and "edgeagent_probe 1.0" in text
        assert elapsed < 2.0, f"/metrics took {elapsed:.2f} s behind 1000 idle connections"
        proc.stdin.write("report\n")
        proc.stdin.flush()
        report = proc.stdout.readline().split()
        assert report[:1] == ["opened"], report
        assert int(report[1]) > 0
        assert int(report[3]) == 0, f"the reconnecting camera could not open a socket: {report}"
    finally:
        for s in idle:
            s.close()
        proc.kill()
        proc.wait(timeout=10)


def test_slowloris_clients_are_closed_within_the_timeout():
    server = MetricsServer("127.0.0.1:0", _registry(), lambda: {}, request_timeout_s=1.0, max_connections=64)
    server.start()
    port = server.address[1]
    clients: list[tuple[socket.socket, float]] = []
    try:
        for _ in range(50):
            s = socket.create_connection(("127.0.0.1", port), timeout=5.0)
            s.sendall(b"G")
            s.setblocking(False)
            clients.append((s, time.monotonic()))
        trickle = b"ET /metrics HTTP/1.1\r\nX-Pad: " + b"a" * 200
        closed_after: dict[int, float] = {}
        for step in range(40):  # 40 x 0.1 s: well past the 1 s timeout
            time.sleep(0.1)
            for i, (s, t0) in enumerate(clients):
                if i in closed_after:
                    continue
                try:
                    if s.recv(1) == b"":
                        closed_after[i] = time.monotonic() - t0
                        continue
                except BlockingIOError:
                    pass
                except OSError:
                    closed_after[i] = time.monotonic() - t0
                    continue
                try:
                    s.send(trickle[step:step + 1])  # one byte per round: never a whole head
                except OSError:
                    closed_after[i] = time.monotonic() - t0
            if len(closed_after) == len(clients):
                break
        assert len(closed_after) == 50, f"{50 - len(closed_after)} slow clients still held after 4 s"
        assert max(closed_after.values()) < 1.0 + 1.5
        # and the endpoint still answers
        assert _get(f"http://127.0.0.1:{port}/metrics")[0] == 200
        assert server.timed_out >= 50
    finally:
        for s, _ in clients:
            s.close()
        server.stop()


def test_connection_cap_evicts_the_oldest_idle_client_for_a_scrape():
    server = MetricsServer("127.0.0.1:0", _registry(), lambda: {}, request_timeout_s=30.0, max_connections=8)
    server.start()
    port = server.address[1]
    idle = [socket.create_connection(("127.0.0.1", port), timeout=5.0) for _ in range(20)]
    try:
        t0 = time.monotonic()
        assert _get(f"http://127.0.0.1:{port}/metrics")[0] == 200
        assert time.monotonic() - t0 < 2.0
        assert server.evicted >= 12
        assert idle[0].recv(1) == b""  # the oldest idle client was closed
    finally:
        for s in idle:
            s.close()
        server.stop()


def test_ipv6_loopback_serves():
    try:
        socket.socket(socket.AF_INET6).close()
    except OSError:
        pytest.skip("no IPv6 on this machine")
    assert parse_listen("[::1]:9108") == ("::1", 9108)
    server = MetricsServer("[::1]:0", _registry(), lambda: {"ok": True})
    server.start()
    try:
        host, port = server.address
        assert host == "::1"
        code, text = _get(f"http://[::1]:{port}/metrics")
        assert code == 200 and "edgeagent_probe" in text
    finally:
        server.stop()


def test_oversized_and_malformed_heads_get_an_error_not_a_thread():
    server = MetricsServer("127.0.0.1:0", _registry(), lambda: {})
    server.start()
    port = server.address[1]
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=5.0) as s:
            s.sendall(b"GET / HTTP/1.1\r\nX: " + b"a" * 9000 + b"\r\n\r\n")
            assert s.recv(64).startswith(b"HTTP/1.1 431")
        with socket.create_connection(("127.0.0.1", port), timeout=5.0) as s:
            s.sendall(b"nonsense\r\n\r\n")
            assert s.recv(64).startswith(b"HTTP/1.1 400")
    finally:
        server.stop()


@pytest.mark.parametrize("listen", ["0.0.0.0:9108", "[::]:9108", "192.168.1.5:9108", "example.org:9108"])
def test_non_loopback_listen_needs_allow_remote(listen):
    with pytest.raises(ConfigError) as info:
        parse_config(f'[http]\nlisten = "{listen}"\n')
    assert "http.listen" in str(info.value) and "allow_remote" in str(info.value)
    cfg = parse_config(f'[http]\nlisten = "{listen}"\nallow_remote = true\n')
    assert cfg.http.allow_remote


@pytest.mark.parametrize("listen", ["127.0.0.1:9108", "[::1]:9108", "localhost:9108", "127.0.0.2:1"])
def test_loopback_listen_validates(listen):
    assert parse_config(f'[http]\nlisten = "{listen}"\n').http.listen == listen


@pytest.mark.parametrize("listen", ["::1:9108", "[::1:9108", "127.0.0.1:0", "127.0.0.1:70000"])
def test_bad_listen_is_named(listen):
    with pytest.raises(ConfigError) as info:
        parse_config(f'[http]\nlisten = "{listen}"\n')
    assert "http.listen" in str(info.value) and listen in str(info.value)


def test_non_loopback_start_line_is_a_warning(caplog):
    server = MetricsServer("0.0.0.0:9108", _registry(), lambda: {})  # never started: nothing is bound
    with caplog.at_level(logging.INFO, logger="edgeagent.http.server"):
        server.announce("http://0.0.0.0:9108")
        MetricsServer("127.0.0.1:9108", _registry(), lambda: {}).announce("http://127.0.0.1:9108")
    levels = [(r.levelno, "NOT loopback" in r.getMessage()) for r in caplog.records]
    assert levels == [(logging.WARNING, True), (logging.INFO, False)]


def test_a_non_loopback_listen_is_refused_at_start_without_allow_remote():
    # the server itself holds the line the config draws (a caller that skipped validation binds nothing)
    with pytest.raises(ConfigError) as info:
        MetricsServer("0.0.0.0:0", _registry(), lambda: {}).start()
    assert "allow_remote" in str(info.value) and "0.0.0.0" in str(info.value)
    server = MetricsServer("0.0.0.0:0", _registry(), lambda: {}, allow_remote=True)
    server.start()
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{server.address[1]}/metrics", timeout=5) as r:
            assert r.status == 200
    finally:
        server.stop()
