"""The dashboard driven by the Pilot against real SQLite files (sample and store-fixture databases)."""

from __future__ import annotations

import contextlib
import sqlite3
import threading

import numpy as np
import pytest
from textual.worker import WorkerFailed

from edgeagent.config import load_config
from edgeagent.export import read_ply
from edgeagent.tui.app import DashboardApp
from edgeagent.tui.components import AlarmTable, CameraDetail, CameraTable, StatusHeader
from tests.tui.sample_db import NOW, insert_registration, make_sample_db, make_schema_db, write_config

SIZE = (140, 40)

# Async tests run on anyio's pytest plugin (installed with Textual's dependencies), asyncio backend.
pytestmark = pytest.mark.anyio


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"


def text_of(widget) -> str:
    return str(widget.content)


def make_app(tmp_path, **sample_kw) -> DashboardApp:
    db = tmp_path / "edgeagent.db"
    if sample_kw.pop("empty", False):
        make_schema_db(db).close()
    elif not sample_kw.pop("missing", False):
        make_sample_db(db, **sample_kw)
    return DashboardApp(load_config(write_config(tmp_path, db)), clock=lambda: NOW, refresh_s=None)


async def select(app, pilot, key: str, name: str) -> None:
    """Press ``key`` and wait until the selection message has reached the app and the detail pane."""
    await pilot.press(key)
    for _ in range(100):
        if app.selected == name:
            break
        await pilot.pause(0.02)
    await pilot.pause()
    assert app.selected == name


async def settle(app, pilot) -> None:
    # A failed worker is reported by the app (on_worker_state_changed); the test checks what it shows.
    with contextlib.suppress(WorkerFailed):
        await app.workers.wait_for_complete()
    await pilot.pause()


async def test_running_agent_cameras_and_detail(tmp_path):
    app = make_app(tmp_path)
    async with app.run_test(size=SIZE) as pilot:
        await settle(app, pilot)
        header = app.query_one(StatusHeader)
        assert header.has_class("-running")
        assert "agent running · pid 4242 · heartbeat 2.0 s ago · up 3 h 02 min" in text_of(header)
        table = app.query_one(CameraTable)
        assert table.row_count == 3
        assert [str(c) for c in table.get_row("crane-north")][:7] == ["crane-north", "crane", "live", "5.0", "0.4 s", "10 s", "ok"]
        assert app.selected == "crane-north"
        detail = text_of(app.query_one("#detail-text"))
        assert "simulated pointmap" in detail and "survey image DJI_0042.JPG" in detail
        assert "drift 0.29 m / 1.4°" in detail
        rmse = app.query_one(CameraDetail).plot("rmse").data
        # 24 h in 144 s buckets, each the worst (largest) RMSE of its registrations; the newest last.
        assert rmse.lines[0].x[-1] == NOW - 10 and len(rmse.lines[0].y) == 3
        assert rmse.lines[0].y[-1] >= 0.12 + 0.03 * np.cos(29 / 4) - 1e-12
        # Selection follows the cursor: the detail pane shows the next camera.
        await select(app, pilot, "down", "gate-ptz")
        detail = text_of(app.query_one("#detail-text"))
        assert detail.startswith("gate-ptz (ptz) · stream down") and "simulated pointmap" not in detail
        await settle(app, pilot)
        assert app.query_one(CameraDetail).plot("inliers").data.lines[0].y == (150.0,)  # one registration, 50 min ago
        await select(app, pilot, "down", "tower-east")
        assert "last registration 20 s ago: rejected by pnp (too few inliers (12 < 30))" in text_of(app.query_one("#detail-text"))
        # A refresh keeps the selection.
        await pilot.press("r")
        await settle(app, pilot)
        assert app.selected == "tower-east" and table.cursor_row == 2


async def test_not_running_is_said_plainly(tmp_path):
    app = make_app(tmp_path, agent="stopped")
    async with app.run_test(size=SIZE) as pilot:
        await settle(app, pilot)
        header = app.query_one(StatusHeader)
        assert header.has_class("-stopped") and not header.has_class("-running")
        assert "agent NOT RUNNING · last heartbeat 1 h 00 min ago (pid 4242)" in text_of(header)


async def test_a_failing_store_is_said_plainly(tmp_path):
    """The daemon is alive (its lock held, its heartbeat file fresh) but cannot write the database."""
    import os

    from edgeagent.store.beat import BeatFile
    from edgeagent.store.lock import InstanceLock

    app = make_app(tmp_path, agent="stopped")  # the row's beat stopped an hour ago
    db = tmp_path / "edgeagent.db"
    with InstanceLock(db):
        beat = BeatFile(db).open()
        beat.write({"pid": os.getpid(), "version": "0.1.0", "started": NOW - 7200, "beat": NOW - 1.0,
                    "store_failing_since": NOW - 3600.0, "store_error": "database or disk is full"})
        async with app.run_test(size=SIZE) as pilot:
            await settle(app, pilot)
            header = app.query_one(StatusHeader)
            assert header.has_class("-error") and not header.has_class("-stopped")
            assert "agent running, STORE FAILING since 2027-01-15 07:00:00Z (1 h 00 min ago): database or disk is full" in text_of(header)
        beat.close()


