"""Retention: the pure decisions (no database), then applied to a real file."""

from __future__ import annotations

import pytest

from edgeagent.store.retention import clouds_to_delete, cutoff_time, plan_retention
from tests.fixtures.store import FILLED_NOW

DAY = 86_400.0


def test_clouds_to_delete_keeps_newest_per_camera():
    clouds = [(1, "a", 10.0), (2, "a", 20.0), (3, "a", 30.0), (4, "b", 5.0), (5, "b", 6.0)]
    assert clouds_to_delete(clouds, 2) == [1]
    assert clouds_to_delete(clouds, 1) == [1, 2, 4]
    assert clouds_to_delete(clouds, 3) == []
    assert clouds_to_delete(clouds, 0) == [1, 2, 3, 4, 5]


def test_equal_times_break_by_id():
    assert clouds_to_delete([(7, "a", 1.0), (8, "a", 1.0), (9, "a", 1.0)], 1) == [7, 8]


def test_cutoff_time():
    assert cutoff_time(10 * DAY, 3) == 7 * DAY
    with pytest.raises(ValueError):
        cutoff_time(0.0, 0)


def test_plan_keeps_rows_of_kept_clouds():
    now = 100 * DAY
    clouds = [(1, "a", 10 * DAY), (2, "a", 50 * DAY), (3, "a", 99 * DAY)]
    regs = [(1, 10 * DAY), (2, 50 * DAY), (4, 20 * DAY), (5, 95 * DAY)]
    alarms = [(1, 10 * DAY), (2, 99 * DAY)]
    plan = plan_retention(clouds, regs, alarms, keep_clouds=2, keep_days=30, now=now)
    assert plan.cloud_ids == (1,)
    # 1 (its cloud goes) and 4 are old; 2 is old but its cloud is among the newest two.
    assert plan.registration_ids == (1, 4)
    assert plan.alarm_ids == (1,)


def test_apply_retention_on_the_fixture(filled_store):
    before = filled_store.counts()
    report = filled_store.apply_retention(keep_clouds=5, keep_days=1, now=FILLED_NOW)
    assert len(report.cloud_ids) == before["clouds"] - 15
    assert report.registration_ids == ()  # everything is newer than a day
    after = filled_store.counts()
    assert after["clouds"] == 15 and after["registrations"] == before["registrations"]
    for cam in ("crane-north", "gate", "ptz-east"):
        kept = [c.registration_id for c in filled_store.clouds(cam)]
        newest_ok = [r.id for r in filled_store.recent_registrations(cam, 100) if r.ok][:5]
        assert sorted(kept) == sorted(newest_ok)
    # A day later the metrics go too, except the rows whose cloud is kept; cleared alarms go.
    report = filled_store.apply_retention(keep_clouds=5, keep_days=1, now=FILLED_NOW + 2 * DAY)
    assert filled_store.counts()["registrations"] == 15
    assert len(report.alarm_ids) == 3 and len(filled_store.active_alarms()) == 2
    assert filled_store.query("SELECT count(*) AS n FROM clouds c LEFT JOIN registrations r ON r.id = c.registration_id WHERE r.id IS NULL")[0]["n"] == 0
    assert filled_store.integrity_check() == ["ok"]
