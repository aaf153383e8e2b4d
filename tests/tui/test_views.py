"""True states, plots, the camera's view and the alarm history, driven by the Pilot on real SQLite files."""

from __future__ import annotations

import contextlib
import sqlite3

import numpy as np
import pytest
from textual.worker import WorkerFailed

from edgeagent.config import load_config
from edgeagent.store.thumbs import make_thumbnail
from edgeagent.tui.app import DashboardApp
from edgeagent.tui.components import AlarmTable, CameraDetail, CameraTable, StatusHeader
from edgeagent.tui.components.alarms import AlarmDetailScreen
from edgeagent.tui.components.thumbnail import ThumbnailView
from tests.tui.sample_db import NOW, insert_registration, make_sample_db, make_schema_db, write_config

SIZE = (140, 40)
pytestmark = pytest.mark.anyio


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"


async def settle(app, pilot) -> None:
    for _ in range(3):  # a key's poll may start another one when it ends
        with contextlib.suppress(WorkerFailed):
            await app.workers.wait_for_complete()
        await pilot.pause()


def _app(tmp_path, db) -> DashboardApp:
    return DashboardApp(load_config(write_config(tmp_path, db)), clock=lambda: NOW, refresh_s=None)


async def test_a_stopped_agent_shows_every_camera_stale_with_its_age(tmp_path):
    db = tmp_path / "edgeagent.db"
    make_sample_db(db, agent="stopped")
    app = _app(tmp_path, db)
    async with app.run_test(size=SIZE) as pilot:
        await settle(app, pilot)
        header = app.query_one(StatusHeader)
        assert header.counts == {"stale": 3}
        assert "3 cameras: 3 stale" in str(header.content)
        table = app.query_one(CameraTable)
        stale_style = table.get_component_rich_style("camera-table--stale", partial=True)
        for view in table.views:
            assert (view.state, view.stream, view.registration, view.health) == ("stale", "stale", "stale", "stale")
            cells = table.get_row(view.name)
            # The stream column says stale with the age of the state written last, never "live"/"down".
            assert str(cells[2]) == "stale · 1.0 s"
            for i in (2, 3, 5, 6, 8, 9):  # stream, fps, last reg., status, inliers, RMSE
                assert cells[i].style == stale_style, (view.name, i)
        detail = str(app.query_one("#detail-text").content)
        assert detail.startswith("crane-north (crane) · stream stale (last known live, written 1.0 s ago)")
        assert "last registration 10 s ago: ok by 2dfm-ransac [STALE: agent not running]" in detail


async def test_a_running_agent_keeps_fresh_fields_and_flags_an_old_registration(tmp_path):
    db = tmp_path / "edgeagent.db"
    make_sample_db(db)
    app = _app(tmp_path, db)
    async with app.run_test(size=SIZE) as pilot:
        await settle(app, pilot)
        assert app.query_one(StatusHeader).counts == {"live": 1, "reconnecting": 1, "down": 1}
        table = app.query_one(CameraTable)
        views = {v.name: v for v in table.views}
        assert (views["crane-north"].stream, views["crane-north"].registration) == ("fresh", "fresh")
        # gate-ptz's stream state is fresh (down), its last registration 50 min old: stale (every 10 s).
        gate = views["gate-ptz"]
        assert (gate.state, gate.stream, gate.registration) == ("down", "fresh", "stale")
        assert table.cell_style(gate, "state") == "critical" and table.cell_style(gate, "status") == "stale"
        assert str(table.get_row("gate-ptz")[2]) == "down"


def _drifting_db(path) -> None:
    """One fixed camera whose centre moves 5 cm per registration (every 60 s) for 30 registrations: it
    passes the 0.5 m drift alarm at the 11th (0.55 m); its RMSE passes 0.5 m at the 21st."""
    con = make_schema_db(path)
    con.execute("BEGIN")
    con.execute("INSERT INTO cameras VALUES ('mast', 'rtsp://10.0.0.9/s', 'fixed', 1)")
    con.execute("INSERT INTO camera_state (camera, state, last_frame_time, fps, updated) VALUES ('mast', 'live', ?, 2.0, ?)",
                (NOW - 1.0, NOW - 1.0))
    for i in range(30):
        insert_registration(con, "mast", NOW - 1800 + 60 * i, centre=(0.05 * i, 0.0, 20.0), rmse=0.3 + 0.01 * i,
                            inliers=400 - 12 * i)
    con.execute("INSERT INTO agent VALUES (1, 4242, '0.1.0', ?, ?, 'c0ffee', 'demo-site', 'ok')", (NOW - 7200, NOW - 2.0))
    con.execute("COMMIT")
    con.close()


