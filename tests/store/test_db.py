"""Store API against real SQLite files."""

from __future__ import annotations

import dataclasses
import sqlite3

import numpy as np
import pytest

from edgeagent.config import CameraConfig
from edgeagent.errors import StoreError
from edgeagent.registration.result import RegistrationResult
from edgeagent.store import Store
from edgeagent.store.schema import SCHEMA_VERSION
from tests.fixtures.store import FILLED_NOW, FILLED_PASSWORD, N_PER_CAMERA


def _ok_result(n_points: int = 5) -> RegistrationResult:
    rot = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # looking along +x, level
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = [1.0, 2.0, 3.0]
    xyz = np.arange(n_points * 3, dtype=np.float32).reshape(-1, 3)
    rgb = np.full((n_points, 3), 200, np.uint8)
    return RegistrationResult(status="ok", method="pnp", world_from_camera=m, n_inliers=50, inlier_ratio=0.5,
                              timings_ms={"pnp": 12.5}, cloud_xyz=xyz, cloud_rgb=rgb, extras={"focal_px": np.float32(800.0)})


@pytest.fixture
def store(tmp_path):
    s = Store.open(tmp_path / "t.db")
    s.upsert_camera(CameraConfig(name="cam", url="rtsp://user:hunter2@192.0.2.1/s"))
    yield s
    s.close()


def test_open_sets_wal_foreign_keys_and_migrates(tmp_path):
    path = tmp_path / "new.db"
    with Store.open(path) as s:
        assert s.schema_version() == SCHEMA_VERSION
        assert s.query("PRAGMA journal_mode")[0]["journal_mode"] == "wal"
        assert s.query("PRAGMA foreign_keys")[0]["foreign_keys"] == 1
        assert s.query("PRAGMA auto_vacuum")[0]["auto_vacuum"] == 2  # incremental
        versions = [r["version"] for r in s.query("SELECT version FROM schema_version ORDER BY version")]
        assert versions == list(range(1, SCHEMA_VERSION + 1))
    with Store.open(path) as s:  # reopening applies nothing twice
        assert s.schema_version() == SCHEMA_VERSION


def test_add_registration_row_and_cloud(store):
    rid = store.add_registration("cam", _ok_result(), time=100.0)
    row = store.registration(rid)
    assert row.status == "ok" and row.has_cloud and row.time == 100.0
    np.testing.assert_allclose(row.centre, [1.0, 2.0, 3.0])
    assert row.world_from_camera.shape == (4, 4)
    assert row.yaw_deg == pytest.approx(0.0) and row.pitch_deg == pytest.approx(0.0) and row.roll_deg == pytest.approx(0.0)
    assert row.timings_ms == {"pnp": 12.5} and row.extras == {"focal_px": 800.0}
    cloud = store.cloud(rid)
    assert cloud.point_count == 5
    np.testing.assert_array_equal(cloud.xyz, _ok_result().cloud_xyz)
    bounds = store.query("SELECT min_x, max_z FROM clouds WHERE registration_id = ?", [rid])[0]
    assert bounds == {"min_x": 0.0, "max_z": 14.0}


def test_a_clouds_point_weights_are_stored_with_it_in_a_byte_a_point(store):
    from edgeagent.store.blobs import decode_cloud, encode_cloud

    res = _ok_result()
    assert store.cloud(store.add_registration("cam", res, time=100.0)).weight is None  # no weights: all 1
    w = np.array([1.0, 0.25, 1.0, 0.0, 0.5], np.float32)
    rid = store.add_registration("cam", dataclasses.replace(res, cloud_weight=w), time=101.0)
    np.testing.assert_allclose(store.cloud(rid).weight, w, atol=0.5 / 255)
    size = store.query("SELECT length(data) AS n FROM clouds WHERE registration_id = ?", [rid])[0]["n"]
    assert size == 5 * 16
    # The daemon's dense cloud replaces the sparse one with its weights; all 1 is stored as a cloud without.
    assert store.replace_cloud(rid, res.cloud_xyz, res.cloud_rgb, weight=np.ones(5))
    assert store.cloud(rid).weight is None
    assert store.query("SELECT length(data) AS n FROM clouds WHERE registration_id = ?", [rid])[0]["n"] == 5 * 15
    assert store.replace_cloud(rid, res.cloud_xyz, res.cloud_rgb, weight=w[::-1])
    np.testing.assert_allclose(store.cloud(rid).weight, w[::-1], atol=0.5 / 255)
    with pytest.raises(ValueError, match="5 points but 4 weights"):
        encode_cloud(res.cloud_xyz, res.cloud_rgb, w[:4])
    with pytest.raises(ValueError, match="cloud blob has 79 bytes, expected 75 \\(or 80 with weights\\) for 5 points"):
        decode_cloud(b"\0" * 79, 5)


