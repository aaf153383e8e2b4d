"""The camera table: one row per camera, coloured by health, stale fields styled as stale."""

from __future__ import annotations

from rich.text import Text
from textual.widgets import DataTable

from edgeagent.tui.components.fit import fit_columns
from edgeagent.tui.format import CAMERA_COLUMNS as COLUMNS
from edgeagent.tui.format import REGISTRATION_KEYS, STREAM_KEYS, CameraView
from edgeagent.tui.format import camera_cells as cells

_LEFT = {"name", "mount", "state", "status", "method"}


class CameraTable(DataTable):
    """Cameras; the row key is the camera name. Colours come from ``dashboard.tcss``: the row's health,
    except the stream fields and the last registration's fields, which take the ``stale``/``unknown``
    style of their own freshness (a stopped agent's last ``live`` must not look live)."""

    COMPONENT_CLASSES = DataTable.COMPONENT_CLASSES | {
        "camera-table--ok",
        "camera-table--warning",
        "camera-table--critical",
        "camera-table--unknown",
        "camera-table--stale",
    }

    def __init__(self, **kwargs):
        super().__init__(cursor_type="row", zebra_stripes=False, **kwargs)
        self._keys: tuple[str, ...] = ()
        self.views: tuple[CameraView, ...] = ()

    def on_mount(self) -> None:
        for key, label in COLUMNS:
            self.add_column(label, key=key)

    def cell_style(self, v: CameraView, key: str) -> str:
        """The style class (``ok``, ``warning``, ``critical``, ``unknown``, ``stale``) of one cell."""
        if key in STREAM_KEYS and v.stream != "fresh":
            return v.stream
        if key in REGISTRATION_KEYS and v.registration != "fresh":
            return v.registration
        return v.health

    def _styled(self, v: CameraView, styles: dict[str, object]) -> list[Text]:
        out = []
        for (key, _), value in zip(COLUMNS, cells(v.row, v), strict=True):
            cls = self.cell_style(v, key)
            if cls not in styles:
                styles[cls] = self.get_component_rich_style(f"camera-table--{cls}", partial=True)
            out.append(Text(value, style=styles[cls], justify="left" if key in _LEFT else "right"))  # type: ignore[arg-type]
        return out

    def show(self, views: tuple[CameraView, ...], selected: str | None) -> None:
        """Update the rows in place when the cameras are the same ones (the cursor stays put)."""
        self.views = views
        keys = tuple(v.name for v in views)
        styles: dict[str, object] = {}
        rows = [self._styled(v, styles) for v in views]
        if keys == self._keys:
            for v, row in zip(views, rows, strict=True):
                for (col, _), value in zip(COLUMNS, row, strict=True):
                    self.update_cell(v.name, col, value)
            fit_columns(self, [k for k, _ in COLUMNS], rows)
            return
        self.clear()
        for v, row in zip(views, rows, strict=True):
            self.add_row(*row, key=v.name)
        fit_columns(self, [k for k, _ in COLUMNS], rows)
        self._keys = keys
        if selected in keys:
            self.move_cursor(row=keys.index(selected))
