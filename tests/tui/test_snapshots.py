"""SVG snapshots of the dashboard (pytest-textual-snapshot). Update with ``--snapshot-update`` after
checking the pictures in the HTML report. Times come from a fixed clock and polling is manual, so the
pictures only change when the layout, the styles or Textual change."""

from __future__ import annotations

import time

import pytest
import textual

from edgeagent.config import load_config
from edgeagent.tui.app import DashboardApp
from tests.tui.sample_db import NOW, make_sample_db, make_schema_db, write_config

#: The Textual the snapshots were made with; other versions render differently, so those skip.
SNAPSHOT_TEXTUAL = "8.2.8"
SIZE = (140, 40)

pytestmark = pytest.mark.skipif(
    textual.__version__ != SNAPSHOT_TEXTUAL,
    reason=f"snapshots made with Textual {SNAPSHOT_TEXTUAL}, this is {textual.__version__}",
)


@pytest.fixture(autouse=True)
def _utc(monkeypatch):
    """The plots' time axis is in local time: take the pictures in UTC wherever they run."""
    monkeypatch.setenv("TZ", "UTC")
    time.tzset()
    yield
    monkeypatch.undo()
    time.tzset()


def _app(tmp_path, *, empty: bool = False, **kw) -> DashboardApp:
    db = tmp_path / "edgeagent.db"
    if empty:
        make_schema_db(db).close()
    else:
        make_sample_db(db, **kw)
    return DashboardApp(load_config(write_config(tmp_path, db)), clock=lambda: NOW, refresh_s=None)


async def _settle(pilot) -> None:
    """Wait until every DataTable has measured its new rows: Textual sizes the columns on the table's next
    Idle event, and a picture taken before it shows cells cut to their labels' widths (one run in three
    here, on the alarm table). The Textual pinned above keeps that work in these attributes."""
    from textual.widgets import DataTable

    await pilot.pause()
    for _ in range(200):
        tables = list(pilot.app.screen.query(DataTable))
        if not any(t._new_rows or t._updated_cells or t._require_update_dimensions for t in tables):
            break
        await pilot.pause(0.02)
    await pilot.pause()


async def _loaded(pilot) -> None:
    await pilot.app.workers.wait_for_complete()
    for _ in range(100):  # the poll's SnapshotReady message may still be on its way
        if pilot.app.snapshot is not None:
            break
        await pilot.pause(0.02)
    await _settle(pilot)


def test_snapshot_running(snap_compare, tmp_path):
    assert snap_compare(_app(tmp_path), terminal_size=SIZE, run_before=_loaded)


async def _third_camera(pilot) -> None:
    await _loaded(pilot)
    await pilot.press("down", "down")
    # The selection travels as a message (RowHighlighted -> selected -> detail pane): wait for it, so a
    # busy machine cannot take the picture half-way.
    for _ in range(100):
        if pilot.app.selected == "tower-east":
            break
        await pilot.pause(0.02)
    await _settle(pilot)


def test_snapshot_third_camera_selected(snap_compare, tmp_path):
    assert snap_compare(_app(tmp_path), terminal_size=SIZE, run_before=_third_camera)


def test_snapshot_agent_not_running(snap_compare, tmp_path):
    assert snap_compare(_app(tmp_path, agent="stopped"), terminal_size=SIZE, run_before=_loaded)


def test_snapshot_empty_database(snap_compare, tmp_path):
    assert snap_compare(_app(tmp_path, empty=True), terminal_size=SIZE, run_before=_loaded)


def _with_view(tmp_path) -> DashboardApp:
    """The sample database plus a stored view of crane-north (a drawn frame, two points over it)."""
    import sqlite3

    import numpy as np

    from edgeagent.store.thumbs import make_thumbnail

    app = _app(tmp_path)
    img = np.zeros((360, 640, 3), np.uint8)
    img[:150] = (110, 160, 225)  # sky
    img[150:] = (125, 95, 60)  # soil
    img[200:300, 100:260] = (180, 180, 175)  # a slab
    th = make_thumbnail(img)
    with sqlite3.connect(app.db_path) as con:
        con.execute("INSERT INTO thumbnails VALUES ('crane-north', 30, ?, 'ok', ?, ?, ?, '[[90.0, 120.0], [120.0, 140.0]]')",
                    (NOW - 10, th.width, th.height, th.jpeg))
    return app


def test_snapshot_camera_view(snap_compare, tmp_path):
    # The Drift tab: a picture after switching tabs was not reproducible (plotext placed a Quality tick
    # label one column apart between runs); the Quality plots' data are checked in test_views.py.
    assert snap_compare(_with_view(tmp_path), terminal_size=SIZE, run_before=_loaded)


def test_snapshot_ssh_terminal_80x24_agent_not_running(snap_compare, tmp_path):
    """An ssh session: header, cameras and alarms whole; the detail gave way (issue 32)."""
    assert snap_compare(_app(tmp_path, agent="stopped"), terminal_size=(80, 24), run_before=_loaded)


def test_snapshot_large_terminal_200x60(snap_compare, tmp_path):
    assert snap_compare(_app(tmp_path), terminal_size=(200, 60), run_before=_loaded)
