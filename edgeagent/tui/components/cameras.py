"""The camera table: one row per camera, coloured by health."""

from __future__ import annotations

from rich.text import Text
from textual.widgets import DataTable

from edgeagent.store.read import CameraRow
from edgeagent.tui.format import age, dash, degrees, num

#: (key, label) of each column, in order.
COLUMNS = (
    ("name", "Camera"),
    ("mount", "Mount"),
    ("state", "Stream"),
    ("fps", "FPS"),
    ("frame", "Last frame"),
    ("reg_age", "Last reg."),
    ("status", "Status"),
    ("method", "Method"),
    ("inliers", "Inliers"),
    ("rmse", "RMSE m"),
    ("scale", "Scale"),
    ("drift_m", "Drift m"),
    ("drift_deg", "Drift °"),
    ("alarms", "Alarms"),
)


def cells(c: CameraRow) -> tuple[str, ...]:
    """The text of each column for one camera."""
    return (
        c.name,
        c.mount,
        c.state or dash,
        num(c.fps, "{:.1f}"),
        age(c.last_frame_age_s),
        age(c.reg_age_s),
        c.reg_status or dash,
        c.reg_method or dash,
        num(c.n_inliers, "{:d}"),
        num(c.inlier_rmse_m, "{:.3f}"),
        num(c.scale, "{:.3f}"),
        num(c.drift_m, "{:.2f}"),
        degrees(c.drift_deg),
        str(c.active_alarms) if c.active_alarms else "0",
    )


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
