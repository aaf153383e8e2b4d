"""The sender against a real Mosquitto broker on loopback: topics, retained state, availability and
last will, and a broker outage while alarms come and go (every event arrives, by id, in order)."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

from edgeagent.config import NotifyConfig
from edgeagent.notify import OutboxSender
from edgeagent.store.db import Store
from tests.agent.conftest import wait_for
from tests.notify.conftest import Recorder

SITE = "North Yard/B"  # topic segment: North_Yard_B


class _Cam:
    def __init__(self, name):
        self.name, self.url, self.mount, self.enabled = name, "rtsp://127.0.0.1/x", "fixed", True


@pytest.fixture
def store(tmp_path):
    s = Store.open(tmp_path / "e.db")
    s.upsert_camera(_Cam("cam"))
    yield s
    s.close()


def _sender(store, url, **kw):
    cfg = NotifyConfig(kind="mqtt", url=url, backoff_initial_s=0.2, backoff_max_s=0.5, timeout_s=2.0, **kw)
    return OutboxSender.from_config(store, [cfg], SITE, poll_s=0.1)


def test_events_state_and_availability_reach_the_broker(mosquitto, store):
    rec = Recorder(mosquitto.port, "edgeagent/#")
    sender = _sender(store, mosquitto.url)
    sender.start()
    try:
        assert wait_for(lambda: rec.on("North_Yard_B/availability") == ["online"], 10)
        store.raise_alarm("pose_drift", "cam: moved 0.8 m", camera="cam", severity="critical", time=100.0)
        store.raise_alarm("stream_frozen", "cam: frozen", camera="cam", severity="warning", time=101.0)
        store.raise_alarm("quality_degraded", "info-level", camera="cam", severity="info", time=102.0)  # below min_severity
        store.clear_alarm("pose_drift", camera="cam", time=103.0)
        sender.wake()
        assert wait_for(lambda: len(rec.events()) >= 3, 10)
        events = rec.events()
        assert [(e["kind"], e["state"]) for e in events] == [("pose_drift", "raised"), ("stream_frozen", "raised"), ("pose_drift", "cleared")]
        assert events[0]["site"] == SITE and events[0]["camera"] == "cam" and events[0]["severity"] == "critical"
        assert wait_for(lambda: any(json.loads(p)["active"] and json.loads(p)["severity"] == "warning"
                                    for p in rec.on("North_Yard_B/cam/state")), 5)
    finally:
        sender.stop()
    assert wait_for(lambda: rec.on("/availability")[-1:] == ["offline"], 5)
    rec.close()
    # A newcomer gets the retained topics: the last state of the camera and "offline".
    late = Recorder(mosquitto.port, "edgeagent/#")
    assert wait_for(lambda: late.on("/availability") == ["offline"] and late.on("/cam/state"), 5)
    state = json.loads(late.on("/cam/state")[-1])
    assert [a["kind"] for a in state["active"]] == ["stream_frozen", "quality_degraded"]
    assert all(retained for _t, _p, retained in late.messages)
    late.close()


def test_the_last_will_says_offline_when_the_daemon_dies(mosquitto, tmp_path):
    """A process holding the connection is killed with SIGKILL: the broker publishes the will."""
    rec = Recorder(mosquitto.port, "edgeagent/+/availability")
    code = textwrap.dedent(f"""
        import time
        from edgeagent.config import NotifyConfig
        from edgeagent.notify.sinks import MqttSink
        sink = MqttSink(NotifyConfig(kind="mqtt", url="{mosquitto.url}", timeout_s=2.0), "s", "n")
        sink.start()
        time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", code])
    try:
        assert wait_for(lambda: rec.on("/availability") == ["online"], 15)
        proc.kill()
        proc.wait(5)
        assert wait_for(lambda: rec.on("/availability") == ["online", "offline"], 15)  # keepalive 30 s: the socket closes at once
    finally:
        proc.kill()
        rec.close()


def test_a_broker_outage_loses_nothing_and_keeps_the_order(mosquitto, store):
    rec = Recorder(mosquitto.port, "edgeagent/+/events")  # persistent session: it gets what was queued for it
    sender = _sender(store, mosquitto.url)
    sender.start()
    try:
        store.raise_alarm("stream_down", "down", camera="cam", severity="critical", time=1.0)
        assert wait_for(lambda: len(rec.events()) == 1, 10)
        # The broker goes away; the recorder's session (and subscription) is in its persistence file.
        mosquitto.stop()
        kinds = ["pose_drift", "stream_frozen", "registration_failing"]
        for i, kind in enumerate(kinds):
            store.raise_alarm(kind, kind, camera="cam", severity="critical", time=10.0 + i)
        for i, kind in enumerate(kinds):
            store.clear_alarm(kind, camera="cam", time=20.0 + i)
        store.clear_alarm("stream_down", camera="cam", time=30.0)
        sender.wake()
        assert wait_for(lambda: sender.progress[sender.sinks[0].name].failures >= 2, 10)  # it kept retrying
        assert store.outbox_sinks()[sender.sinks[0].name].pending == 7
        mosquitto.start()
        assert wait_for(lambda: len({e["id"] for e in rec.events()}) >= 8, 30)
        got = rec.events()[1:]
        unique = list({e["id"]: e for e in got}.values())  # at least once: drop repeats by id
        assert [(e["kind"], e["state"]) for e in unique] == [(k, "raised") for k in kinds] + [(k, "cleared") for k in kinds] + [("stream_down", "cleared")]
        assert [e["seq"] for e in unique] == sorted(e["seq"] for e in unique)
        assert store.outbox_sinks()[sender.sinks[0].name].pending == 0
        rec.close()
    finally:
        sender.stop()


