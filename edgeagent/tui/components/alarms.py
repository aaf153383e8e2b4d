"""The alarm list, newest first; the row key is the alarm id."""

from __future__ import annotations

import time

from rich.text import Text
from textual.widgets import DataTable

from edgeagent.redact import redact
from edgeagent.store.records import Alarm
from edgeagent.tui.format import age

COLUMNS = (("raised", "Raised (UTC)"), ("age", "Age"), ("severity", "Severity"), ("camera", "Camera"),
           ("kind", "Kind"), ("state", "State"), ("message", "Message"))


def alarm_state(a: Alarm) -> str:
    state = "active" if a.active else "cleared"
    return state + (", ack" if a.acknowledged is not None else "")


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
        if alarms == self._rows:
            return
        keep = self.highlighted_alarm()
        self.clear()
        for a in alarms:
            cls = a.severity if (a.active and a.acknowledged is None) else "inactive"
            style = self.get_component_rich_style(f"alarm-table--{cls}", partial=True)
            values = (time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(a.raised)), age(now - a.raised), a.severity,
                      a.camera or "(agent)", a.kind, alarm_state(a), redact(a.message))
            self.add_row(*(Text(v, style=style) for v in values), key=str(a.id))
        self._rows = alarms
        if keep is not None:
            ids = [a.id for a in alarms]
            if keep.id in ids:
                self.move_cursor(row=ids.index(keep.id))
