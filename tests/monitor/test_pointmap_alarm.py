"""pointmap_unavailable: raised once the pointmap server has been away for unavailable_alarm_s, cleared when
it answers, resumed from the store's active alarms (pure: no database, no server)."""

from __future__ import annotations

from edgeagent.config import AlarmsConfig
from edgeagent.monitor import AlarmMonitor


def test_raised_after_the_configured_time_and_cleared_when_it_answers():
    m = AlarmMonitor(AlarmsConfig(), [])
    assert m.observe_pointmap(None, 100.0, 60.0) == []
    assert m.observe_pointmap(100.0, 150.0, 60.0, "refused") == []  # away 50 s < 60 s
    [ev] = m.observe_pointmap(100.0, 161.0, 60.0, "grpc://h:8001/m: refused")
    assert (ev.action, ev.kind, ev.camera, ev.severity) == ("raise", "pointmap_unavailable", None, "warning")
    assert "away for 61 s" in ev.message and "refused" in ev.message
    assert m.observe_pointmap(100.0, 200.0, 60.0) == []  # raised once
    assert (None, "pointmap_unavailable") in m.active()
    [ev] = m.observe_pointmap(None, 210.0, 60.0)
    assert ev.action == "clear" and (None, "pointmap_unavailable") not in m.active()
    assert m.observe_pointmap(None, 220.0, 60.0) == []


def test_resumed_from_the_store_and_cleared_by_an_answer():
    m = AlarmMonitor(AlarmsConfig(), [], active=[(None, "pointmap_unavailable")], now=5.0)
    assert (None, "pointmap_unavailable") in m.active() and m.raised_time(None, "pointmap_unavailable") == 5.0
    [ev] = m.observe_pointmap(None, 10.0, 60.0)
    assert ev.action == "clear"


def test_password_in_the_error_is_masked():
    m = AlarmMonitor(AlarmsConfig(), [])
    [ev] = m.observe_pointmap(0.0, 1.0, 0.0, "http://u:hunter2@h:8000/m: refused")
    assert "hunter2" not in ev.message
