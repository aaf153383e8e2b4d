"""edgeagent.store.reader: the one read API behind the dashboard, status, export and history."""

from __future__ import annotations

import json
import sqlite3

import numpy as np
import pytest

from edgeagent.errors import StoreError
from edgeagent.store.reader import (
    HEARTBEAT_INTERVAL_S,
    STALE_AFTER_BEATS,
    StoreReader,
    acknowledge_alarm,
    crane_geometry_from_config,
    pose_drift,
)
from tests.tui.sample_db import NOW, make_sample_db, make_schema_db


@pytest.fixture
def sample(tmp_path):
    return make_sample_db(tmp_path / "edgeagent.db")


def test_missing_and_foreign_databases_name_the_path(tmp_path):
    db = tmp_path / "nope.db"
    with pytest.raises(StoreError, match=rf"{db}: database not found: the daemon has not run yet"):
        StoreReader(db)
    other = tmp_path / "other.db"
    sqlite3.connect(other).execute("CREATE TABLE t (x)").connection.close()
    with pytest.raises(StoreError, match=rf"{other}: not an edgeagent database \(missing tables: agent, alarms"):
        StoreReader(other)


def test_reader_is_read_only(sample):
    with StoreReader(sample.path) as reader, pytest.raises(sqlite3.OperationalError, match="readonly|read-only"):
        reader._conn.execute("DELETE FROM alarms")
    with StoreReader(sample.path) as reader, pytest.raises(StoreError, match="read failed: attempt to write a readonly database"):
        reader.query("WITH x AS (SELECT 1) DELETE FROM alarms")
    with sqlite3.connect(sample.path) as con:
        assert con.execute("SELECT count(*) FROM alarms").fetchone()[0] == 4


def test_snapshot_rows(sample):
    with StoreReader(sample.path, clock=lambda: NOW) as reader:
        snap = reader.snapshot()
    crane = snap.camera("crane-north")
    assert crane.health == "ok" and crane.state == "live" and crane.simulated
    assert crane.reg_age_s == pytest.approx(10.0) and crane.last_frame_age_s == pytest.approx(0.4, abs=1e-3)
    # Drift from the first ok registration: the centre moved 29 * 0.01 m, the heading 29 * 0.05 degrees.
    assert crane.drift_m == pytest.approx(0.29) and crane.drift_deg == pytest.approx(1.45)
    assert snap.camera("tower-east").health == "warning" and snap.camera("tower-east").reg_status == "rejected"
    assert snap.camera("gate-ptz").health == "critical" and snap.camera("gate-ptz").active_alarms == 1
    assert [a.raised for a in snap.alarms] == sorted((a.raised for a in snap.alarms), reverse=True)
    assert len(snap.recent["crane-north"]) == 30
    assert [p.time for p in snap.recent["crane-north"]] == sorted(p.time for p in snap.recent["crane-north"])
    assert snap.registrations_total == 43 and snap.clouds_total == 6


def test_recent_is_capped(sample):
    with StoreReader(sample.path, clock=lambda: NOW) as reader:
        rec = reader.snapshot(recent=5).recent["crane-north"]
    assert len(rec) == 5 and rec[-1].time == NOW - 10


def test_heartbeat_staleness(sample):
    stale = STALE_AFTER_BEATS * HEARTBEAT_INTERVAL_S
    beat = NOW - 2.0
    with StoreReader(sample.path, clock=lambda: beat + stale - 0.1) as reader:
        assert reader.snapshot().agent.running
    with StoreReader(sample.path, clock=lambda: beat + stale + 0.1) as reader:
        agent = reader.snapshot().agent
    assert not agent.running and agent.uptime_s is None
    assert agent.summary == f"not running: last heartbeat {stale + 0.1:.0f} s ago (pid 4242)"


def test_heartbeat_interval_matches_the_agent():
    import edgeagent.daemon as agent

    assert agent.HEARTBEAT_S == HEARTBEAT_INTERVAL_S


def test_baselines_table_wins_over_the_first_registration(tmp_path):
    db = tmp_path / "edgeagent.db"
    make_sample_db(db)
    con = sqlite3.connect(db)
    tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master")}
    if "baselines" not in tables:  # schema 1 databases have none: the store adds it in migration 2
        con.execute("CREATE TABLE baselines (camera TEXT PRIMARY KEY, time REAL, centre_x REAL, centre_y REAL, "
                    "centre_z REAL, camera_rotation TEXT, n_registrations INTEGER)")
    last = con.execute("SELECT world_from_camera FROM registrations WHERE camera = 'crane-north' "
                       "ORDER BY time DESC LIMIT 1").fetchone()[0]
    rot = np.asarray(json.loads(last))[:3, :3]
    con.execute("INSERT INTO baselines VALUES ('crane-north', 0, 10.29, 8.29, 30.2, ?, 3)", (json.dumps(rot.tolist()),))
    con.commit()
    con.close()
    with StoreReader(db, clock=lambda: NOW) as reader:
        crane = reader.snapshot().camera("crane-north")
    assert crane.drift_m == pytest.approx(3.29) and crane.drift_deg == pytest.approx(0.0, abs=1e-4)


def test_newest_clouds(sample):
    with StoreReader(sample.path, clock=lambda: NOW) as reader:
        clouds = reader.newest_clouds()
        assert [c.camera for c in clouds] == ["crane-north", "gate-ptz", "tower-east"]
        for c in clouds:
            np.testing.assert_array_equal(c.xyz, sample.newest[c.camera][0])
        assert [c.camera for c in reader.newest_clouds(max_age_s=100)] == ["crane-north", "tower-east"]


