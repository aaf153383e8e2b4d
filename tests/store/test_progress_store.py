"""The plan's judged elements in the store (edgeagent.store.progress) on real SQLite files: the rule against
flapping, the ``progress_changed`` alarm row and outbox event of a confirmed change, the rows of elements
gone from the plan, the dashboard's queries, and a failed write that leaves the previous state whole."""

from __future__ import annotations

import json
import sqlite3

import pytest

from edgeagent.errors import StoreError
from edgeagent.store import Store
from edgeagent.store.progress import (
    PROGRESS_CHANGED,
    load_progress,
    progress_changed_since,
    progress_counts,
    reason_counts,
    reason_totals,
    save_progress,
    status_totals,
    step_status,
)
from edgeagent.store.reader import StoreReader


def _el(gid: str, status: str, *, name: str = "", ifc_class: str = "IfcColumn", storey: str = "Level 1",
        observed: float | None = 0.5, reason: str | None = None) -> dict:
    return {"global_id": gid, "ifc_class": ifc_class, "name": name or gid.lower(), "storey": storey, "status": status,
            "observed_fraction": observed, "seen_fraction": 0.9, "cameras": ["a"], "first_seen": 1.0, "last_seen": 2.0,
            "voxels": 10, "occupied": 5, "known_free": 4, "reason": reason}


def test_step_status_confirms_after_n_in_a_row():
    assert step_status(None, "built", 2) == ("built", None, 0, False)  # first: recorded, no change
    assert step_status(("not built", None, 0), "not built", 2) == ("not built", None, 0, False)
    assert step_status(("not built", None, 0), "built", 2) == ("not built", "built", 1, False)
    assert step_status(("not built", "built", 1), "built", 2) == ("built", None, 0, True)
    # A third status starts the count again; agreeing with the stored one forgets the pending one.
    assert step_status(("not built", "built", 1), "partly built", 2) == ("not built", "partly built", 1, False)
    assert step_status(("not built", "built", 1), "not built", 2) == ("not built", None, 0, False)
    assert step_status(("not built", None, 0), "built", 1) == ("built", None, 0, True)
    assert step_status(("not built", "built", 2), "built", 4) == ("not built", "built", 3, False)


def test_first_judgement_records_a_flip_waits_and_a_confirmed_change_queues_one_event(tmp_path):
    with Store.open(tmp_path / "s.db") as s:
        s.set_sinks(["webhook:http://127.0.0.1:9/hook"])  # a sink: the outbox keeps events
        assert save_progress(s, [_el("C4", "not built", name="column C4"), _el("S1", "built", ifc_class="IfcSlab")],
                             now=100.0) == []
        assert s.query("SELECT count(*) AS n FROM outbox")[0]["n"] == 0  # the first judgement: no event
        assert save_progress(s, [_el("C4", "built", name="column C4"), _el("S1", "built", ifc_class="IfcSlab")],
                             now=200.0) == []
        (c4,) = [r for r in load_progress(s) if r.global_id == "C4"]
        assert (c4.status, c4.pending_status, c4.pending_count, c4.judged_at) == ("not built", "built", 1, 200.0)
        changes = save_progress(s, [_el("C4", "built", name="column C4", observed=0.81),
                                    _el("S1", "built", ifc_class="IfcSlab")], now=300.0)
        assert [(c["global_id"], c["from"], c["to"]) for c in changes] == [("C4", "not built", "built")]
        (c4,) = [r for r in load_progress(s) if r.global_id == "C4"]
        assert (c4.status, c4.previous_status, c4.changed_at, c4.pending_status, c4.first_judged) == (
            "built", "not built", 300.0, None, 100.0)
        assert c4.observed_fraction == 0.81 and c4.cameras == ("a",)
        events = s.query("SELECT kind, state, severity, message, metrics, camera FROM outbox")
        assert len(events) == 1
        ev = events[0]
        assert (ev["kind"], ev["state"], ev["severity"], ev["camera"]) == (PROGRESS_CHANGED, "raised", "info", None)
        assert ev["message"] == "column C4 (IfcColumn, Level 1): not built -> built"
        m = json.loads(ev["metrics"])
        assert m == {"global_id": "C4", "name": "column C4", "ifc_class": "IfcColumn", "storey": "Level 1",
                     "from": "not built", "to": "built", "observed_fraction": 0.81}  # no reason: none in the event
        assert not s.active_alarms()  # a notice in the history, never a standing alarm
        # Judged the same again: nothing new.
        assert save_progress(s, [_el("C4", "built"), _el("S1", "built", ifc_class="IfcSlab")], now=400.0) == []
        assert s.query("SELECT count(*) AS n FROM outbox")[0]["n"] == 1


