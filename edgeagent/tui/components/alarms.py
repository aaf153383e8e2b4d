"""The alarm list (newest first, or the history of cleared alarms with their durations) and the
details of one alarm (the camera's figures when it was raised and cleared); the row key is the id."""

from __future__ import annotations

import time
from typing import Any

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Vertical
from textual.screen import ModalScreen
from textual.widgets import DataTable, Static

from edgeagent.redact import redact
from edgeagent.store.records import Alarm
from edgeagent.tui.components.fit import fit_columns
from edgeagent.tui.format import age, clock_utc, dash, duration

COLUMNS = (("raised", "Raised (UTC)"), ("age", "Age"), ("severity", "Severity"), ("camera", "Camera"),
           ("kind", "Kind"), ("state", "State"), ("duration", "Duration"), ("message", "Message"))


def alarm_state(a: Alarm) -> str:
    state = "active" if a.active else "cleared"
    return state + (", ack" if a.acknowledged is not None else "")


def alarm_duration(a: Alarm, now: float) -> str:
    """How long it lasted (cleared) or has lasted so far (active, ``… so far``)."""
    if a.cleared is not None:
        return duration(a.cleared - a.raised)
    return f"{duration(now - a.raised)} so far"


class AlarmTable(DataTable):
    """Alarms. Active, unacknowledged alarms are coloured by severity; the others are dimmed."""

    COMPONENT_CLASSES = DataTable.COMPONENT_CLASSES | {
        "alarm-table--critical",
        "alarm-table--warning",
        "alarm-table--info",
        "alarm-table--inactive",
    }

    def __init__(self, **kwargs):
        super().__init__(cursor_type="row", **kwargs)
        self._rows: tuple[Alarm, ...] = ()
        self._now = 0.0

    def on_mount(self) -> None:
        for key, label in COLUMNS:
            self.add_column(label, key=key)

    @property
    def alarms(self) -> tuple[Alarm, ...]:
        return self._rows

    def highlighted_alarm(self) -> Alarm | None:
        if not self._rows or not 0 <= self.cursor_row < len(self._rows):
            return None
        return self._rows[self.cursor_row]

    def show(self, alarms: tuple[Alarm, ...], now: float) -> None:
        if alarms == self._rows and now == self._now:
            return
        self._now = now
        keep = self.highlighted_alarm()
        self.clear()
        added = []
        for a in alarms:
            cls = a.severity if (a.active and a.acknowledged is None) else "inactive"
            style = self.get_component_rich_style(f"alarm-table--{cls}", partial=True)
            values = (time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(a.raised)), age(now - a.raised), a.severity,
                      a.camera or "(agent)", a.kind, alarm_state(a), alarm_duration(a, now), redact(a.message))
            self.add_row(*(Text(v, style=style) for v in values), key=str(a.id))
            added.append(values)
        fit_columns(self, [k for k, _ in COLUMNS], added)
        self._rows = alarms
        if keep is not None:
            ids = [a.id for a in alarms]
            if keep.id in ids:
                self.move_cursor(row=ids.index(keep.id))


def _metric_lines(m: dict[str, Any]) -> list[str]:
    if not m or set(m) <= {"time"}:
        return ["  no figures recorded"]
    src = {"outbox": "from the alarm's notification event", "registrations": "from the camera's registration then"}
    out = [f"  ({src.get(m.get('source', ''), 'recorded')})"]
    names = (("registration_status", "registration", "{}"), ("inlier_rmse_m", "inlier RMSE", "{:.3f} m"),
             ("inliers", "inliers", "{}"), ("inlier_ratio", "inlier ratio", "{:.0%}"), ("scale", "scale", "{:.4f}"),
             ("drift_m", "drift", "{:.2f} m"), ("drift_deg", "drift", "{:.1f}°"), ("stream", "stream", "{}"),
             ("frame_age_s", "frame age", "{:.1f} s"), ("registration_age_s", "registration age", "{:.1f} s"))
    for key, label, fmt in names:
        v = m.get(key)
        out.append(f"  {label}: {dash if v is None else fmt.format(v)}")
    return out


def alarm_detail_text(a: Alarm, metrics: dict[str, dict[str, Any]], now: float) -> str:
    """The details of one alarm as lines of text: what, when, how long, and the figures at raise and clear."""
    lines = [f"alarm {a.id}: {a.kind} ({a.severity}) on {a.camera or 'the agent'}",
             redact(a.message),
             f"raised  {clock_utc(a.raised)} ({age(now - a.raised)} ago)",
             f"cleared {clock_utc(a.cleared)} ({age(now - a.cleared)} ago) after {duration(a.cleared - a.raised)}"
             if a.cleared is not None else f"active for {duration(now - a.raised)}",
             f"acknowledged {clock_utc(a.acknowledged)}" if a.acknowledged is not None else "not acknowledged",
             "", "when raised:", *_metric_lines(metrics.get("raised", {}))]
    if a.cleared is not None:
        lines += ["", "when cleared:", *_metric_lines(metrics.get("cleared", {}))]
    return "\n".join(lines)


class AlarmDetailScreen(ModalScreen[None]):
    """One alarm's details over the dashboard; ``escape``, ``enter`` or ``q`` closes it."""

    BINDINGS = [Binding("escape,enter,q", "dismiss", "Close")]

    def __init__(self, text: str, **kwargs):
        super().__init__(**kwargs)
        self.text = text

    def compose(self) -> ComposeResult:
        with Vertical(id="alarm-detail"):
            yield Static(self.text, id="alarm-detail-text")
            yield Static("escape: close", id="alarm-detail-help")

    async def action_dismiss(self, result: None = None) -> None:
        self.dismiss(result)
