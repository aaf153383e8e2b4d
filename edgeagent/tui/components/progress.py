"""The Progress pane: the as-planned IFC's elements as the daemon last judged them (``progress_elements``,
:mod:`edgeagent.store.progress`): counts per storey and class (rows storey x class, columns built / partly /
not built / of those, with temporary work in their place / unseen), and beside them the elements whose status
changed today, newest first, with the reason of a not-built status whose surface something else occupies
(``hollow``, ``enclosed``, ``low top``: docs/progress.md, "Temporary work"). "Today" is the local day of the
dashboard's host: from its local midnight (:func:`local_day_start`) to now."""

from __future__ import annotations

import time
from dataclasses import dataclass

from rich.text import Text
from textual.app import ComposeResult
from textual.containers import Horizontal
from textual.widgets import DataTable

from edgeagent.store.records import ProgressElementRow
from edgeagent.tui.components.fit import fit_columns
from edgeagent.tui.format import dash

__all__ = ["ProgressData", "ProgressPane", "ProgressCountsTable", "ProgressChangesTable", "local_day_start",
           "count_cells", "change_cells", "COUNT_COLUMNS", "CHANGE_COLUMNS"]

#: The statuses counted, in column order (as :data:`edgeagent.store.progress.PROGRESS_STATUSES`).
STATUSES = ("built", "partly built", "not built", "unseen")
COUNT_COLUMNS = (("storey", "Storey"), ("class", "Class"), ("built", "Built"), ("partly", "Partly"),
                 ("not_built", "Not built"), ("temporary", "Temp. work"), ("unseen", "Unseen"), ("total", "Total"))
CHANGE_COLUMNS = (("changed", "Changed (local)"), ("element", "Element"), ("class", "Class"), ("storey", "Storey"),
                  ("from", "From"), ("to", "To"), ("reason", "Reason"), ("observed", "Observed"))


@dataclass(frozen=True)
class ProgressData:
    """What one poll read: the counts per storey and class, and the elements changed since ``since``."""

    counts: tuple[tuple[str, str, dict[str, int]], ...]
    changed: tuple[ProgressElementRow, ...]
    #: The local midnight the changes are read from (UNIX s).
    since: float
    #: ``(storey, class, {reason: n})`` of the elements stored with a reason (:func:`edgeagent.store.progress.reason_counts`).
    reasons: tuple[tuple[str, str, dict[str, int]], ...] = ()

    @property
    def elements(self) -> int:
        return sum(sum(c.values()) for _, _, c in self.counts)


def local_day_start(now: float) -> float:
    """The UNIX time of the local midnight that began the day ``now`` lies in (the host's time zone)."""
    t = time.localtime(now)
    return time.mktime((t.tm_year, t.tm_mon, t.tm_mday, 0, 0, 0, 0, 0, -1))


def count_cells(storey: str, ifc_class: str, counts: dict[str, int], temporary: int = 0) -> tuple[str, ...]:
    """A counts row: storey (``-`` for none), class, one count per status (after ``not built``, how many of
    those have temporary work in their place: ``temporary``), the total."""
    per = [str(counts.get(s, 0)) for s in STATUSES]
    return (storey or dash, ifc_class, *per[:3], str(temporary), *per[3:], str(sum(counts.values())))


def change_cells(r: ProgressElementRow) -> tuple[str, ...]:
    """A change row: when (local clock time), the element (its name, else its GlobalId), class, storey, the
    status before and after, the reason (a dash for none), the observed fraction of the last judgement."""
    when = dash if r.changed_at is None else time.strftime("%H:%M:%S", time.localtime(r.changed_at))
    obs = dash if r.observed_fraction is None else f"{r.observed_fraction:.2f}"
    return (when, r.name or r.global_id, r.ifc_class, r.storey or dash, r.previous_status or dash, r.status,
            r.reason or dash, obs)


class ProgressCountsTable(DataTable):
    """Elements per storey and class by status; the row key is ``storey/class``."""

    def __init__(self, **kwargs):
        super().__init__(cursor_type="row", **kwargs)
        self._rows: tuple = ()
        self._pending: tuple | None = None

    def on_mount(self) -> None:
        for key, label in COUNT_COLUMNS:
            self.add_column(label, key=key)
        if self._pending is not None:
            self.show(*self._pending)

    def show(self, counts: tuple[tuple[str, str, dict[str, int]], ...],
             reasons: tuple[tuple[str, str, dict[str, int]], ...] = ()) -> None:
        """``counts`` per storey and class; ``reasons``: the elements with temporary work in their place, likewise."""
        if not self.columns:  # shown before it was mounted (a pane mounted by a poll): once it is
            self._pending = (counts, reasons)
            return
        if (counts, reasons) == self._rows:
            return
        self.clear()
        temporary = {(s, k): sum(c.values()) for s, k, c in reasons}
        added = []
        for storey, ifc_class, c in counts:
            added.append(count_cells(storey, ifc_class, c, temporary.get((storey, ifc_class), 0)))
            self.add_row(*added[-1], key=f"{storey}/{ifc_class}")
        fit_columns(self, [k for k, _ in COUNT_COLUMNS], added)
        self._rows = (counts, reasons)


class ProgressChangesTable(DataTable):
    """The elements whose status changed today, newest first; the row key is the GlobalId. The new status is
    styled by what it is (built, partly built, not built, unseen)."""

    COMPONENT_CLASSES = DataTable.COMPONENT_CLASSES | {"progress-table--built", "progress-table--partly",
                                                       "progress-table--not-built", "progress-table--unseen"}

    def __init__(self, **kwargs):
        super().__init__(cursor_type="row", **kwargs)
        self._rows: tuple[ProgressElementRow, ...] = ()
        self._pending: tuple[ProgressElementRow, ...] | None = None

    def on_mount(self) -> None:
        for key, label in CHANGE_COLUMNS:
            self.add_column(label, key=key)
        if self._pending is not None:
            self.show(self._pending)

    @property
    def changed(self) -> tuple[ProgressElementRow, ...]:
        return self._rows

    def show(self, changed: tuple[ProgressElementRow, ...]) -> None:
        if not self.columns:
            self._pending = changed
            return
        if changed == self._rows:
            return
        self.clear()
        added = []
        for r in changed:
            cls = {"built": "built", "partly built": "partly", "not built": "not-built"}.get(r.status, "unseen")
            style = self.get_component_rich_style(f"progress-table--{cls}", partial=True)
            added.append(change_cells(r))
            cells = [Text(v) for v in added[-1]]
            cells[5] = Text(added[-1][5], style=style)
            self.add_row(*cells, key=r.global_id)
        fit_columns(self, [k for k, _ in CHANGE_COLUMNS], added)
        self._rows = changed


class ProgressPane(Horizontal):
    """The two tables side by side: counts on the left, today's changes on the right."""

    def __init__(self, data: ProgressData | None = None, **kwargs):
        super().__init__(**kwargs)
        self._pending: ProgressData | None = data

    def compose(self) -> ComposeResult:
        yield ProgressCountsTable(id="progress-counts")
        yield ProgressChangesTable(id="progress-changes")

    def on_mount(self) -> None:
        if self._pending is not None:
            self.show(self._pending)

    def show(self, data: ProgressData) -> None:
        counts, changes = self.query(ProgressCountsTable), self.query(ProgressChangesTable)
        if not counts or not changes:  # not composed yet: on_mount shows it
            self._pending = data
            return
        counts.first().show(data.counts, data.reasons)
        changes.first().show(data.changed)