def test_notify_false_records_the_change_without_an_event_and_gone_elements_are_deleted(tmp_path):
    with Store.open(tmp_path / "s.db") as s:
        s.set_sinks(["webhook:http://127.0.0.1:9/hook"])
        save_progress(s, [_el("A", "unseen"), _el("B", "built")], now=1.0, confirm=1, notify=False)
        changes = save_progress(s, [_el("A", "built")], now=2.0, confirm=1, notify=False)  # B left the plan
        assert [c["to"] for c in changes] == ["built"]
        assert [r.global_id for r in load_progress(s)] == ["A"]
        assert s.query("SELECT count(*) AS n FROM outbox")[0]["n"] == 0
        assert s.query("SELECT count(*) AS n FROM alarms")[0]["n"] == 0


def test_the_dashboard_queries_count_per_storey_and_class_and_list_todays_changes(tmp_path):
    with Store.open(tmp_path / "s.db") as s:
        plan = [_el("C1", "not built"), _el("C2", "not built"), _el("W1", "unseen", ifc_class="IfcWall"),
                _el("S0", "built", ifc_class="IfcSlab", storey="Level 0")]
        save_progress(s, plan, now=10.0, confirm=1)
        plan[0]["status"] = plan[2]["status"] = "built"
        save_progress(s, plan, now=20.0, confirm=1)
        plan[1]["status"] = "partly built"
        save_progress(s, plan, now=30.0, confirm=1)
    with StoreReader(tmp_path / "s.db") as r:
        assert progress_counts(r) == [
            ("Level 0", "IfcSlab", {"built": 1, "partly built": 0, "not built": 0, "unseen": 0}),
            ("Level 1", "IfcColumn", {"built": 1, "partly built": 1, "not built": 0, "unseen": 0}),
            ("Level 1", "IfcWall", {"built": 1, "partly built": 0, "not built": 0, "unseen": 0})]
        assert status_totals(r) == {"built": 3, "partly built": 1, "not built": 0, "unseen": 0}
        assert [(e.global_id, e.previous_status, e.status) for e in progress_changed_since(r, 15.0)] == [
            ("C2", "not built", "partly built"), ("C1", "not built", "built"), ("W1", "unseen", "built")]
        assert [e.global_id for e in progress_changed_since(r, 25.0)] == ["C2"]
        assert len(progress_changed_since(r, 0.0, limit=1)) == 1
        plan_q = r._read("EXPLAIN QUERY PLAN SELECT * FROM progress_elements WHERE changed_at >= ? "
                         "ORDER BY changed_at DESC, global_id LIMIT ?", (0.0, 10))
        assert any("progress_elements_changed" in str(p) for p in plan_q), plan_q


def test_the_reason_goes_with_the_stored_status_and_into_the_event(tmp_path):
    """Temporary work in an element's place: the reason is stored with the status it explains, kept while a
    differing status is pending, replaced when a change is confirmed, and named in the change's event."""
    with Store.open(tmp_path / "s.db") as s:
        s.set_sinks(["webhook:http://127.0.0.1:9/hook"])
        save_progress(s, [_el("C4", "not built", name="column C4", observed=0.9, reason="enclosed"),
                          _el("S2", "built", ifc_class="IfcSlab")], now=1.0)
        assert {r.global_id: r.reason for r in load_progress(s)} == {"C4": "enclosed", "S2": None}
        # Pending built (1 of 2): the stored not built keeps its reason.
        save_progress(s, [_el("C4", "built", name="column C4"), _el("S2", "built", ifc_class="IfcSlab")], now=2.0)
        (c4,) = [r for r in load_progress(s) if r.global_id == "C4"]
        assert (c4.status, c4.pending_status, c4.reason) == ("not built", "built", "enclosed")
        # Back at not built, now without a reason (the formwork came off, nothing there yet): the reason goes.
        save_progress(s, [_el("C4", "not built", name="column C4", observed=0.0),
                          _el("S2", "built", ifc_class="IfcSlab")], now=3.0)
        assert [r.reason for r in load_progress(s) if r.global_id == "C4"] == [None]
        # A confirmed change to not built with a reason: stored, and said by the event.
        for t in (4.0, 5.0):
            changes = save_progress(s, [_el("C4", "not built", name="column C4"),
                                        _el("S2", "not built", ifc_class="IfcSlab", name="slab 2", observed=0.74,
                                            reason="low top")], now=t)
        assert [(c["global_id"], c["to"], c["reason"]) for c in changes] == [("S2", "not built", "low top")]
        assert [r.reason for r in load_progress(s) if r.global_id == "S2"] == ["low top"]
        (ev,) = s.query("SELECT message, metrics FROM outbox")
        assert ev["message"] == "slab 2 (IfcSlab, Level 1): built -> not built (low top)"
        assert json.loads(ev["metrics"])["reason"] == "low top"
        # An element judged without the key at all (an older caller): no reason.
        save_progress(s, [{k: v for k, v in _el("C4", "not built").items() if k != "reason"},
                          _el("S2", "not built", ifc_class="IfcSlab", reason="low top")], now=6.0)
        assert {r.global_id: r.reason for r in load_progress(s)} == {"C4": None, "S2": "low top"}
    with StoreReader(tmp_path / "s.db") as r:
        assert reason_counts(r) == [("Level 1", "IfcSlab", {"hollow": 0, "enclosed": 0, "low top": 1})]
        assert reason_totals(r) == {"hollow": 0, "enclosed": 0, "low top": 1}


