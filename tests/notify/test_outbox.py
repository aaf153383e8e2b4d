"""The outbox in the store: written in the alarm's transaction, bounded, with per-sink cursors."""

from __future__ import annotations

import sqlite3

import pytest

from edgeagent.errors import StoreError
from edgeagent.store.db import Store


class _Cam:
    name, url, mount, enabled = "cam", "rtsp://u:Secr3t@10.0.0.1/live", "fixed", True


@pytest.fixture
def store(tmp_path):
    s = Store.open(tmp_path / "e.db")
    s.upsert_camera(_Cam())
    yield s
    s.close()


def test_raise_clear_acknowledge_each_queue_one_event(store):
    store.set_sinks(["webhook:http://127.0.0.1/x"])
    aid = store.raise_alarm("stream_down", "cam: no frame at rtsp://u:Secr3t@10.0.0.1/live", camera="cam", severity="critical", time=10.0)
    assert store.raise_alarm("stream_down", "still down", camera="cam", severity="critical", time=11.0) == aid  # no new event
    assert store.acknowledge_alarm(aid, time=12.0)
    assert store.acknowledge_alarm(aid, time=13.0)  # already acknowledged: no second event
    store.clear_alarm("stream_down", camera="cam", time=14.0)
    events = store.outbox_pending("webhook:http://127.0.0.1/x")
    assert [(e.state, e.time, e.alarm_id) for e in events] == [("raised", 10.0, aid), ("acknowledged", 12.0, aid), ("cleared", 14.0, aid)]
    assert len({e.event_id for e in events}) == 3
    assert "Secr3t" not in events[0].message and events[0].severity == "critical"


def test_the_event_rolls_back_with_its_alarm(store, tmp_path):
    store.set_sinks(["s"])
    # A full file fails the alarm's transaction: neither the alarm nor its event stays.
    store.set_max_page_count(store.query("PRAGMA page_count")[0]["page_count"])
    with pytest.raises(StoreError):
        for i in range(200):
            store.raise_alarm(f"kind{i}", "x" * 2000, camera="cam", time=float(i))
    con = sqlite3.connect(tmp_path / "e.db")
    alarms = {r[0] for r in con.execute("SELECT id FROM alarms")}
    queued = {r[0] for r in con.execute("SELECT alarm_id FROM outbox")}
    con.close()
    assert alarms and alarms == queued


def test_cursor_per_sink_and_pruning(store):
    store.set_sinks(["a", "b"])
    for i in range(3):
        store.raise_alarm(f"k{i}", "m", camera="cam", time=float(i))
    first = store.outbox_pending("a")
    store.outbox_mark("a", first[-1].seq)
    assert store.outbox_pending("a") == [] and len(store.outbox_pending("b")) == 3
    sinks = store.outbox_sinks()
    assert (sinks["a"].pending, sinks["a"].delivered, sinks["b"].pending) == (0, 1, 3)
    store.outbox_mark("b", first[1].seq, delivered=2)
    assert store.query("SELECT count(*) AS n FROM outbox")[0]["n"] == 1  # what both had is gone
    # A sink added later starts from now; one removed from the config loses its cursor.
    store.set_sinks(["b", "c"])
    assert set(store.outbox_sinks()) == {"b", "c"} and store.outbox_pending("c") == []


def test_the_outbox_is_bounded_and_counts_what_it_dropped(store):
    store.outbox_max = 5
    store.set_sinks(["slow", "fast"])
    for i in range(8):
        store.raise_alarm(f"k{i}", "m", camera="cam", time=float(i))
        if i == 3:  # before the bound is reached
            store.outbox_mark("fast", store.outbox_pending("fast")[-1].seq, delivered=4)
    pending = store.outbox_pending("slow")
    assert [e.kind for e in pending] == ["k3", "k4", "k5", "k6", "k7"]
    sinks = store.outbox_sinks()
    assert sinks["slow"].dropped == 3 and sinks["fast"].dropped == 0
    assert [e.kind for e in store.outbox_pending("fast")] == ["k4", "k5", "k6", "k7"]


def test_nothing_is_queued_without_a_sink(store):
    store.raise_alarm("stream_down", "m", camera="cam", severity="critical")
    assert store.query("SELECT count(*) AS n FROM outbox")[0]["n"] == 0
    store.set_sinks(["s"])
    store.clear_alarm("stream_down", camera="cam")
    assert [e.state for e in store.outbox_pending("s")] == ["cleared"]