def test_empty_database(tmp_path):
    db = tmp_path / "edgeagent.db"
    make_schema_db(db).close()
    with StoreReader(db) as reader:
        snap = reader.snapshot()
        assert snap.cameras == () and snap.alarms == () and not snap.agent.running
        assert "has not run yet" in snap.agent.summary
        assert reader.newest_clouds() == []


def test_acknowledge_alarm(sample):
    first = sample.alarm_ids[1]  # stream_down
    assert acknowledge_alarm(sample.path, first, when=NOW)
    with sqlite3.connect(sample.path) as con:
        assert con.execute("SELECT acknowledged FROM alarms WHERE id = ?", (first,)).fetchone()[0] == NOW
    assert not acknowledge_alarm(sample.path, 999, when=NOW)
    with pytest.raises(StoreError, match="has not run yet"):
        acknowledge_alarm(sample.path.with_name("missing.db"), first)


def _yawed(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])


def test_pose_drift_by_mount():
    base_r = _yawed(0.0) @ np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    # The crane slews 90 degrees on its 12 m circle and sinks 0.3 m: only the 0.3 m counts.
    r = _yawed(90.0) @ base_r
    crane = (0.0, 0.0, 12.0)
    m, d = pose_drift("crane", (0.0, 12.0, 29.7), r, (12.0, 0.0, 30.0), base_r, crane)
    assert m == pytest.approx(0.3) and d is None
    # Off the circle by 0.4 m radially (and 0.3 m down): hypot.
    m, _ = pose_drift("crane", (0.0, 12.4, 29.7), r, (12.0, 0.0, 30.0), base_r, crane)
    assert m == pytest.approx(0.5)
    # Panned 10 degrees on its head without slewing: a view change (docs/alarms.md: only leaving the
    # slewing circle counts for cranes).
    m, d = pose_drift("crane", (12.0, 0.0, 30.0), _yawed(10.0) @ base_r, (12.0, 0.0, 30.0), base_r, crane)
    assert m == pytest.approx(0.0, abs=1e-9) and d is None
    # The same poses on a fixed mount: the whole move and the whole rotation.
    m, d = pose_drift("fixed", (0.0, 12.0, 29.7), r, (12.0, 0.0, 30.0), base_r)
    assert m == pytest.approx(np.sqrt(12**2 + 12**2 + 0.09)) and d == pytest.approx(90.0)
    # PTZ: rotation is a view change, never drift.
    m, d = pose_drift("ptz", (12.0, 0.0, 30.0), r, (12.0, 0.0, 30.0), base_r)
    assert m == 0.0 and d is None


def test_crane_drift_on_the_store_fixture(filled_db, tmp_path):
    from edgeagent.config import load_config
    from tests.fixtures.store import FILLED_NOW
    from tests.tui.sample_db import FILLED_CRANE_TOML, write_config

    cfg = load_config(write_config(tmp_path, filled_db, cameras=FILLED_CRANE_TOML))
    raw = StoreReader(filled_db, clock=lambda: FILLED_NOW).snapshot().camera("crane-north")
    with StoreReader(filled_db, clock=lambda: FILLED_NOW, crane_geometry=crane_geometry_from_config(cfg)) as reader:
        crane = reader.snapshot().camera("crane-north")
    # The fixture's crane slews 2 degrees a frame on its circle: a raw pose change, but no drift.
    assert raw.drift_m > 5 and raw.drift_deg > 30
    assert crane.drift_m == pytest.approx(0.0, abs=1e-6) and crane.drift_deg is None


def test_where_leaves_out_none_and_expands_lists():
    from edgeagent.store.reader import where

    assert where() == ("", [])
    assert where(("camera = ?", None), ("time >= ?", 5.0)) == (" WHERE time >= ?", [5.0])
    assert where(("camera IN ({})", ["a", "b"]), ("status = ?", "ok")) == (" WHERE camera IN (?, ?) AND status = ?", ["a", "b", "ok"])


def test_writer_and_reader_share_one_read_api(filled_db):
    from edgeagent.store import Store
    from tests.fixtures.store import FILLED_NOW, N_PER_CAMERA

    with Store.open(filled_db) as store, StoreReader(filled_db) as reader:
        assert reader.cameras() == store.cameras() and [c.name for c in reader.cameras()] == ["crane-north", "gate", "ptz-east"]
        assert reader.alarms() == store.alarms() and reader.active_alarms("gate") == store.active_alarms("gate") == []
        assert reader.counts() == store.counts() == {"cameras": 3, "registrations": 60, "clouds": 45, "alarms": 5}
        assert sorted(reader.baselines()) == sorted(store.baselines()) == ["crane-north", "gate"]
        assert [r.id for r in reader.registrations()] == [r.id for r in store.registrations()]
        ok_gate = reader.registrations("gate", status="ok", oldest_first=True)
        assert len(ok_gate) == N_PER_CAMERA - 4 - 1 and all(r.ok and r.camera == "gate" for r in ok_gate)
        assert [r.time for r in ok_gate] == sorted(r.time for r in ok_gate)
        t0 = FILLED_NOW - 10.0 * N_PER_CAMERA
        window = reader.registrations(["gate", "ptz-east"], since=t0 + 100.0, until=t0 + 150.0)
        assert {r.camera for r in window} == {"gate", "ptz-east"} and len(window) == 10
        assert all(t0 + 100.0 <= r.time <= t0 + 150.0 for r in window)
        assert [r.time for r in window] == sorted((r.time for r in window), reverse=True)
        assert [r.id for r in reader.recent_registrations("gate", n=3)] == [r.id for r in reader.registrations("gate")[:3]]
        newest = reader.newest_clouds(now=FILLED_NOW)
        assert [c.registration_id for c in newest] == [store.latest_cloud(c.camera).registration_id for c in newest]