def test_a_failed_write_leaves_the_previous_state_whole(tmp_path):
    db = tmp_path / "s.db"
    with Store.open(db, busy_timeout_ms=100) as s:
        s.set_sinks(["webhook:http://127.0.0.1:9/hook"])
        save_progress(s, [_el("C4", "not built")], now=1.0)
        save_progress(s, [_el("C4", "built")], now=2.0)  # pending 1 of 2
        before = load_progress(s)
        other = sqlite3.connect(db)
        other.execute("BEGIN IMMEDIATE")  # another writer holds the lock: the save cannot start
        try:
            with pytest.raises(StoreError, match="saving the plan's progress"):
                save_progress(s, [_el("C4", "built")], now=3.0)
        finally:
            other.rollback()
            other.close()
        assert load_progress(s) == before
        assert s.query("SELECT count(*) AS n FROM outbox")[0]["n"] == 0
        # A write that fails inside the transaction (an element the CHECK refuses) rolls back whole too.
        with pytest.raises(StoreError):
            save_progress(s, [_el("C4", "built"), _el("X", "demolished")], now=3.0)
        assert load_progress(s) == before
        assert s.query("SELECT count(*) AS n FROM outbox")[0]["n"] == 0
        assert [c["to"] for c in save_progress(s, [_el("C4", "built")], now=4.0)] == ["built"]  # and then it works


def test_status_json_and_metrics_count_the_plan_by_status(tmp_path):
    from edgeagent.config import parse_config
    from edgeagent.http.metrics import AgentCollector
    from edgeagent.store.reader import read_snapshot
    from edgeagent.tui.report import status_text

    db = tmp_path / "s.db"
    cfg = parse_config(f'[storage]\ndatabase = "{db}"\n')
    with Store.open(db):
        pass
    assert read_snapshot(cfg).progress is None and read_snapshot(cfg).as_dict()["progress"] is None
    assert read_snapshot(cfg).as_dict()["progress_reasons"] is None
    assert not [m for m in AgentCollector(cfg).collect() if m.name == "edgeagent_progress_elements"]
    with Store.open(db) as s:
        save_progress(s, [_el("C1", "built"), _el("C2", "not built"), _el("C3", "not built")], now=1.0)
    snap = read_snapshot(cfg)
    assert snap.as_dict()["progress"] == {"built": 1, "partly built": 0, "not built": 2, "unseen": 0}
    assert snap.as_dict()["progress_reasons"] == {"hollow": 0, "enclosed": 0, "low top": 0}
    assert "plan: 3 elements as last judged: 1 built, 0 partly built, 2 not built, 0 unseen" in status_text(snap)
    with Store.open(db) as s:  # C3 not built with the column formwork in its place
        save_progress(s, [_el("C1", "built"), _el("C2", "not built"), _el("C3", "not built", reason="enclosed")],
                      now=2.0)
    snap = read_snapshot(cfg)
    assert snap.as_dict()["progress_reasons"] == {"hollow": 0, "enclosed": 1, "low top": 0}
    assert "2 not built (1 enclosed), 0 unseen" in status_text(snap)
    (fam,) = [m for m in AgentCollector(cfg).collect() if m.name == "edgeagent_progress_elements"]
    assert {s.labels["status"]: s.value for s in fam.samples} == {"built": 1.0, "partly built": 0.0, "not built": 2.0,
                                                                  "unseen": 0.0}
