"""Notify test helpers: a real Mosquitto broker on a loopback port, an MQTT recorder, a webhook receiver."""

from __future__ import annotations

import http.server
import json
import os
import shutil
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.agent.conftest import wait_for


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Mosquitto:
    """``mosquitto -c <conf>`` listening on 127.0.0.1 only, anonymous; stop/start keep the port and, through
    its persistence file in the test's folder, the recorders' sessions: a subscriber connected before an
    outage gets every QoS 1 message published after the restart, whoever reconnects first."""

    def __init__(self, folder: Path):
        exe = shutil.which("mosquitto") or next((p for p in ("/usr/sbin/mosquitto",) if Path(p).exists()), None)
        if exe is None:
            pytest.skip("mosquitto is not installed (scripts/setup.sh installs the Debian package)")
        self.exe = exe
        self.port = free_port()
        self.conf = folder / "mosquitto.conf"
        # Run as root, mosquitto drops to the ``mosquitto`` user unless told otherwise, and that user cannot
        # write the persistence file into the test's private folder: the sessions are then lost at each
        # restart and the outage tests pass only when the recorder happens to reconnect first.
        user = "user root\n" if os.geteuid() == 0 else ""
        self.conf.write_text(f"listener {self.port} 127.0.0.1\nallow_anonymous true\n"
                             f"persistence true\npersistence_location {folder}/\n{user}")
        self.log = folder / "mosquitto.log"
        self.proc: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    def _listening(self) -> bool:
        try:
            with socket.create_connection(("127.0.0.1", self.port), timeout=0.2):
                return True
        except OSError:
            return False

    def start(self) -> None:
        with open(self.log, "ab") as log:
            self.proc = subprocess.Popen([self.exe, "-c", str(self.conf)], stdout=log, stderr=subprocess.STDOUT)
        assert wait_for(self._listening, 10.0, 0.05), self.log.read_text()

    def stop(self) -> None:
        if self.proc is not None:
            self.proc.terminate()
            self.proc.wait(5)
            self.proc = None
            log = self.log.read_text(errors="replace")
            assert "Error saving in-memory database" not in log, f"mosquitto lost its sessions at stop:\n{log}"


@pytest.fixture
def mosquitto(tmp_path) -> Iterator[Mosquitto]:
    broker = Mosquitto(tmp_path)
    broker.start()
    yield broker
    broker.stop()


class Recorder:
    """An MQTT client subscribed to ``topic`` with a persistent session (it reconnects by itself after a
    broker restart); keeps (topic, payload text, retained) in arrival order."""

    def __init__(self, port: int, topic: str):
        import paho.mqtt.client as mqtt

        self.messages: list[tuple[str, str, bool]] = []
        self._lock = threading.Lock()
        self.client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"recorder-{port}-{time.monotonic_ns()}",
                                  clean_session=False)
        self.client.on_connect = lambda c, *_: c.subscribe(topic, qos=1)
        self.client.on_message = self._on_message
        self.client.reconnect_delay_set(1, 1)
        self.client.connect("127.0.0.1", port)
        self.client.loop_start()

    def _on_message(self, _c, _u, msg) -> None:
        with self._lock:
            self.messages.append((msg.topic, msg.payload.decode(), bool(msg.retain)))

    def on(self, suffix: str) -> list[str]:
        with self._lock:
            return [p for t, p, _ in self.messages if t.endswith(suffix)]

    def events(self) -> list[dict]:
        return [json.loads(p) for p in self.on("/events")]

    def close(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()


class Receiver(http.server.ThreadingHTTPServer):
    """A webhook receiver on 127.0.0.1: answers ``fail_first`` requests with 503, then 200; keeps each
    request's headers and body."""

    def __init__(self, fail_first: int = 0):
        self.requests: list[tuple[dict[str, str], bytes]] = []
        self.fail_first = fail_first
        self.answered = 0
        outer = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_POST(self):  # noqa: N802 - http.server's name
                body = self.rfile.read(int(self.headers.get("Content-Length", 0)))
                outer.answered += 1
                code = 503 if outer.answered <= outer.fail_first else 200
                if code == 200:
                    outer.requests.append((dict(self.headers), body))
                self.send_response(code)
                self.send_header("Content-Length", "0")
                self.end_headers()

            def log_message(self, *_a):
                pass

        super().__init__(("127.0.0.1", 0), Handler)
        self.thread = threading.Thread(target=self.serve_forever, daemon=True)
        self.thread.start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}/hook"

    def close(self) -> None:
        self.shutdown()
        self.server_close()


@pytest.fixture
def receiver() -> Iterator[Receiver]:
    r = Receiver(fail_first=2)
    yield r
    r.close()