def test_a_reconnection_ends_the_backoff(mosquitto, store):
    """A long backoff (60 s) after the broker went away does not delay delivery once it is back."""
    cfg = NotifyConfig(kind="mqtt", url=mosquitto.url, backoff_initial_s=60.0, backoff_max_s=60.0, timeout_s=2.0)
    sender = OutboxSender.from_config(store, [cfg], SITE, poll_s=0.1)
    sender.start()
    try:
        name = sender.sinks[0].name
        assert wait_for(lambda: store.outbox_sinks()[name].updated and sender.sinks[0]._connected.is_set(), 10)
        mosquitto.stop()
        assert wait_for(lambda: not sender.sinks[0]._connected.is_set(), 10)
        store.raise_alarm("stream_down", "down", camera="cam", severity="critical", time=1.0)
        sender.wake()
        assert wait_for(lambda: sender.progress[name].failures == 1, 10)  # now backing off for 60 s
        mosquitto.start()  # paho reconnects within its reconnect delay (1 s .. 60 s cap)
        rec = Recorder(mosquitto.port, "edgeagent/+/events")
        assert wait_for(lambda: store.outbox_sinks()[name].pending == 0, 45)
        rec.close()
    finally:
        sender.stop()


def test_stats_and_home_assistant_discovery_are_retained_on_the_broker(mosquitto, tmp_path):
    """Per-camera stats (drift, RMSE, last registration, ...) judged as the dashboard judges them, and Home
    Assistant discovery configs tied to the availability topic (issue 32), on a real broker."""
    from edgeagent.config import load_config
    from edgeagent.notify.events import stats_payload
    from edgeagent.store.freshness import camera_views
    from edgeagent.tui.report import read_status
    from tests.tui.sample_db import NOW, make_sample_db, write_config

    db = tmp_path / "edgeagent.db"
    make_sample_db(db)
    cfg = load_config(write_config(tmp_path, db))

    def stats():
        snap = read_status(cfg, clock=lambda: NOW)
        return {v.name: stats_payload(v, SITE, snap.now) for v in camera_views(snap)}

    want = stats()
    rec = Recorder(mosquitto.port, "#")
    with Store.open(db) as store:
        sender = OutboxSender.from_config(
            store, [NotifyConfig(kind="mqtt", url=mosquitto.url, timeout_s=2.0, backoff_initial_s=0.2, backoff_max_s=0.5,
                                 homeassistant=True, stats_interval_s=3600)],
            SITE, poll_s=0.1, stats=stats)
        sender.start()
        try:
            # A first pass before the broker has the connection backs off (0.2-0.5 s here) and tries again.
            assert wait_for(lambda: all(rec.on(f"North_Yard_B/{c}/stats") for c in want), 30)
            # Three configs per camera (sent again after a reconnection: count the topics, not the messages).
            assert wait_for(lambda: len({t for t, _p, _r in rec.messages if t.startswith("homeassistant/")}) == 3 * len(want), 30)
        finally:
            sender.stop()
    for camera, payload in want.items():
        got = json.loads(rec.on(f"North_Yard_B/{camera}/stats")[-1])
        assert got["drift_m"] == payload["drift_m"] and got["inlier_rmse_m"] == payload["inlier_rmse_m"]
        assert got["last_registration"] == payload["last_registration"] and got["state"] == payload["state"]
    assert any(p["drift_m"] is not None for p in want.values())
    configs = {t: json.loads(p) for t, p, _r in rec.messages if t.startswith("homeassistant/")}
    problem = [c for t, c in configs.items() if t.startswith("homeassistant/binary_sensor/") and "crane-north" in t]
    assert len(problem) == 1 and problem[0]["device_class"] == "problem"
    assert problem[0]["availability_topic"] == "edgeagent/North_Yard_B/availability"
    assert problem[0]["state_topic"] == "edgeagent/North_Yard_B/crane-north/state"
    drift = [c for t, c in configs.items() if t.endswith("crane-north_drift_m/config")]
    assert drift and drift[0]["state_topic"] == "edgeagent/North_Yard_B/crane-north/stats" and drift[0]["unit_of_measurement"] == "m"
    assert len({c["unique_id"] for c in configs.values()}) == len(configs)  # HA needs them distinct
    # Retained: a late subscriber (Home Assistant started after the daemon) gets the configs and stats.
    late = Recorder(mosquitto.port, "homeassistant/#")
    assert wait_for(lambda: len({t for t, _p, _r in late.messages}) == len(configs), 10)
    assert all(retained for _t, _p, retained in late.messages)
    late.close()
    rec.close()


def test_home_assistant_needs_mqtt_and_a_valid_discovery_prefix():
    from edgeagent.config import parse_config
    from edgeagent.errors import ConfigError

    base = '[site]\nreference = "r"\n[[notify]]\n'
    with pytest.raises(ConfigError, match="homeassistant: Home Assistant discovery is MQTT's"):
        parse_config(base + 'kind = "webhook"\nurl = "https://127.0.0.1/x"\nhomeassistant = true\n', "<t>")
    with pytest.raises(ConfigError, match="discovery_prefix"):
        parse_config(base + 'kind = "mqtt"\nurl = "mqtt://127.0.0.1"\nhomeassistant = true\ndiscovery_prefix = "ha/#"\n', "<t>")
    with pytest.raises(ConfigError, match="stats_interval_s"):
        parse_config(base + 'kind = "mqtt"\nurl = "mqtt://127.0.0.1"\nstats_interval_s = -1\n', "<t>")
