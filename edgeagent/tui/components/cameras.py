"""The camera table: one row per camera, coloured by health."""

from __future__ import annotations

from rich.text import Text
from textual.widgets import DataTable

from edgeagent.store.records import CameraRow
from edgeagent.tui.format import CAMERA_COLUMNS as COLUMNS
from edgeagent.tui.format import camera_cells as cells


class CameraTable(DataTable):
    """Cameras; the row key is the camera name. Health colours come from ``dashboard.tcss``."""

    COMPONENT_CLASSES = DataTable.COMPONENT_CLASSES | {
        "camera-table--ok",
        "camera-table--warning",
        "camera-table--critical",
        "camera-table--unknown",
    }

    def __init__(self, **kwargs):
        super().__init__(cursor_type="row", zebra_stripes=False, **kwargs)
        self._keys: tuple[str, ...] = ()

    def on_mount(self) -> None:
        for key, label in COLUMNS:
            self.add_column(label, key=key)

    def _styled(self, c: CameraRow) -> list[Text]:
        style = self.get_component_rich_style(f"camera-table--{c.health}", partial=True)
        return [Text(v, style=style, justify="left" if i < 3 or i in (6, 7) else "right")
                for i, v in enumerate(cells(c))]

    def show(self, cameras: tuple[CameraRow, ...], selected: str | None) -> None:
        """Update the rows in place when the cameras are the same ones (the cursor stays put)."""
        keys = tuple(c.name for c in cameras)
        if keys == self._keys:
            for c in cameras:
                for (col, _), value in zip(COLUMNS, self._styled(c), strict=True):
                    self.update_cell(c.name, col, value)
            return
        self.clear()
        for c in cameras:
            self.add_row(*self._styled(c), key=c.name)
        self._keys = keys
        if selected in keys:
            self.move_cursor(row=keys.index(selected))
