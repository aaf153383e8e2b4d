"""Notifications from the daemon on the tiny sim (issue 20), against a real Mosquitto on loopback: the
availability, retained state and events of a daemon run; a broker outage while alarms are raised,
acknowledged and cleared; ``kill -9`` of ``edgeagent run`` between the alarm's commit and its send; the
daemon's own ``/metrics`` scraped and parsed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from prometheus_client.parser import text_string_to_metric_families

from edgeagent.config import load_config
from edgeagent.daemon import Agent
from edgeagent.store import acknowledge_alarm
from edgeagent.store.db import Store
from tests.agent.conftest import render_config, wait_for
from tests.notify.conftest import Mosquitto, Recorder, free_port

BROKER_PASSWORD = "mq-Pa55word"  # anonymous broker: the password is only there to prove it stays masked


def _notify_toml(url: str) -> str:
    return (f'[[notify]]\nkind = "mqtt"\nurl = "{url}"\nmin_severity = "info"\n'
            "backoff_initial_s = 0.2\nbackoff_max_s = 1.0\ntimeout_s = 3.0\n")


class _Switch:
    """A camera stand-in whose stream state the test sets: the monitor's stream rules and the whole
    notification path are under test, not the capture (test_agent.py streams real RTSP)."""

    def __init__(self, cam, _capture):
        self.cam, self.state = cam, "live"
        self.alive = True
        self.last_progress = time.monotonic()

    def start(self):
        pass

    def stop(self, timeout=0.0):
        pass

    def latest(self):
        self.last_progress = time.monotonic()
        return None  # no frames: only the heartbeat's stream observations raise and clear

    def stats(self):
        from edgeagent.capture.health import CameraStats

        now = time.time()
        return CameraStats(self.cam.name, "rtsp://127.0.0.1:9/x", self.state, 1.0, 1.0, 0, 0, {}, 0, 0, 0, 0,
                           now if self.state == "live" else now - 600, "", "good", 960, 540, now)


def _events_by_id(rec: Recorder) -> list[dict]:
    return list({e["id"]: e for e in rec.events()}.values())  # at least once: the first copy of each id


def test_daemon_notifies_through_a_broker_outage(reference_tiny, tmp_path):
    broker = Mosquitto(tmp_path)
    broker.start()
    rec = Recorder(broker.port, "edgeagent/#")
    state = tmp_path / "state"
    state.mkdir()
    url = f"mqtt://edge:{BROKER_PASSWORD}@127.0.0.1:{broker.port}"
    port = free_port()
    (tmp_path / "site.toml").write_text(render_config(state, reference_tiny, {"cam": "rtsp://127.0.0.1:9/x"},
                                                      interval_s=3600, extra=_notify_toml(url), listen=f"127.0.0.1:{port}")
                                        .replace('[site]\n', '[site]\nname = "Yard 7"\n'))
    agent = Agent(load_config(tmp_path / "site.toml"), reader_factory=_Switch)
    agent.initialise()
    try:
        agent.start()
        assert wait_for(lambda: rec.on("edgeagent/Yard_7/availability") == ["online"], 15)
        reader = agent.reader("cam")
        reader.state = "down"  # the heartbeat (every 5 s) raises stream_down (raise_after = 1)
        assert wait_for(lambda: [e["kind"] for e in rec.events()] == ["stream_down"], 30)
        first = rec.events()[0]
        assert (first["site"], first["camera"], first["state"], first["severity"]) == ("Yard 7", "cam", "raised", "critical")
        assert first["metrics"]["stream"] in ("down", "live")
        assert wait_for(lambda: any(json.loads(p)["severity"] == "critical" for p in rec.on("Yard_7/cam/state")), 10)

        # The daemon's own /metrics while the alarm is active.
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=10) as r:
            fams = {f.name: f for f in text_string_to_metric_families(r.read().decode())}
        active = {s.labels["severity"]: s.value for s in fams["edgeagent_active_alarms"].samples}
        assert active["critical"] == 1
        assert [s.value for s in fams["edgeagent_stream_up"].samples if s.labels["camera"] == "cam"] == [0.0]

        # The broker goes down; meanwhile the alarm is acknowledged (as the dashboard does), cleared,
        # raised and cleared again.
        broker.stop()
        db = agent.cfg.database_path
        with Store.open(db, readonly=True) as s:
            alarm_id = s.active_alarms()[0].id
        assert acknowledge_alarm(db, alarm_id)
        reader.state = "live"
        assert wait_for(lambda: not agent.monitor.active(), 20)
        reader.state = "down"
        assert wait_for(lambda: agent.monitor.active(), 20)
        reader.state = "live"
        assert wait_for(lambda: not agent.monitor.active(), 20)
        with Store.open(db, readonly=True) as s:
            assert next(iter(s.outbox_sinks().values())).pending == 4
        n_before = len(rec.on("/cam/state"))
        broker.start()  # the recorder's persistent session comes back with it
        assert wait_for(lambda: len(_events_by_id(rec)) >= 5, 60)
        got = _events_by_id(rec)[1:]
        assert [(e["kind"], e["state"]) for e in got] == [("stream_down", "acknowledged"), ("stream_down", "cleared"),
                                                          ("stream_down", "raised"), ("stream_down", "cleared")]
        assert [e["seq"] for e in got] == sorted(e["seq"] for e in got) and first["id"] not in {e["id"] for e in got}
        # The reconnected daemon says online and publishes the camera's state again.
        assert wait_for(lambda: rec.on("Yard_7/availability")[-1:] == ["online"] and len(rec.on("/cam/state")) > n_before, 20)
        assert wait_for(lambda: json.loads(rec.on("Yard_7/cam/state")[-1])["severity"] == "ok", 10)
    finally:
        agent.stop()
    assert wait_for(lambda: rec.on("Yard_7/availability")[-1:] == ["offline"], 10)
    rec.close()
    broker.stop()
    with Store.open(agent.cfg.database_path, readonly=True) as s:
        text = json.dumps(s.query("SELECT * FROM outbox_sinks") + s.query("SELECT * FROM outbox"))
    assert BROKER_PASSWORD not in text and "edge:***@" in text


def test_kill_9_of_the_daemon_between_commit_and_send_loses_nothing(reference_tiny, tmp_path):
    """``edgeagent run`` with its broker down raises stream_down (the camera URL has no server), is
    killed with SIGKILL, and started again once the broker is back: the event arrives."""
    broker = Mosquitto(tmp_path)  # not started yet
    state = tmp_path / "state"
    state.mkdir()
    (tmp_path / "site.toml").write_text(render_config(state, reference_tiny, {"cam": "rtsp://127.0.0.1:9/none"},
                                                      extra=_notify_toml(broker.url)))
    db = state / "edgeagent.db"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    cmd = [sys.executable, "-m", "edgeagent", "run", "--config", str(tmp_path / "site.toml")]

    def raised() -> list[str]:
        if not db.exists():
            return []
        with Store.open(db, readonly=True) as s:
            return [r["event_id"] for r in s.query("SELECT event_id FROM outbox WHERE state = 'raised'")]

    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        assert wait_for(lambda: raised(), 60), "no stream_down committed"
        ids = raised()
        os.killpg(proc.pid, signal.SIGKILL)  # the daemon and its grabber children
        proc.wait(10)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    broker.start()
    rec = Recorder(broker.port, "edgeagent/+/events")
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        assert wait_for(lambda: set(ids) <= {e["id"] for e in rec.events()}, 60)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(20)
        rec.close()
        broker.stop()
    assert rec.events()[0]["id"] == ids[0] and rec.events()[0]["kind"] == "stream_down"
