"""What the dashboard's plots show, as data (no Textual import): series, thresholds, crossings, ticks.

:func:`camera_plots` turns a :class:`~edgeagent.store.records.MetricSeries` and the config's thresholds
into one :class:`PlotData` per plot; :func:`site_plot` the registrations per hour by status. The widgets
(:mod:`edgeagent.tui.components.plots`) only draw these, so tests check what a plot shows here.
Times are UNIX seconds; tick labels are in local time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from edgeagent.store.records import MetricSeries

__all__ = ["WINDOWS", "Line", "Threshold", "PlotData", "crossings", "time_ticks", "camera_plots", "site_plot",
           "thresholds_from_config"]

#: The selectable windows: (label, seconds).
WINDOWS = (("1 h", 3600.0), ("24 h", 86400.0), ("7 d", 7 * 86400.0))


@dataclass(frozen=True)
class Line:
    """One series: ``x`` UNIX s, ``y`` in the plot's unit."""

    label: str
    x: tuple[float, ...]
    y: tuple[float, ...]
    color: str = "cyan"


@dataclass(frozen=True)
class Threshold:
    """A horizontal line: past it (``above`` True: greater than; False: smaller than) is bad."""

    label: str
    value: float
    above: bool = True
    color: str = "red"


@dataclass(frozen=True)
class PlotData:
    """One plot: ``lines`` against time with ``thresholds``; ``crossings`` are the times (UNIX s) where
    the first line passes into the bad side of each threshold (``{threshold label: times}``)."""

    key: str
    title: str
    ylabel: str
    since: float
    until: float
    lines: tuple[Line, ...]
    thresholds: tuple[Threshold, ...]
    crossings: dict[str, tuple[float, ...]]
    xticks: tuple[tuple[float, str], ...]
    xlabel: str
    note: str = ""
    bars: bool = False

    @property
    def empty(self) -> bool:
        return not any(ln.x for ln in self.lines)


def crossings(x: tuple[float, ...], y: tuple[float, ...], t: Threshold) -> tuple[float, ...]:
    """The times where ``y`` goes from the good side of ``t`` to the bad side (the first point counts when
    it starts bad): the time of the first bad point."""
    out = []
    bad_before = False
    for xi, yi in zip(x, y, strict=True):
        bad = yi > t.value if t.above else yi < t.value
        if bad and not bad_before:
            out.append(xi)
        bad_before = bad
    return tuple(out)


def time_ticks(since: float, until: float, n: int = 5) -> tuple[tuple[float, str], ...]:
    """About ``n`` ticks at round local times between ``since`` and ``until``, labelled ``HH:MM`` (or
    ``Mon 14`` / ``14 08h`` over days)."""
    span = until - since
    steps = (300, 600, 900, 1800, 3600, 7200, 3 * 3600, 6 * 3600, 12 * 3600, 86400, 2 * 86400)
    step = next((s for s in steps if span / s <= n), steps[-1])
    off = time.localtime(since).tm_gmtoff
    first = ((since + off) // step + 1) * step - off
    fmt = "%H:%M" if span <= 2 * 86400 else ("%a %d" if step >= 86400 else "%d %Hh")
    ticks = []
    t = first
    while t <= until:
        ticks.append((t, time.strftime(fmt, time.localtime(t))))
        t += step
    return tuple(ticks)


def _xlabel() -> str:
    # Short: plotext leaves out an axis label wider than the plot.
    z = time.strftime("%z")
    return f"local UTC{z[:3]}:{z[3:]}" if z else "local time"


def thresholds_from_config(cfg: Any) -> dict[str, tuple[Threshold, ...]]:
    """The alarm and acceptance thresholds of ``cfg`` per plot key (drift_m, drift_deg, rmse, inliers)."""
    al, reg = cfg.alarms, cfg.registration
    return {
        # Short labels: plotext leaves out a legend wider than the plot.
        "drift_m": (Threshold(f"pose_drift > {al.drift_m:g} m", float(al.drift_m)),),
        "drift_deg": (Threshold(f"pose_drift > {al.drift_deg:g}°", float(al.drift_deg)),),
        "rmse": (
            Threshold(f"rejected > {reg.max_inlier_rmse_m:g} m", float(reg.max_inlier_rmse_m)),
            Threshold(f"degraded > {al.quality_margin * reg.max_inlier_rmse_m:.2g} m",
                      float(al.quality_margin * reg.max_inlier_rmse_m), color="yellow"),
        ),
        "inliers": (Threshold(f"rejected < {reg.min_inliers}", float(reg.min_inliers), above=False),),
    }


def _plot(key: str, title: str, ylabel: str, s: MetricSeries, y: tuple[Any, ...], ths: tuple[Threshold, ...],
          label: str, note: str = "") -> PlotData:
    pts = [(t, float(v)) for t, v in zip(s.time, y, strict=True) if v is not None]
    xs, ys = tuple(p[0] for p in pts), tuple(p[1] for p in pts)
    line = Line(label, xs, ys)
    return PlotData(key, title, ylabel, s.since, s.until, (line,), ths, {t.label: crossings(xs, ys, t) for t in ths},
                    time_ticks(s.since, s.until), _xlabel(), note)


def camera_plots(s: MetricSeries, thresholds: dict[str, tuple[Threshold, ...]], window: str = "") -> dict[str, PlotData]:
    """The four plots of one camera over its series' window (``window`` its label, for the titles)."""
    every = f"worst of {s.bucket_s:.0f} s" if s.bucket_s > 1 else ""
    w = f", {window}" if window else ""
    # ptz and crane (with its mast) mounts have no orientation drift: say why, and draw no threshold.
    no_deg = s.mount in ("ptz", "crane") and all(v is None for v in s.drift_deg)
    deg_note = {"ptz": "ptz: rotation is a view change", "crane": "crane: rotation does not count"}.get(s.mount, "") if no_deg else ""
    return {
        "drift_m": _plot("drift_m", f"centre drift (m){w}", "drift (m)", s, s.drift_m,
                         thresholds.get("drift_m", ()), "centre drift m",
                         "off the slewing circle" if s.mount == "crane" else ""),
        "drift_deg": _plot("drift_deg", f"orientation drift (deg){w}", "drift (deg)", s,
                           s.drift_deg, () if no_deg else thresholds.get("drift_deg", ()), "orientation drift °", deg_note),
        "rmse": _plot("rmse", f"inlier RMSE (m){w}", "inlier RMSE (m)", s, s.rmse_m, thresholds.get("rmse", ()),
                      "inlier RMSE m", every),
        "inliers": _plot("inliers", f"inliers (count){w}", "inliers (count)", s, s.inliers,
                         thresholds.get("inliers", ()), "inliers", every),
    }


#: Statuses of the site plot, in stacking order, and their colours.
STATUS_COLORS = (("ok", "green"), ("rejected", "yellow"), ("failed", "red"))


def site_plot(per_hour: dict[str, dict[float, int]], since: float, until: float, window: str = "") -> PlotData:
    """Registrations per hour of the whole site, one line per status, one point per hour (UTC hours,
    labelled in local time), hours without registrations at 0."""
    first = since // 3600 * 3600
    hours = tuple(first + 3600 * i for i in range(int((until - first) // 3600) + 1))
    lines = tuple(Line(st, hours, tuple(float(per_hour.get(st, {}).get(h, 0)) for h in hours), color)
                  for st, color in STATUS_COLORS)
    w = f", {window}" if window else ""
    return PlotData("site", f"site: registrations per hour{w}", "registrations / h", first, until, lines, (), {},
                    time_ticks(first, until), _xlabel(), bars=True)
