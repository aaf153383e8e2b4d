"""The detail pane of the selected camera: last registration, sparklines, the survey image used."""

from __future__ import annotations

from rich.text import Text
from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical
from textual.widgets import Label, Sparkline, Static

from edgeagent.store.records import CameraRow, RegistrationPoint
from edgeagent.tui.format import dash, detail_lines


class CameraDetail(Horizontal):
    """Metrics of the selected camera's last registration (left) and sparklines over its last 50 (right)."""

    def compose(self) -> ComposeResult:
        yield Static("select a camera", id="detail-text")
        with Vertical(id="sparks"):
            yield Label("inlier RMSE (m), last 50", id="rmse-label", classes="spark-label")
            yield Sparkline([], id="rmse-spark")
            yield Label("inliers, last 50", id="inliers-label", classes="spark-label")
            yield Sparkline([], id="inliers-spark")

    def show(self, camera: CameraRow | None, recent: tuple[RegistrationPoint, ...]) -> None:
        text = self.query_one("#detail-text", Static)
        rmse = [p.inlier_rmse_m for p in recent if p.status == "ok" and p.inlier_rmse_m is not None]
        inliers = [float(p.n_inliers or 0) for p in recent]
        if camera is None:
            text.update("no cameras in the database yet")
        else:
            lines = detail_lines(camera)
            body = Text("\n".join(lines[1:]))
            if camera.simulated:
                body.highlight_words(["simulated pointmap"], style="bold")
            text.update(Text.assemble((lines[0], "bold"), "\n", body))
        self.query_one("#rmse-label", Label).update(
            f"inlier RMSE (m), last {len(rmse)} ok: " + (f"{min(rmse):.3f} – {max(rmse):.3f}" if rmse else dash))
        self.query_one("#inliers-label", Label).update(
            f"inliers, last {len(inliers)}: " + (f"{min(inliers):.0f} – {max(inliers):.0f}" if inliers else dash))
        self.query_one("#rmse-spark", Sparkline).data = rmse
        self.query_one("#inliers-spark", Sparkline).data = inliers
