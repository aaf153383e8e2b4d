"""Monitor events written through a real Store, and re-aligned after the store was unwritable."""

from __future__ import annotations

from edgeagent.config import AlarmsConfig
from edgeagent.monitor import AlarmMonitor, reconcile, write_events
from edgeagent.registration.result import RegistrationResult
from tests.fixtures.store import FILLED_CAMERAS, FILLED_NOW

CFG = AlarmsConfig(raise_after=2, clear_after=2)


def test_events_reach_the_store(filled_store):
    mon = AlarmMonitor.from_store(CFG, FILLED_CAMERAS, filled_store, now=FILLED_NOW)
    assert ("ptz-east", "stream_down") in mon.active()  # resumed from the fixture's active alarm
    assert mon.baseline("gate") is not None  # and from its stored baseline
    bad = RegistrationResult(status="failed", method="pnp", reason="no matches")
    for t in (1.0, 2.0):
        write_events(filled_store, mon.observe_registration("gate", bad, FILLED_NOW + t))
    active = {(a.camera, a.kind): a for a in filled_store.active_alarms()}
    assert ("gate", "registration_failing") in active
    assert active[("gate", "registration_failing")].raised == FILLED_NOW + 2.0


def test_reconcile_after_an_outage(filled_store):
    mon = AlarmMonitor.from_store(CFG, FILLED_CAMERAS, filled_store, now=FILLED_NOW)
    # The store was down: these events were never written.
    mon.observe_store(False, FILLED_NOW + 1, "database or disk is full")
    mon.observe_store(False, FILLED_NOW + 2, "database or disk is full")
    mon.reset_baseline("crane-north")  # the stored pose_drift alarm is no longer held
    raised, cleared = reconcile(filled_store, mon, now=FILLED_NOW + 10)
    assert (raised, cleared) == (1, 1)
    active = {(a.camera, a.kind): a for a in filled_store.active_alarms()}
    assert set(active) == {("ptz-east", "stream_down"), (None, "store_failing")}
    assert active[(None, "store_failing")].raised == FILLED_NOW + 2 and "disk is full" in active[(None, "store_failing")].message
    assert reconcile(filled_store, mon, now=FILLED_NOW + 11) == (0, 0)
