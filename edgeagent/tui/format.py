"""Plain-text formatting shared by the dashboard and ``edgeagent status`` (no Textual import here)."""

from __future__ import annotations

import time

__all__ = ["age", "duration", "num", "metres", "degrees", "clock_utc", "dash"]

#: Shown where a value is not known yet.
dash = "–"


def duration(seconds: float | None) -> str:
    """``42 s``, ``7 min``, ``3 h 05 min``, ``2 d 04 h``."""
    if seconds is None:
        return dash
    s = int(max(0.0, seconds))
    if s < 120:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min"
    if s < 86400:
        return f"{s // 3600} h {s % 3600 // 60:02d} min"
    return f"{s // 86400} d {s % 86400 // 3600:02d} h"


def age(seconds: float | None) -> str:
    """An age as ``0.4 s``, ``12 s``, ``7 min``...; a dash when unknown."""
    if seconds is None:
        return dash
    if seconds < 10:
        return f"{seconds:.1f} s"
    return duration(seconds)


def num(value: float | int | None, fmt: str = "{:.2f}") -> str:
    return dash if value is None else fmt.format(value)


def metres(value: float | None) -> str:
    return dash if value is None else f"{value:.2f} m"


def degrees(value: float | None) -> str:
    return dash if value is None else f"{value:.1f}°"


def clock_utc(t: float | None) -> str:
    """``2027-01-15 08:00:00Z``."""
    if t is None:
        return dash
    return time.strftime("%Y-%m-%d %H:%M:%SZ", time.gmtime(t))
