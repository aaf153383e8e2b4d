"""Plain-text formatting shared by the dashboard and ``edgeagent status`` (no Textual import here)."""

from __future__ import annotations

import time
from collections import Counter

from edgeagent.redact import redact
from edgeagent.store.freshness import (
    CAMERA_STATES,
    DEFAULT_INTERVAL_S,
    STALE_AFTER_PERIODS,
    CameraView,
    camera_view,
    camera_views,
    freshness,
)
from edgeagent.store.records import CameraRow
from edgeagent.timefmt import age, dash, duration

__all__ = ["age", "duration", "num", "metres", "degrees", "clock_utc", "dash", "CAMERA_COLUMNS", "camera_cells", "detail_lines",
           "points", "STALE_AFTER_PERIODS", "DEFAULT_INTERVAL_S", "CAMERA_STATES", "freshness", "CameraView", "camera_view",
           "camera_views", "state_counts"]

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
    ("calibration", "Calib."),
    ("alarms", "Alarms"),
)


def state_counts(views: tuple[CameraView, ...]) -> dict[str, int]:
    """Cameras per state, in :data:`CAMERA_STATES` order, states with none left out."""
    n = Counter(v.state for v in views)
    return {s: n[s] for s in CAMERA_STATES if n[s]}


def _with_age(text: str, seconds: float | None) -> str:
    return text if seconds is None else f"{text} · {age(seconds)}"


def points(n: int | None) -> str:
    """A point count as ``981``, ``48.2 k``, ``1.20 M``; a dash when unknown."""
    if n is None:
        return dash
    if n < 10_000:
        return str(n)
    if n < 1_000_000:
        return f"{n / 1e3:.1f} k"
    return f"{n / 1e6:.2f} M"


#: Column keys of the stream fields and of the last registration's fields (styled by their freshness).
STREAM_KEYS = ("state", "fps", "frame")
REGISTRATION_KEYS = ("reg_age", "status", "method", "inliers", "rmse", "scale", "points", "drift_m", "drift_deg")


def camera_cells(c: CameraRow, view: CameraView | None = None) -> tuple[str, ...]:
    """The text of each column for one camera. With its ``view``, the stream column says ``stale`` or
    ``unknown`` (with the age of the last state written) instead of a state that may no longer hold."""
    if view is None or view.stream == "fresh":
        stream = c.state or dash
    elif view.stream == "stale":
        stream = _with_age("stale", c.state_age_s)
    else:
        stream = "unknown"
    return (
        c.name,
        c.mount,
        stream,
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
        calibration_cell(c),
        str(c.active_alarms) if c.active_alarms else "0",
    )


def calibration_cell(c: CameraRow) -> str:
    """The camera's self-calibration in a few characters: ``0.81 px`` (calibrated: the fit's reprojection
    RMSE), ``3/8`` (frames collected toward a fit), ``failed``, or a dash."""
    if c.calibration == "calibrated":
        return f"{num(c.calibration_rmse_px, '{:.2f}')} px"
    if c.calibration == "collecting":
        return f"{c.calibration_frames or 0} fr." if c.calibration_frames is not None else "collecting"
    return c.calibration or dash


def detail_lines(c: CameraRow, view: CameraView | None = None) -> list[str]:
    """The metric lines of the pane (also printed by ``edgeagent status`` for one camera). With its
    ``view``, each group of fields says how old it is and whether it is stale."""
    state = c.state or dash
    if view is not None and view.stream != "fresh":
        state = f"{view.stream} (last known {state}, written {age(c.state_age_s)} ago)" if c.state else "unknown"
    lines = [f"{c.name} ({c.mount}) · stream {state} · {num(c.fps, '{:.1f}')} fps · "
             f"last frame {age(c.last_frame_age_s)} ago · {c.reconnects} reconnects"]
    if c.last_error:
        lines.append(f"last stream error: {redact(c.last_error)}")
    if c.calibration is not None:
        lines.append(f"self-calibration {c.calibration}" + (
            f": focal {num(c.focal_px, '{:.1f}')} px, k1 {num(c.k1, '{:.4f}')}, k2 {num(c.k2, '{:.4f}')}, "
            + ("" if c.principal_point is None else
               f"principal point ({num(c.principal_point[0], '{:.1f}')}, {num(c.principal_point[1], '{:.1f}')}) px, ")
            + "fit "
            f"{num(c.calibration_rmse_px, '{:.2f}')} px, last frame {num(c.recent_rmse_px, '{:.2f}')} px"
            if c.calibration == "calibrated" else "") + (f" ({c.calibration_reason})" if c.calibration_reason else ""))
    if c.reg_status is None:
        lines.append("no registration yet")
        return lines
    lines.append(f"last registration {age(c.reg_age_s)} ago: {c.reg_status} by {c.reg_method}"
                 + (f" ({c.reg_reason})" if c.reg_reason else "")
                 + ("" if view is None or view.registration != "stale"
                    else " [STALE: agent not running]" if not view.running
                    else f" [STALE: expected every {duration(view.interval_s)}]"))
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
