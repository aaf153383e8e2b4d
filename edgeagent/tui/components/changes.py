"""The Changes pane: the live site model's change regions as the daemon last stored them, newest first
(``site_changes``, :func:`edgeagent.store.sitemodel.load_change_regions`); the row key is the region id."""

from __future__ import annotations

from rich.text import Text
from textual.widgets import DataTable

from edgeagent.store.records import SiteChangeRow
from edgeagent.tui.components.fit import fit_columns
from edgeagent.tui.format import age, clock_utc

COLUMNS = (("detected", "Found (UTC)"), ("age", "Age"), ("kind", "Kind"), ("volume", "Volume m³"),
           ("bbox", "Box x / y / z (m)"), ("cameras", "Cameras"), ("first_seen", "First seen (UTC)"))


def _span(lo: float, hi: float) -> str:
    return f"{lo:.1f}..{hi:.1f}"


def change_cells(r: SiteChangeRow, now: float) -> tuple[str, ...]:
    """The row's cells: when the daemon found it, its age, kind, volume, bounding box, cameras, first seen."""
    box = " / ".join(_span(lo, hi) for lo, hi in zip(r.bbox_min, r.bbox_max, strict=True))
    return (clock_utc(r.detected), age(now - r.detected), r.kind, f"{r.volume_m3:.2f}", box,
            ", ".join(r.cameras) or "-", clock_utc(r.first_seen))


class ChangesTable(DataTable):
    """Change regions; added rows in the ``added`` style, removed ones in the ``removed`` style."""

    COMPONENT_CLASSES = DataTable.COMPONENT_CLASSES | {"changes-table--added", "changes-table--removed"}

    def __init__(self, **kwargs):
        super().__init__(cursor_type="row", **kwargs)
        self._rows: tuple[SiteChangeRow, ...] = ()
        self._now = 0.0

    def on_mount(self) -> None:
        for key, label in COLUMNS:
            self.add_column(label, key=key)

    @property
    def regions(self) -> tuple[SiteChangeRow, ...]:
        return self._rows

    def show(self, regions: tuple[SiteChangeRow, ...], now: float) -> None:
        if regions == self._rows and now == self._now:
            return
        self._now = now
        self.clear()
        added = []
        for r in regions:
            style = self.get_component_rich_style(f"changes-table--{r.kind}", partial=True)
            added.append(change_cells(r, now))
            self.add_row(*(Text(v, style=style) for v in added[-1]), key=str(r.id))
        fit_columns(self, [k for k, _ in COLUMNS], added)
        self._rows = regions
