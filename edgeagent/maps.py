"""Site maps for print: top-down pictures of point sets drawn with matplotlib (the export preview and
``edgeagent changes --out x.png``).

Every map has what a site engineer expects of a plan: axes in metres (the site frame, or easting and
northing in the CRS when the site frame has a georeferenced origin), equal scale on both axes, a scale
bar, a north arrow (the site frame's +y is north: the bundle is georeferenced east-north-up), a legend of
every layer, a title and a subtitle (what, when: the time span), on a white background so that it prints.
An optional second panel is a side elevation (x against height).

matplotlib is imported on first use with the non-interactive Agg backend (no display needed).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["MapLayer", "draw_site_map", "nice_length", "time_span", "add_scale_bar", "add_north_arrow"]


@dataclass(frozen=True)
class MapLayer:
    """Points to draw: ``xyz`` (N,3) site-frame metres, one ``colour`` (RGB 0..1) or one per point (N,3),
    its legend ``label``, and the marker ``size`` (points^2)."""

    label: str
    xyz: np.ndarray
    colour: tuple[float, float, float] | np.ndarray
    size: float = 1.0
    #: Draw order: higher on top.
    z: int = 1


def nice_length(span_m: float) -> float:
    """A scale-bar length of 1, 2 or 5 x 10^k metres near a fifth of ``span_m`` (pure)."""
    if not span_m > 0 or not math.isfinite(span_m):
        return 1.0
    target = span_m / 5.0
    k = math.floor(math.log10(target))
    best = 1.0
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * 10**k <= target * 1.5:
            best = m
    return best * 10**k


def time_span(times: Sequence[float]) -> str:
    """``2026-12-23 08:00 - 17:30 UTC`` (or two dates) for UNIX ``times``; "" when none (pure)."""
    import time as _time

    ts = [float(t) for t in times if t and math.isfinite(float(t))]
    if not ts:
        return ""
    lo, hi = min(ts), max(ts)
    a, b = _time.gmtime(lo), _time.gmtime(hi)
    first = _time.strftime("%Y-%m-%d %H:%M", a)
    if (a.tm_year, a.tm_yday) == (b.tm_year, b.tm_yday):
        return f"{first} - {_time.strftime('%H:%M', b)} UTC"
    return f"{first} - {_time.strftime('%Y-%m-%d %H:%M', b)} UTC"


def add_scale_bar(ax, span_m: float, label: str = "{:g} m", loc: str = "lower left") -> float:
    """A scale bar of :func:`nice_length` of ``span_m`` (data units = metres) on ``ax``; returns its length."""
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    bar = nice_length(span_m)
    ax.add_artist(AnchoredSizeBar(ax.transData, bar, label.format(bar), loc, pad=0.6, frameon=True,
                                  size_vertical=span_m / 150.0, color="black"))
    return bar


def add_north_arrow(ax, direction: tuple[float, float] = (0.0, 1.0)) -> None:
    """A north arrow in the top right corner of ``ax``; ``direction``: north on the page (default up: the
    site frame's +y is north, east-north-up)."""
    dx, dy = direction
    n = math.hypot(dx, dy) or 1.0
    dx, dy = 0.12 * dx / n, 0.12 * dy / n
    x, y = 0.95 - max(dx, 0.0), 0.95 - max(dy, 0.0)
    ax.annotate("N", xy=(x + dx, y + dy), xytext=(x, y), xycoords="axes fraction", ha="center", va="center",
                fontsize=12, fontweight="bold", arrowprops={"arrowstyle": "-|>", "color": "black", "lw": 1.5})


def draw_site_map(out: str | os.PathLike, layers: Sequence[MapLayer], *, title: str, subtitle: str = "",
                  origin: tuple[float, float, float] | None = None, crs: str = "", side_view: bool = False,
                  dpi: int = 150) -> Path:
    """Write the map of ``layers`` to ``out`` (PNG; ``.svg`` writes an SVG with real text, which the tests
    read) and return its path. ``origin``: the site frame's origin in ``crs`` (axes then read
    easting/northing in that CRS); None or a ``local`` CRS: site-frame metres. ``side_view``: a second
    panel, x against height. Raises OSError when the file cannot be written."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    out = Path(out)
    present = [layer for layer in layers if len(layer.xyz)]
    all_xyz = np.concatenate([np.asarray(layer.xyz, np.float64).reshape(-1, 3) for layer in present]) if present else np.zeros((0, 3))
    georef = origin is not None and crs and crs.lower() != "local"
    ox, oy = (float(origin[0]), float(origin[1])) if georef else (0.0, 0.0)
    if side_view:
        fig, (ax, side) = plt.subplots(1, 2, figsize=(13, 6.5), gridspec_kw={"width_ratios": [3, 2]}, dpi=dpi)
    else:
        fig, ax = plt.subplots(figsize=(9, 7.5), dpi=dpi)
        side = None
    fig.patch.set_facecolor("white")
    for layer in sorted(present, key=lambda la: la.z):
        p = np.asarray(layer.xyz, np.float64).reshape(-1, 3)
        colour = np.asarray(layer.colour, float)
        kw = {"c": colour} if colour.ndim == 2 else {"color": tuple(colour)}
        ax.scatter(p[:, 0], p[:, 1], s=layer.size, marker="s", linewidths=0, label=f"{layer.label} ({len(p):,})",
                   zorder=layer.z, rasterized=True, **kw)
        if side is not None:
            side.scatter(p[:, 0], p[:, 2], s=layer.size, marker="s", linewidths=0, zorder=layer.z, rasterized=True, **kw)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, color="0.85", linewidth=0.5, zorder=0)
    if georef:
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _p: f"{v + ox:,.0f}"))
        ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _p: f"{v + oy:,.0f}"))
        ax.set_xlabel(f"easting (m, {crs})")
        ax.set_ylabel(f"northing (m, {crs})")
    else:
        ax.set_xlabel("x (m, site frame; east)")
        ax.set_ylabel("y (m, site frame; north)")
    if len(all_xyz):
        add_scale_bar(ax, float(np.ptp(all_xyz[:, 0])) or 1.0)
    add_north_arrow(ax)
    if present:
        ax.legend(loc="upper left", fontsize=8, markerscale=6, framealpha=0.9)
    else:
        ax.text(0.5, 0.5, "no points", transform=ax.transAxes, ha="center", va="center", color="0.4")
    if side is not None:
        side.set_xlabel("x (m, site frame; east)")
        side.set_ylabel("height (m)")
        side.set_title("side elevation (looking north)", fontsize=9)
        side.grid(True, color="0.85", linewidth=0.5, zorder=0)
        side.set_aspect("equal", adjustable="datalim")
    fig.suptitle(title, fontsize=12, fontweight="bold")
    if subtitle:
        ax.set_title(subtitle, fontsize=9, color="0.25")
    fig.tight_layout()
    svg = out.suffix.lower() == ".svg"
    try:
        with matplotlib.rc_context({"svg.fonttype": "none"}):
            fig.savefig(out, format="svg" if svg else "png", facecolor="white")
    finally:
        plt.close(fig)
    return out