def test_a_clouds_sight_points_are_stored_beside_it_and_an_older_row_has_none(store, caplog):
    from edgeagent.store.blobs import decode_sight

    res = _ok_result()
    assert store.cloud(store.add_registration("cam", res, time=100.0)).sight is None
    sight = np.array([[50.0, 1.0, 2.0], [51.0, -1.5, 0.25]], np.float32)
    rid = store.add_registration("cam", dataclasses.replace(res, sight_xyz=sight), time=101.0)
    np.testing.assert_array_equal(store.cloud(rid).sight, sight)
    assert store.cloud(rid).point_count == 5  # the sight points are not the cloud's
    assert store.query("SELECT length(sight) AS n FROM clouds WHERE registration_id = ?", [rid])[0]["n"] == 2 * 12
    # The dense cloud replaces the sparse one with its own sight points, or with none.
    assert store.replace_cloud(rid, res.cloud_xyz, res.cloud_rgb, sight=sight[:1])
    np.testing.assert_array_equal(store.cloud(rid).sight, sight[:1])
    assert store.replace_cloud(rid, res.cloud_xyz, res.cloud_rgb, sight=np.zeros((0, 3)))
    assert store.cloud(rid).sight is None
    with pytest.raises(ValueError, match="sight blob has 13 bytes, not a multiple of 12"):
        decode_sight(b"\0" * 13)
    # A damaged sight BLOB costs only the sight points: the cloud still reads, named in the log.
    store.replace_cloud(rid, res.cloud_xyz, res.cloud_rgb, sight=sight)
    with store._write("damaging a sight blob") as c:
        c.execute("UPDATE clouds SET sight = ? WHERE registration_id = ?", (b"\0" * 13, rid))
    with caplog.at_level("WARNING"):
        back = store.cloud(rid)
    assert back.sight is None and back.point_count == 5
    assert f"sight points of registration {rid} left out: sight blob has 13 bytes" in caplog.text


def test_gate_and_sim3_verdict_are_columns(store):
    # 2dfm-ransac on pnp's adopted pose: pnp's gate decided; the Sim3's failing verdict is kept beside it.
    res = dataclasses.replace(_ok_result(), method="2dfm-ransac", gate="pnp",
                              sim3_verdict="residual RMSE 0.900 m > 0.500 m")
    row = store.registration(store.add_registration("cam", res))
    assert row.gate == "pnp" and row.sim3_verdict == "residual RMSE 0.900 m > 0.500 m"
    cols = store.query("SELECT gate, sim3_verdict FROM registrations WHERE gate = 'pnp'")
    assert cols == [{"gate": "pnp", "sim3_verdict": "residual RMSE 0.900 m > 0.500 m"}]
    plain = store.registration(store.add_registration("cam", _ok_result()))
    assert plain.gate is None and plain.sim3_verdict is None


def test_rejected_and_empty_results_store_no_cloud(store):
    rejected = RegistrationResult(status="rejected", method="pnp", reason="too few inliers", inlier_ratio=float("nan"),
                                  cloud_xyz=np.zeros((3, 3), np.float32), cloud_rgb=np.zeros((3, 3), np.uint8))
    rid = store.add_registration("cam", rejected)
    empty_ok = store.add_registration("cam", _ok_result(0))
    assert store.cloud(rid) is None and store.cloud(empty_ok) is None
    assert store.registration(rid).inlier_ratio is None  # NaN is stored as NULL
    assert store.registration(rid).reason == "too few inliers"


