"""The read-only HTTP endpoint on loopback: ``/metrics`` scraped and parsed with prometheus_client's own
parser, ``/api/stats`` equal to ``status --json``, and no method that writes."""

from __future__ import annotations

import json
import urllib.error
import urllib.request

import pytest
from prometheus_client.parser import text_string_to_metric_families

import edgeagent
from edgeagent.config import load_config
from edgeagent.http import MetricsServer, build_registry, snapshot_dict
from edgeagent.http.metrics import read_snapshot
from edgeagent.store.db import Store
from edgeagent.tui.report import read_status, status_dict
from tests.tui.sample_db import write_config


@pytest.fixture
def served(filled_db, tmp_path):
    cfg = load_config(write_config(tmp_path, filled_db))
    with Store.open(filled_db) as s:
        s.set_sinks(["webhook:http://127.0.0.1/x"])
        s.raise_alarm("pose_drift", "moved", camera="gate", severity="critical")
    runtime = {"gate": {"registrations": {"ok": 4, "rejected": 1, "failed": 0}, "lost": 2,
                        "dense": {"done": 3, "skipped": {"superseded": 2, "unchanged": 5}, "pending": 1,
                                  "achieved_interval_s": 12.5},
                        "keyframes": {"count": 7, "bytes": 2_345_678}}}
    registry, ticks = build_registry(cfg, lambda: runtime)
    ticks.observe("registration", 1500.0)
    ticks.observe("registration", 30.0)
    server = MetricsServer("127.0.0.1:0", registry, lambda: snapshot_dict(read_snapshot(cfg)))
    server.start()
    yield cfg, f"http://127.0.0.1:{server.address[1]}"
    server.stop()


def _get(url: str) -> tuple[int, str]:
    with urllib.request.urlopen(url, timeout=10) as r:
        return r.status, r.read().decode()


def test_metrics_scrape_parses_and_matches_the_store(served):
    cfg, base = served
    code, text = _get(base + "/metrics")
    assert code == 200
    families = {f.name: f for f in text_string_to_metric_families(text)}
    samples = {(s.name, tuple(sorted(s.labels.items()))): s.value for f in families.values() for s in f.samples}
    snap = read_status(cfg)
    for sev in ("info", "warning", "critical"):
        want = sum(a.severity == sev for a in snap.active_alarms)
        assert samples[("edgeagent_active_alarms", (("severity", sev),))] == want
    assert samples[("edgeagent_active_alarms", (("severity", "critical"),))] >= 1
    assert samples[("edgeagent_registrations_total", (("camera", "gate"), ("status", "ok")))] == 4
    assert samples[("edgeagent_registrations_lost_total", (("camera", "gate"),))] == 2
    crane = snap.camera("crane-north")
    assert samples[("edgeagent_inlier_rmse_meters", (("camera", "crane-north"),))] == pytest.approx(crane.inlier_rmse_m)
    assert samples[("edgeagent_stream_up", (("camera", "crane-north"),))] == (1.0 if crane.state == "live" else 0.0)
    assert ("edgeagent_inliers", (("camera", "crane-north"),)) in samples
    assert ("edgeagent_frame_age_seconds", (("camera", "crane-north"),)) in samples
    assert ("edgeagent_stream_reconnects_total", (("camera", "crane-north"),)) in samples
    assert samples[("edgeagent_outbox_pending", (("sink", "webhook:http://127.0.0.1/x"),))] == 1
    assert samples[("edgeagent_tick_stage_seconds_count", (("stage", "registration"),))] == 2
    assert samples[("edgeagent_tick_stage_seconds_bucket", (("le", "0.05"), ("stage", "registration")))] == 1
    assert samples[("edgeagent_dense_clouds_total", (("camera", "gate"),))] == 3
    assert samples[("edgeagent_dense_skipped_total", (("camera", "gate"), ("reason", "unchanged")))] == 5
    assert samples[("edgeagent_dense_skipped_total", (("camera", "gate"), ("reason", "superseded")))] == 2
    assert samples[("edgeagent_dense_pending", (("camera", "gate"),))] == 1
    assert samples[("edgeagent_dense_interval_seconds", (("camera", "gate"),))] == 12.5
    assert samples[("edgeagent_keyframes", (("camera", "gate"),))] == 7
    assert samples[("edgeagent_keyframes_bytes", (("camera", "gate"),))] == 2_345_678
    assert samples[("edgeagent_database_bytes", ())] > 0 and ("edgeagent_rss_bytes", ()) not in samples
    assert samples[("edgeagent_build_info", (("version", edgeagent.__version__),))] == 1
    for a in snap.active_alarms:
        assert samples[("edgeagent_alarm_active", (("camera", a.camera or ""), ("kind", a.kind), ("severity", a.severity)))] == 1
    assert sum(v for (n, _), v in samples.items() if n == "edgeagent_alarm_active") == len(
        {(a.camera, a.kind, a.severity) for a in snap.active_alarms})
    for c in snap.cameras:
        if c.drift_m is not None:
            assert samples[("edgeagent_camera_drift_meters", (("camera", c.name),))] == pytest.approx(c.drift_m)
        if c.drift_deg is not None:
            assert samples[("edgeagent_camera_drift_degrees", (("camera", c.name),))] == pytest.approx(c.drift_deg)
        if c.reg_age_s is not None:
            ts = samples[("edgeagent_camera_last_registration_timestamp_seconds", (("camera", c.name),))]
            assert ts == pytest.approx(snap.now - c.reg_age_s, abs=5.0)
        if c.last_frame_age_s is not None:
            ts = samples[("edgeagent_camera_last_frame_timestamp_seconds", (("camera", c.name),))]
            assert ts == pytest.approx(snap.now - c.last_frame_age_s, abs=5.0)
    assert any(c.drift_m is not None for c in snap.cameras)
    assert ("process_resident_memory_bytes", ()) in samples


def test_api_stats_is_what_status_json_prints(served):
    cfg, base = served
    code, text = _get(base + "/api/stats")
    doc = json.loads(text)
    want = json.loads(json.dumps(status_dict(read_status(cfg)), default=str))
    assert code == 200 and set(doc) == set(want)
    for key in ("database", "running", "registrations_total", "clouds_total"):
        assert doc[key] == want[key]
    assert [c["name"] for c in doc["cameras"]] == [c["name"] for c in want["cameras"]]
    assert [a["id"] for a in doc["active_alarms"]] == [a["id"] for a in want["active_alarms"]]


def test_no_endpoint_writes(served, filled_db):
    _cfg, base = served
    with Store.open(filled_db, readonly=True) as s:
        before = s.counts()
    for method in ("POST", "PUT", "DELETE", "PATCH"):
        req = urllib.request.Request(base + "/api/stats", data=b"{}", method=method)
        with pytest.raises(urllib.error.HTTPError) as info:
            urllib.request.urlopen(req, timeout=10)
        assert info.value.code == 405
    with pytest.raises(urllib.error.HTTPError) as info:
        urllib.request.urlopen(base + "/nothing", timeout=10)
    assert info.value.code == 404
    with Store.open(filled_db, readonly=True) as s:
        assert s.counts() == before
