"""The dashboard's Progress pane, driven by the Pilot on a real SQLite file whose judged elements were written by
the daemon's own code (edgeagent.store.progress.save_progress, the rule against flapping with confirm = 1):
counts per storey and class, and the elements whose status changed today (the host's local day), newest first."""

from __future__ import annotations

import time

import pytest

from edgeagent.config import load_config
from edgeagent.store import Store
from edgeagent.store.progress import save_progress
from edgeagent.tui.app import DashboardApp
from edgeagent.tui.components.progress import ProgressChangesTable, ProgressCountsTable, local_day_start
from tests.tui.sample_db import NOW, make_sample_db, write_config
from tests.tui.test_app import settle

pytestmark = pytest.mark.anyio
H = 3600.0


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"


@pytest.fixture(autouse=True)
def _utc(monkeypatch):
    """The host's local day is "today": fix the time zone (NOW is 08:00 UTC, so today began 8 h before)."""
    monkeypatch.setenv("TZ", "UTC")
    time.tzset()
    yield
    monkeypatch.undo()
    time.tzset()


def _el(gid: str, name: str, ifc_class: str, storey: str, status: str, observed: float | None = 0.5,
        reason: str | None = None) -> dict:
    return {"global_id": gid, "ifc_class": ifc_class, "name": name, "storey": storey, "status": status,
            "observed_fraction": observed, "seen_fraction": 0.9, "cameras": ["crane-north"], "first_seen": NOW - 20 * H,
            "last_seen": NOW - 700.0, "voxels": 12, "occupied": 6, "known_free": 5, "reason": reason}


def _judge(s: Store, statuses: dict[str, str], t: float, reasons: dict[str, str] | None = None) -> None:
    plan = [("1C1", "column C1", "IfcColumn", "Level 1"), ("1C2", "column C2", "IfcColumn", "Level 1"),
            ("1W1", "wall W1", "IfcWall", "Level 1"), ("0S0", "slab", "IfcSlab", "Level 0"),
            ("0C3", "column C3", "IfcColumn", "Level 0")]
    why = reasons or {}
    save_progress(s, [_el(g, n, k, st, statuses[g], 0.83 if statuses[g] == "built" or g in why else 0.1, why.get(g))
                      for g, n, k, st in plan], now=t, confirm=1)


def _keys_shown(app) -> set[str]:
    return {k for k, b in app.screen.active_bindings.items() if b.binding.show}


def _app(tmp_path, *, rows: bool = True, ifc: str = "") -> DashboardApp:
    db = tmp_path / "edgeagent.db"
    make_sample_db(db)
    if rows:
        with Store.open(db) as s:
            state = {"1C1": "not built", "1C2": "not built", "1W1": "unseen", "0S0": "built", "0C3": "not built"}
            _judge(s, state, NOW - 10 * H)  # yesterday: first judged
            _judge(s, {**state, "0C3": "built"}, NOW - 9 * H)  # yesterday: C3 built
            _judge(s, {**state, "0C3": "built", "1C1": "partly built"}, NOW - 7 * H)  # today
            # Today, later: W1 not built, a stack standing where it is planned (its faces hidden, just outside occupied).
            _judge(s, {**state, "0C3": "built", "1C1": "built", "1W1": "not built"}, NOW - 600.0, {"1W1": "enclosed"})
    extra = f'[progress]\nifc = "{ifc}"\n' if ifc else ""
    cfg = load_config(write_config(tmp_path, db, cameras=extra))
    return DashboardApp(cfg, clock=lambda: NOW, refresh_s=None)


async def test_progress_pane_counts_and_todays_changes(tmp_path):
    assert local_day_start(NOW) == NOW - 8 * H
    app = _app(tmp_path)
    async with app.run_test(size=(140, 40)) as pilot:
        await settle(app, pilot)
        await pilot.pause()
        # No [progress] ifc in the config: the pane came with the first poll that found judged elements.
        assert app.show_progress and not app.query_one("#progress-pane").display
        assert "b" in _keys_shown(app)  # and its key in the key help
        assert app.query_one("#alarms-pane").display
        await pilot.press("b")
        await pilot.pause()
        assert app.query_one("#progress-pane").display and not app.query_one("#alarms-pane").display
        assert app.query_one("#progress-pane").region.bottom <= 40 - 2  # above the status line and the key help
        counts = app.query_one(ProgressCountsTable)
        rows = [[str(c) for c in counts.get_row_at(i)] for i in range(counts.row_count)]
        # Built, partly, not built, of those with temporary work in their place, unseen, total.
        assert rows == [["Level 0", "IfcColumn", "1", "0", "0", "0", "0", "1"],
                        ["Level 0", "IfcSlab", "1", "0", "0", "0", "0", "1"],
                        ["Level 1", "IfcColumn", "1", "0", "1", "0", "0", "2"],
                        ["Level 1", "IfcWall", "0", "0", "1", "1", "0", "1"]]
        assert [str(c.label) for c in counts.columns.values()][5] == "Temp. work"
        changes = app.query_one(ProgressChangesTable)
        # Today (since 00:00 local): C1 and W1 at 07:50, newest first (C1's earlier change today is replaced
        # by its later one); C3 changed yesterday and is not listed.
        assert [r.global_id for r in changes.changed] == ["1C1", "1W1"]
        first = [str(c) for c in changes.get_row_at(0)]
        assert first == ["07:50:00", "column C1", "IfcColumn", "Level 1", "partly built", "built", "–", "0.83"]
        assert [str(c) for c in changes.get_row_at(1)][4:8] == ["unseen", "not built", "enclosed", "0.83"]
        assert [str(c.label) for c in changes.columns.values()][6] == "Reason"
        assert "local day" in str(app.query_one("#progress-title").content)
        await pilot.press("c")  # no site model here: c says so and the pane stays
        await pilot.pause()
        assert app.query_one("#progress-pane").display
        await pilot.press("b")
        await pilot.pause()
        assert app.query_one("#alarms-pane").display and not app.query_one("#progress-pane").display


async def test_no_progress_pane_without_rows_or_plan(tmp_path):
    app = _app(tmp_path, rows=False)
    async with app.run_test(size=(140, 40)) as pilot:
        await settle(app, pilot)
        assert not app.show_progress and not app.query("#progress-pane")
        assert "b" not in _keys_shown(app)
        await pilot.press("b")
        await pilot.pause()
        assert app.query_one("#alarms-pane").display
        assert "no progress to show" in str(app.query_one("#status-line").content)


async def test_with_a_plan_configured_the_pane_is_there_before_any_judgement(tmp_path):
    app = _app(tmp_path, rows=False, ifc=str(tmp_path / "plan.ifc"))
    async with app.run_test(size=(140, 40)) as pilot:
        await settle(app, pilot)
        await pilot.press("b")
        await pilot.pause()
        assert app.query_one("#progress-pane").display
        assert app.query_one(ProgressCountsTable).row_count == 0 and app.query_one(ProgressChangesTable).row_count == 0