def test_unknown_camera_is_a_store_error_naming_the_file(store):
    with pytest.raises(StoreError, match="upsert_camera") as exc:
        store.add_registration("nope", _ok_result())
    assert str(store.path) in str(exc.value)
    assert store.counts()["registrations"] == 0


def test_password_never_stored(store, tmp_path):
    store.set_camera_state("cam", "down", last_error="cannot open rtsp://user:hunter2@192.0.2.1/s")
    store.raise_alarm("stream_down", "rtsp://user:hunter2@192.0.2.1/s is down", camera="cam")
    assert store.cameras()[0].url_masked == "rtsp://user:***@192.0.2.1/s"
    store.close()
    raw = b"".join(p.read_bytes() for p in tmp_path.iterdir() if p.name.startswith("t.db"))
    assert b"hunter2" not in raw and b"user:***@" in raw


def test_set_camera_state_keeps_unset_columns(store):
    store.set_camera_state("cam", "live", fps=10.0, frames=5, updated=1.0)
    store.set_camera_state("cam", "reconnecting", reconnects=1, updated=2.0)
    state = store.camera_states()["cam"]
    assert (state.state, state.fps, state.frames, state.reconnects, state.updated) == ("reconnecting", 10.0, 5, 1, 2.0)
    with pytest.raises(StoreError, match="no column"):
        store.set_camera_state("cam", "live", bogus=1)
    with pytest.raises(StoreError, match="not one of"):
        store.set_camera_state("cam", "asleep")


def test_alarm_lifecycle(store):
    a = store.raise_alarm("stream_down", "no frames", camera="cam", severity="critical", time=10.0)
    assert store.raise_alarm("stream_down", "still no frames", camera="cam", time=11.0) == a  # no duplicate
    g = store.raise_alarm("store_failing", "disk full", severity="critical", time=12.0)
    assert {x.id for x in store.active_alarms()} == {a, g}
    assert [x.id for x in store.active_alarms("cam")] == [a]
    assert store.acknowledge_alarm(a, time=13.0) is True
    assert store.acknowledge_alarm(999) is False
    assert store.clear_alarm("stream_down", camera="cam", time=14.0) == a
    assert store.clear_alarm("stream_down", camera="cam") is None
    assert store.clear_alarm("store_failing", camera="cam") is None  # agent-wide is not per camera
    row = next(x for x in store.alarms() if x.id == a)
    assert (row.message, row.raised, row.cleared, row.acknowledged, row.active) == ("still no frames", 10.0, 14.0, 13.0, False)
    assert store.raise_alarm("stream_down", "again", camera="cam", time=20.0) != a


def test_beat_resets_started_on_new_pid(store):
    store.beat(1, "0.1", "h", "site", "ok", time=10.0)
    store.beat(1, "0.1", "h", "site", "ok", time=20.0)
    assert (store.agent()["started"], store.agent()["last_beat"]) == (10.0, 20.0)
    store.beat(2, "0.1", "h", "site", "restarted", time=30.0)
    assert store.agent()["started"] == 30.0 and store.agent()["status"] == "restarted"


def test_baseline_roundtrip(store):
    r = np.eye(3)
    store.set_baseline("cam", np.array([1.0, 2.0, 3.0]), r, n_registrations=3, time=5.0)
    b = store.baselines()["cam"]
    np.testing.assert_allclose(b.centre, [1, 2, 3])
    np.testing.assert_allclose(b.rotation, r)
    assert store.reset_baseline("cam") and store.baselines() == {}


def test_readonly_store_refuses_writes_and_missing_files(tmp_path, store):
    with pytest.raises(StoreError, match="no database here"):
        Store.open(tmp_path / "missing.db", readonly=True)
    ro = Store.open(store.path, readonly=True)
    with pytest.raises(StoreError, match="read-only"):
        ro.raise_alarm("stream_down", "x", camera="cam")
    with pytest.raises(StoreError, match="read-only"):
        ro.query("DELETE FROM alarms")
    ro.close()