async def test_a_drifting_camera_plot_has_the_threshold_and_the_crossing(tmp_path):
    db = tmp_path / "edgeagent.db"
    _drifting_db(db)
    app = _app(tmp_path, db)
    async with app.run_test(size=SIZE) as pilot:
        await settle(app, pilot)
        detail = app.query_one(CameraDetail)
        drift = detail.plot("drift_m").data
        assert (drift.since, drift.until) == (NOW - 86400, NOW) and drift.ylabel == "drift (m)"
        # 24 h in 144 s buckets: each point is a bucket's newest registration (2-3 per bucket).
        (alarm,) = drift.thresholds
        assert alarm.value == 0.5 and alarm.label == "pose_drift > 0.5 m"
        first_bad = next(x for x, y in zip(drift.lines[0].x, drift.lines[0].y, strict=True) if y > 0.5)
        assert drift.crossings == {alarm.label: (first_bad,)} and NOW - 1800 + 660 <= first_bad < NOW - 1800 + 660 + 144
        assert drift.lines[0].y[-1] == pytest.approx(1.45)
        assert drift.xticks and all(":" in label for _, label in drift.xticks)
        site = detail.plot("site").data
        assert sum(sum(ln.y) for ln in site.lines) == 30 and [ln.label for ln in site.lines] == ["ok", "rejected", "failed"]
        # w: the next window (7 d), then 1 h, where every registration is a point of its own.
        await pilot.press("w")
        await settle(app, pilot)
        assert detail.plot("drift_m").data.since == NOW - 7 * 86400
        await pilot.press("w")
        await settle(app, pilot)
        drift = detail.plot("drift_m").data
        assert drift.since == NOW - 3600 and drift.title == "centre drift (m), 1 h"
        assert len(drift.lines[0].x) == 30 and drift.lines[0].y[:2] == pytest.approx((0.0, 0.05))
        assert drift.crossings == {alarm.label: (NOW - 1800 + 60 * 11,)}
        rmse = detail.plot("rmse").data
        reject, warn = rmse.thresholds
        assert (reject.value, warn.value) == (0.5, pytest.approx(0.3))
        assert rmse.crossings == {reject.label: (NOW - 1800 + 60 * 21,), warn.label: (NOW - 1800 + 60,)}
        inliers = detail.plot("inliers").data
        assert inliers.thresholds[0].value == 30 and inliers.crossings == {inliers.thresholds[0].label: ()}


def _frame() -> np.ndarray:
    img = np.zeros((360, 640, 3), np.uint8)
    img[:180] = (90, 140, 220)  # sky over soil
    img[180:] = (120, 90, 60)
    return img


async def test_the_view_of_a_camera_with_a_stored_frame_and_a_placeholder_without(tmp_path):
    db = tmp_path / "edgeagent.db"
    make_sample_db(db)
    th = make_thumbnail(_frame())
    with sqlite3.connect(db) as con:
        con.execute("INSERT INTO thumbnails VALUES ('crane-north', 30, ?, 'ok', ?, ?, ?, '[[10.0, 20.0], [100.0, 50.0]]')",
                    (NOW - 10, th.width, th.height, th.jpeg))
    app = _app(tmp_path, db)
    async with app.run_test(size=SIZE) as pilot:
        await settle(app, pilot)
        view = app.query_one(ThumbnailView)
        assert view.thumbnail is not None and view.thumbnail.points == ((10.0, 20.0), (100.0, 50.0))
        assert view.query_one("#thumb-image").display and not view.query_one("#thumb-placeholder").display
        caption = str(view.query_one("#thumb-caption").content)
        assert "crane-north at" in caption and "(10 s ago) · ok · 2 registered points overlaid" in caption
        pil = view.query_one("#thumb-image").image
        assert pil.size == (320, 180) and pil.getpixel((100, 50)) == (255, 0, 255)  # a point drawn over the frame
        app.query_one(CameraTable).focus()
        await pilot.press("down")
        await settle(app, pilot)
        assert app.selected == "gate-ptz" and view.thumbnail is None
        assert view.query_one("#thumb-placeholder").display and not view.query_one("#thumb-image").display
        assert str(view.query_one("#thumb-placeholder").content) == "no frame stored for this camera yet"


