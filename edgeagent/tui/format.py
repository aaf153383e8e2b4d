"""Plain-text formatting shared by the dashboard and ``edgeagent status`` (no Textual import here)."""

from __future__ import annotations

import time

from edgeagent.redact import redact
from edgeagent.store.records import CameraRow

__all__ = ["age", "duration", "num", "metres", "degrees", "clock_utc", "dash", "CAMERA_COLUMNS", "camera_cells", "detail_lines",
           "points"]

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
    seconds = max(0.0, seconds)  # clock skew between the daemon and this reader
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


#: (key, label) of each column, in order.
CAMERA_COLUMNS = (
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
    ("points", "Points"),
    ("drift_m", "Drift m"),
    ("drift_deg", "Drift °"),
    ("alarms", "Alarms"),
)


def points(n: int | None) -> str:
    """A point count as ``981``, ``48.2 k``, ``1.20 M``; a dash when unknown."""
    if n is None:
        return dash
    if n < 10_000:
        return str(n)
    if n < 1_000_000:
        return f"{n / 1e3:.1f} k"
    return f"{n / 1e6:.2f} M"


def camera_cells(c: CameraRow) -> tuple[str, ...]:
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
        points(c.cloud_points),
        num(c.drift_m, "{:.2f}"),
        degrees(c.drift_deg),
        str(c.active_alarms) if c.active_alarms else "0",
    )


def detail_lines(c: CameraRow) -> list[str]:
    """The metric lines of the pane (also printed by ``edgeagent status`` for one camera)."""
    lines = [f"{c.name} ({c.mount}) · stream {c.state or dash} · {num(c.fps, '{:.1f}')} fps · "
             f"last frame {age(c.last_frame_age_s)} ago · {c.reconnects} reconnects"]
    if c.last_error:
        lines.append(f"last stream error: {redact(c.last_error)}")
    if c.reg_status is None:
        lines.append("no registration yet")
        return lines
    lines.append(f"last registration {age(c.reg_age_s)} ago: {c.reg_status} by {c.reg_method}"
                 + (f" ({c.reg_reason})" if c.reg_reason else ""))
    if c.simulated:
        lines.append("simulated pointmap (synthetic site, not a network)")
    lines.append(f"survey image {c.survey_image or dash}")
    lines.append(f"matches {num(c.n_matches, '{:d}')} · pairs {num(c.n_pairs, '{:d}')} · inliers "
                 f"{num(c.n_inliers, '{:d}')} ({num(c.inlier_ratio, '{:.0%}')}) · RMSE {metres(c.inlier_rmse_m)}")
    lines.append(f"scale {num(c.scale, '{:.4f}')} ± {num(c.scale_spread, '{:.3f}')} · drift "
                 f"{metres(c.drift_m)} / {degrees(c.drift_deg)}")
    if c.centre is not None:
        x, y, z = c.centre
        ypr = c.yaw_pitch_roll_deg
        lines.append(f"centre ({x:.2f}, {y:.2f}, {z:.2f}) m" + (
            f" · yaw {ypr[0]:.1f}° pitch {ypr[1]:.1f}° roll {ypr[2]:.1f}°" if ypr and None not in ypr else ""))
    if c.cloud_points is not None:
        lines.append(f"newest cloud {points(c.cloud_points)} points")
    if c.timings_ms:
        lines.append("timings " + " · ".join(f"{k} {v:.0f} ms" for k, v in c.timings_ms.items()))
    return lines