@pytest.mark.parametrize(
    "statement",
    [
        "WITH x AS (SELECT 1) DELETE FROM registrations",
        "WITH x AS (SELECT 1) UPDATE alarms SET message = 'gone'",
        "DELETE FROM cameras",
        "PRAGMA user_version = 99",
    ],
)
def test_query_on_the_writer_cannot_write(store, statement):
    rid = store.add_registration("cam", _ok_result())
    store.raise_alarm("stream_down", "no frames", camera="cam", time=1.0)
    with pytest.raises(StoreError, match=r"t\.db: query\(\) is read-only"):
        store.query(statement)
    assert store.registration(rid) is not None and store.cloud(rid) is not None
    assert [a.message for a in store.active_alarms()] == ["no frames"]
    assert [c.name for c in store.cameras()] == ["cam"]
    assert store.schema_version() == SCHEMA_VERSION
    # The writer still writes, and query() sees its commits.
    store.add_registration("cam", _ok_result(), time=2.0)
    assert store.query("SELECT count(*) AS n FROM registrations")[0]["n"] == 2


def test_max_page_count_caps_the_writer_only(store):
    pages = store.query("PRAGMA page_count")[0]["page_count"]
    assert store.set_max_page_count(pages + 1) == pages + 1
    with pytest.raises(StoreError, match="full"):
        store.add_registration("cam", _ok_result(20_000))
    store.set_max_page_count(1073741823)
    assert store.add_registration("cam", _ok_result(20_000)) > 0


def test_corrupt_file_is_reported_with_the_remedy(tmp_path):
    path = tmp_path / "bad.db"
    path.write_bytes(b"this is not a database" * 100)
    with pytest.raises(StoreError, match=r"bad\.db.*corrupt"):
        Store.open(path)


def test_newer_schema_is_refused(tmp_path):
    path = tmp_path / "n.db"
    Store.open(path).close()
    with sqlite3.connect(path) as c:
        c.execute("INSERT INTO schema_version VALUES (?, 0)", (SCHEMA_VERSION + 1,))
    with pytest.raises(StoreError, match="newer than this edgeagent"):
        Store.open(path)


def test_missing_folder_is_named(tmp_path):
    with pytest.raises(StoreError, match="does not exist"):
        Store.open(tmp_path / "no" / "such" / "x.db")


def test_filled_fixture(filled_store):
    counts = filled_store.counts()
    assert counts["cameras"] == 3 and counts["registrations"] == 3 * N_PER_CAMERA
    assert counts["clouds"] == 45  # 15 ok of 20 per camera
    active = {(a.camera, a.kind) for a in filled_store.active_alarms()}
    assert active == {("ptz-east", "stream_down"), ("crane-north", "pose_drift")}
    assert filled_store.agent()["last_beat"] == FILLED_NOW
    assert FILLED_PASSWORD not in filled_store.camera_states()["gate"].last_error
    assert filled_store.latest_cloud("gate").point_count == 40


def test_database_built_from_migrations_is_recognised(tmp_path):
    """A file made straight from MIGRATIONS with PRAGMA user_version (the dashboard's samples) opens as is."""
    from edgeagent.store.schema import MIGRATIONS

    path = tmp_path / "sample.db"
    con = sqlite3.connect(path)
    con.executescript(MIGRATIONS[0])
    con.execute("PRAGMA user_version = 1")
    con.close()
    with Store.open(path) as s:
        assert s.schema_version() == SCHEMA_VERSION
        assert s.baselines() == {}


def test_save_camera_stats_from_a_capture_record(store):
    from edgeagent.capture.health import CameraStats

    stats = CameraStats(camera="cam", url="rtsp://user:***@192.0.2.1/s", state="live", fps=9.5, nominal_fps=10.0,
                        frames=120, accepted=11, rejected={"black": 2, "frozen": 1}, frozen_run=0, stalls_1h=1,
                        reconnects_1h=2, reconnects=3, last_frame_at=99.5, last_error="timeout", quality="fair",
                        width=640, height=480, updated=100.0)
    store.save_camera_stats(stats)
    state = store.camera_states()["cam"]
    assert (state.state, state.fps, state.frames, state.rejected_frames, state.reconnects_1h) == ("live", 9.5, 120, 3, 2)
    assert (state.last_frame_time, state.quality, state.last_error, state.updated) == (99.5, "fair", "timeout", 100.0)
