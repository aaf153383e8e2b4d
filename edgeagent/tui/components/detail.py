"""The detail pane of the selected camera: its fields with their ages, its view (the stored thumbnail)
and plots over the selected window (drift, quality, the site's registrations per hour)."""

from __future__ import annotations

from dataclasses import dataclass, field

from rich.text import Text
from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical
from textual.widgets import Static, TabbedContent, TabPane

from edgeagent.store.records import Thumbnail
from edgeagent.tui.components.plots import MetricPlot
from edgeagent.tui.components.thumbnail import ThumbnailView
from edgeagent.tui.format import CameraView, detail_lines
from edgeagent.tui.plots import PlotData

#: plot key -> the tab it is on.
PLOT_TABS = {"drift_m": "drift", "drift_deg": "drift", "rmse": "quality", "inliers": "quality", "site": "site"}


@dataclass(frozen=True)
class DetailData:
    """What the poll read for the selected camera: its plots over ``window``, the site plot, its view."""

    camera: str
    window: str
    plots: dict[str, PlotData] = field(default_factory=dict)
    thumbnail: Thumbnail | None = None


class CameraDetail(Horizontal):
    """Fields (left, with the view under them) and the plots (right, one tab per subject)."""

    def compose(self) -> ComposeResult:
        with Vertical(id="detail-left"):
            yield Static("select a camera", id="detail-text")
            yield ThumbnailView(id="thumb")
        with TabbedContent(id="plots", initial="drift"):
            with TabPane("Drift", id="drift"), Horizontal():
                yield MetricPlot(id="plot-drift_m")
                yield MetricPlot(id="plot-drift_deg")
            with TabPane("Quality", id="quality"), Horizontal():
                yield MetricPlot(id="plot-rmse")
                yield MetricPlot(id="plot-inliers")
            with TabPane("Site", id="site"):
                yield MetricPlot(id="plot-site")

    def plot(self, key: str) -> MetricPlot:
        return self.query_one(f"#plot-{key}", MetricPlot)

    def show(self, view: CameraView | None, data: DetailData | None, now: float) -> None:
        text = self.query_one("#detail-text", Static)
        if view is None:
            text.update("no cameras in the database yet")
        else:
            lines = detail_lines(view.row, view)
            body = Text("\n".join(lines[1:]))
            if view.row.simulated:
                body.highlight_words(["simulated pointmap"], style="bold")
            body.highlight_regex(r"\[STALE[^\]]*\]", style="bold reverse")
            head = Text(lines[0], style="bold")
            head.highlight_regex(r"(stale|unknown) \(last known [^)]*\)", style="reverse")
            text.update(Text.assemble(head, "\n", body))
        same = data is not None and view is not None and data.camera == view.name
        for key in PLOT_TABS:
            self.plot(key).show(data.plots.get(key) if data is not None and (same or key == "site") else None,
                                placeholder="no camera selected" if view is None else "reading …")
        self.query_one(ThumbnailView).show(data.thumbnail if same else None, now, None if view is None else view.name)
