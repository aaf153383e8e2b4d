"""Plots of the detail pane (textual-plotext): a metric against local time with its thresholds, and
the site's registrations per hour. They draw a :class:`edgeagent.tui.plots.PlotData` and keep it as
``data``, which is what tests check."""

from __future__ import annotations

from textual.app import RenderResult
from textual_plotext import PlotextPlot

from edgeagent.tui.plots import PlotData


class MetricPlot(PlotextPlot):
    """One :class:`PlotData`: its lines, each threshold as a labelled line across the window, and each
    crossing into a threshold's bad side marked ``x``; stacked bars for the site plot. Lines use quadrant
    blocks (``hd``), which every terminal font has (braille is missing from many, and wider in some)."""

    def __init__(self, placeholder: str = "no data", **kwargs):
        super().__init__(**kwargs)
        self.placeholder = placeholder
        self.data: PlotData | None = None
        self._rendered: tuple[tuple, RenderResult] | None = None

    def render(self) -> RenderResult:
        # plotext rebuilds the whole canvas on every render; Textual renders a widget several times while
        # the layout settles, so keep the text for as long as the data, size and theme stay the same.
        key = (self.size, self.app.theme)
        if self._rendered is None or self._rendered[0] != key:
            self._draw()  # the title's room depends on the size
            self._rendered = (key, super().render())
        return self._rendered[1]

    def show(self, data: PlotData | None, placeholder: str | None = None) -> None:
        if data == self.data and (placeholder is None or placeholder == self.placeholder):
            return
        if placeholder is not None:
            self.placeholder = placeholder
        self.data = data
        self._rendered = None
        self.refresh()

    def _draw(self) -> None:
        plt = self.plt
        plt.clear_figure()
        d = self.data
        if d is None:
            plt.title(self.placeholder)
            return
        # The note (what a point is, what a mount counts) goes in the title when there is room, since
        # plotext leaves out a title or label wider than the plot.
        title = d.title + (" (none in window)" if d.empty and not d.note else "")
        if d.note and len(title) + len(d.note) + 3 <= max(0, self.size.width - 8):
            title += f" ({d.note})"
        elif d.note and d.empty:
            title = d.note
        plt.title(title)  # with the unit: a y label would push the time label out (they share a line)
        plt.xlabel(d.xlabel)
        ys = [v for ln in d.lines for v in ln.y] + [t.value for t in d.thresholds]
        top = max(ys) if ys else 1.0
        if d.bars:
            if d.lines and d.lines[0].x:
                plt.stacked_bar(list(d.lines[0].x), [list(ln.y) for ln in d.lines], labels=[ln.label for ln in d.lines],
                                color=[ln.color for ln in d.lines], width=1.0)
            top = max((sum(v) for v in zip(*(ln.y for ln in d.lines), strict=True)), default=1.0)
        else:
            for ln in d.lines:
                if ln.x:
                    plt.plot(list(ln.x), list(ln.y), label=ln.label, color=ln.color, marker="hd")
            for t in d.thresholds:
                plt.plot([d.since, d.until], [t.value, t.value], label=t.label, color=t.color, marker="hd")
            cross = [(x, t.value) for t in d.thresholds for x in d.crossings.get(t.label, ())]
            if cross:
                plt.scatter([c[0] for c in cross], [c[1] for c in cross], marker="x", color="red+", label="crossed")
        plt.xlim(d.since, d.until)
        # Head room above the highest line or threshold: the legend sits there, not on the threshold.
        plt.ylim(0.0, max(top, 1e-6) * (1.15 if d.bars else 1.45))
        if d.xticks:
            plt.xticks([t for t, _ in d.xticks], [label for _, label in d.xticks])