async def test_alarm_history_with_durations_and_details(tmp_path):
    db = tmp_path / "edgeagent.db"
    make_sample_db(db)
    with sqlite3.connect(db) as con:  # the registration before tower-east's quality_degraded was raised
        insert_registration(con, "tower-east", NOW - 650, rmse=0.41, inliers=77)
    app = _app(tmp_path, db)
    async with app.run_test(size=SIZE) as pilot:
        await settle(app, pilot)
        await pilot.press("h")
        await settle(app, pilot)
        table = app.query_one(AlarmTable)
        assert [a.kind for a in table.alarms] == ["quality_degraded", "store_failing"]
        assert [str(table.get_row_at(i)[6]) for i in range(2)] == ["100 s", "100 s"]
        assert "Cleared alarms of the last 7 days" in str(app.query_one("#alarms-title").content)
        table.focus()
        await pilot.press("enter")
        await settle(app, pilot)
        for _ in range(50):
            if isinstance(app.screen, AlarmDetailScreen):
                break
            await pilot.pause(0.02)
        assert isinstance(app.screen, AlarmDetailScreen)
        text = app.screen.text
        assert text.startswith("alarm ") and "quality_degraded (warning) on tower-east" in text
        assert "cleared 2027-01-15 07:51:40Z" in text and "after 100 s" in text
        assert "when raised:" in text and "when cleared:" in text and "from the camera's registration then" in text
        assert text.count("inlier RMSE: 0.410 m") == 2 and "inliers: 77" in text
        await pilot.press("escape")
        await pilot.pause()
        assert not isinstance(app.screen, AlarmDetailScreen)
        await pilot.press("h")
        await settle(app, pilot)
        assert len(table.alarms) == 4


def test_status_text_of_a_stopped_agent_says_stale(tmp_path):
    from edgeagent.tui.report import read_status, status_text

    db = tmp_path / "edgeagent.db"
    make_sample_db(db, agent="stopped")
    text = status_text(read_status(load_config(write_config(tmp_path, db)), clock=lambda: NOW))
    assert "3 cameras: 3 stale · 43 registrations" in text
    rows = [line for line in text.splitlines() if line.startswith(("crane-north", "gate-ptz", "tower-east"))]
    assert len(rows) == 3
    for line in rows:
        assert line.split()[2:5] == ["stale", "·", "1.0"] and line.split()[-1] == "stale"


def test_a_slow_pipeline_is_not_stale_a_stopped_one_is():
    from edgeagent.store.records import CameraRow
    from edgeagent.tui.format import camera_view

    # interval_s 10 s, but each tick takes ~60 s: registrations 60 s apart.
    row = CameraRow("cam", "fixed", True, state="live", state_age_s=2.0, reg_status="ok", reg_age_s=100.0,
                    reg_spacing_s=60.0, health="ok")
    v = camera_view(row, running=True, interval_s=10.0)
    assert (v.stream, v.registration, v.state, v.health, v.interval_s) == ("fresh", "fresh", "live", "ok", 60.0)
    late = camera_view(CameraRow(**{**row.__dict__, "reg_age_s": 200.0}), running=True, interval_s=10.0)
    assert (late.registration, late.state, late.health) == ("stale", "live", "warning")  # live, but not registering
    stopped = camera_view(row, running=False, interval_s=10.0)
    assert (stopped.stream, stopped.registration, stopped.state, stopped.health) == ("stale",) * 4
    never = camera_view(CameraRow("new", "fixed", True), running=True)
    assert (never.stream, never.registration, never.state) == ("unknown", "unknown", "unknown")


def test_no_orientation_threshold_for_a_mount_whose_rotation_does_not_count():
    from edgeagent.store.records import MetricSeries
    from edgeagent.tui.plots import camera_plots

    s = MetricSeries("gate", "ptz", 0.0, 3600.0, 6.0, (60.0, 120.0), (1, 1), (1, 1), (0.1, 0.1), (300, 300),
                     (0.1, 0.2), (None, None))
    th = {"drift_deg": (), "drift_m": ()}
    from edgeagent.tui.plots import Threshold

    th["drift_deg"] = (Threshold("pose_drift > 2°", 2.0),)
    deg = camera_plots(s, th, "1 h")["drift_deg"]
    assert deg.thresholds == () and deg.note == "ptz: rotation is a view change" and deg.empty
    fixed = camera_plots(MetricSeries(**{**s.__dict__, "mount": "fixed", "drift_deg": (0.5, 2.5)}), th, "1 h")["drift_deg"]
    assert fixed.thresholds[0].value == 2.0 and fixed.note == "" and fixed.crossings == {"pose_drift > 2°": (120.0,)}