async def test_empty_database(tmp_path):
    app = make_app(tmp_path, empty=True)
    async with app.run_test(size=SIZE) as pilot:
        await settle(app, pilot)
        assert "agent NOT RUNNING · no heartbeat recorded (the daemon has not run yet)" in text_of(app.query_one(StatusHeader))
        assert app.query_one(CameraTable).row_count == 0
        assert app.query_one(AlarmTable).row_count == 0
        assert text_of(app.query_one("#detail-text")) == "no cameras in the database yet"
        await pilot.press("a")
        assert text_of(app.query_one("#status-line")) == "no alarm to acknowledge"
        await pilot.press("e")
        await settle(app, pilot)
        line = app.query_one("#status-line")
        assert line.has_class("-error") and "export failed" in text_of(line) and "nothing to export" in text_of(line)


async def test_missing_database_then_the_daemon_starts(tmp_path):
    app = make_app(tmp_path, missing=True)
    async with app.run_test(size=SIZE) as pilot:
        await settle(app, pilot)
        header = app.query_one(StatusHeader)
        assert header.has_class("-error")
        assert "database not found: the daemon has not run yet" in text_of(header)
        make_sample_db(app.db_path)
        await pilot.press("r")
        await settle(app, pilot)
        assert header.has_class("-running") and app.query_one(CameraTable).row_count == 3


async def test_alarms_newest_first_and_acknowledge(tmp_path):
    app = make_app(tmp_path)
    async with app.run_test(size=SIZE) as pilot:
        await settle(app, pilot)
        alarms = app.query_one(AlarmTable)
        assert [a.kind for a in alarms.alarms] == ["registration_failing", "stream_down", "quality_degraded", "store_failing"]
        alarms.focus()
        await pilot.press("down")  # stream_down on gate-ptz
        await pilot.press("a")
        await settle(app, pilot)
        assert "acknowledged alarm" in text_of(app.query_one("#status-line"))
        with sqlite3.connect(app.db_path) as con:
            acked = dict(con.execute("SELECT kind, acknowledged FROM alarms").fetchall())
        assert acked["stream_down"] == NOW and acked["registration_failing"] is None
        # The list shows it after the poll that follows, and a second `a` says so.
        assert str(alarms.get_row_at(1)[5]) == "active, ack"
        await pilot.press("a")
        assert "already acknowledged" in text_of(app.query_one("#status-line"))


async def test_export_key_writes_the_site_cloud(tmp_path):
    app = make_app(tmp_path)
    async with app.run_test(size=SIZE) as pilot:
        await settle(app, pilot)
        await pilot.press("e")
        await settle(app, pilot)
        out = tmp_path / "exports" / "site-20270115-080000.ply"
        assert out.is_file()
        assert app.last_export.path == out
        assert text_of(app.query_one("#status-line")) == f"exported 800 points from 3 camera(s) to {out}"
        assert read_ply(out)[0].shape == (800, 3)
        # A second export in the same second (the test clock stands still) gets a fresh name, and the
        # folder it made the first time is reused; the first file is not touched.
        first = out.read_bytes()
        await pilot.press("e")
        await settle(app, pilot)
        again = tmp_path / "exports" / "site-20270115-080000-2.ply"
        assert app.last_export.path == again and again.is_file()
        assert out.read_bytes() == first


async def test_quit_key(tmp_path):
    app = make_app(tmp_path)
    async with app.run_test(size=SIZE) as pilot:
        await settle(app, pilot)
        assert app.is_running
        await pilot.press("q")
        await pilot.pause()
        assert not app.is_running
    assert app.return_code == 0


async def test_polls_while_a_writer_commits(tmp_path):
    """The daemon keeps writing while the dashboard polls: every poll reads a whole snapshot."""
    app = make_app(tmp_path)
    stop = threading.Event()

    def write() -> None:
        con = sqlite3.connect(app.db_path, isolation_level=None, timeout=10)
        i = 0
        while not stop.is_set() and i < 400:
            i += 1
            con.execute("BEGIN IMMEDIATE")
            insert_registration(con, "crane-north", NOW + i, inliers=1000 + i)
            con.execute("COMMIT")
        con.close()

    async with app.run_test(size=SIZE) as pilot:
        await settle(app, pilot)
        before = app.snapshot.registrations_total
        writer = threading.Thread(target=write, daemon=True)
        writer.start()
        try:
            for _ in range(10):
                await pilot.press("r")
                await settle(app, pilot)
                snap = app.snapshot
                cam = snap.camera("crane-north")
                # The row and the totals come from the same transaction: the i-th write has 1000 + i inliers.
                written = snap.registrations_total - before
                assert (cam.n_inliers - 1000 if written else 0) == written
        finally:
            stop.set()
            writer.join(10)
        await pilot.press("r")
        await settle(app, pilot)
        assert app.snapshot.registrations_total > before


async def test_dashboard_on_the_store_fixture(filled_db, tmp_path):
    from tests.fixtures.store import FILLED_NOW, FILLED_PASSWORD

    app = DashboardApp(load_config(write_config(tmp_path, filled_db)), clock=lambda: FILLED_NOW, refresh_s=None)
    async with app.run_test(size=SIZE) as pilot:
        await settle(app, pilot)
        table = app.query_one(CameraTable)
        assert table.row_count == 3 and app.query_one(StatusHeader).has_class("-running")
        await select(app, pilot, "down", "gate")
        detail = text_of(app.query_one("#detail-text"))
        assert detail.startswith("gate (fixed) · stream reconnecting")
        assert "rtsp://viewer:***@10.0.0.6:554/gate" in detail and FILLED_PASSWORD not in detail
        kinds = [a.kind for a in app.query_one(AlarmTable).alarms]
        assert kinds[0] == "pose_drift" and "stream_down" in kinds


def test_dashboard_command_rejects_bad_input(tmp_path, capsys):
    from edgeagent.cli import main

    cfg = write_config(tmp_path, tmp_path / "edgeagent.db")
    assert main(["dashboard", "--config", str(cfg), "--refresh", "0"]) == 2
    assert "--refresh must be a positive number of seconds, got 0.0" in capsys.readouterr().err
    assert main(["dashboard", "--config", str(cfg), "--history-days", "-1"]) == 2
    assert "--history-days must be a positive number of days, got -1.0" in capsys.readouterr().err
    assert main(["dashboard", "--config", str(tmp_path / "missing.toml")]) == 2
    assert "missing.toml: config file not found" in capsys.readouterr().err


async def test_an_unexpected_poll_failure_is_shown_not_fatal(tmp_path):
    app = make_app(tmp_path)
    with sqlite3.connect(app.db_path) as con:  # a corrupt value the reader cannot turn into a number
        con.execute("UPDATE registrations SET centre_x = 'abc' WHERE camera = 'crane-north'")
    async with app.run_test(size=SIZE) as pilot:
        await settle(app, pilot)
        assert app.is_running
        header = app.query_one(StatusHeader)
        assert header.has_class("-error") and "poll failed: ValueError" in text_of(header)
        with sqlite3.connect(app.db_path) as con:
            con.execute("UPDATE registrations SET centre_x = 10.0 WHERE camera = 'crane-north'")
        await pilot.press("r")
        await settle(app, pilot)
        assert header.has_class("-running") and app.query_one(CameraTable).row_count == 3


@pytest.mark.parametrize("size", [(80, 24), (100, 30), (200, 60)])
async def test_small_terminals_keep_the_header_cameras_and_alarms_on_screen(tmp_path, size):
    """At 80x24 (an ssh session) the camera detail gives way; the header, camera table, alarms and status
    line stay whole on the screen (issue 32: they were scrolled off)."""
    app = make_app(tmp_path, agent="stopped")
    w, h = size
    async with app.run_test(size=size) as pilot:
        await settle(app, pilot)
        for wid in ("#header", "#cameras", "#alarms-pane", "#status-line"):
            r = app.query_one(wid).region
            assert r.height > 0 and r.y >= 0 and r.bottom <= h and r.width == w, (wid, r)
        assert "NOT RUNNING" in str(app.query_one(StatusHeader).render())
        detail = app.query_one("#detail").region
        assert (detail.height > 0) == (h >= 36)  # the detail shows only where it fits
        if detail.height:
            assert detail.bottom <= h


async def test_the_changes_key_says_why_it_cannot_act(tmp_path):
    app = make_app(tmp_path)  # [sitemodel] off
    async with app.run_test(size=SIZE) as pilot:
        await settle(app, pilot)
        await pilot.press("c")
        await pilot.pause()
        assert "site model is off" in text_of(app.query_one("#status-line"))


async def test_one_line_texts_cut_by_a_narrow_terminal_end_in_an_ellipsis(tmp_path):
    """At 80x24 the header's counts and the alarms' title do not fit: they end in "…", never cut mid-word
    without one (issue 32); at 200 columns the same texts are whole."""
    from textual.geometry import Region

    def shown(app, wid: str) -> list[str]:
        w = app.query_one(wid)
        return [s.text.rstrip() for s in w.render_lines(Region(0, 0, w.outer_size.width, w.outer_size.height))]

    for size, cut in (((80, 24), True), ((200, 60), False)):
        (tmp_path / f"{size[0]}").mkdir()
        app = make_app(tmp_path / f"{size[0]}", agent="stopped")
        async with app.run_test(size=size) as pilot:
            await settle(app, pilot)
            title = shown(app, "#alarms-title")[0]
            header = shown(app, "#header")
            assert title.endswith("…") == cut, title
            assert header[1].endswith("…") == cut, header
            if not cut:
                assert title.endswith("history of cleared alarms)") and "active alarm" in header[1]
