"""Alarm rules as pure functions (docs/alarms.md, "Rules"): one observation in, "bad" / "good" / no opinion out.

Each ``*_bad`` function returns True (bad), False (good) or None (this observation says nothing about
the rule, e.g. a pnp result has no scale); :mod:`edgeagent.monitor.hysteresis` turns runs of them into
raise/clear decisions. Poses are in the site frame (metres, z up); rotations map camera -> site.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

# The pose comparisons are pure geometry (the dashboard shows the same drift without importing the monitor).
from edgeagent.geometry import PoseDeviation, crane_azimuth, pose_deviation, to_crane_reference

__all__ = [
    "StreamObservation",
    "PoseDeviation",
    "stream_down_bad",
    "stream_frozen_bad",
    "registration_failing_bad",
    "quality_bad",
    "scale_bad",
    "crane_azimuth",
    "to_crane_reference",
    "mean_pose",
    "pose_deviation",
    "drift_bad",
]

@dataclass(frozen=True)
class StreamObservation:
    """What the capture side reports about one camera's stream at one moment.

    ``state``: ``live``, ``reconnecting``, ``down`` or ``disabled``; ``last_frame_time`` UNIX s of the
    newest good frame (None: none yet); ``identical_frames``: current run of identical consecutive frames.
    """

    state: str
    last_frame_time: float | None = None
    identical_frames: int = 0
    last_error: str = ""

    @classmethod
    def from_stats(cls, stats: Any) -> StreamObservation:
        """From a capture :class:`~edgeagent.capture.health.CameraStats` (state, last_frame_at,
        frozen_run, last_error)."""
        return cls(stats.state, stats.last_frame_at, int(stats.frozen_run), stats.last_error or "")


def stream_down_bad(obs: StreamObservation, now: float, since: float, stream_down_s: float) -> bool | None:
    """Bad when the stream is ``down`` or no frame came for more than ``stream_down_s`` seconds.

    ``since`` is when the camera was first watched (the age of a camera that never sent a frame counts
    from then). A disabled camera has no opinion.
    """
    if obs.state == "disabled":
        return None
    if obs.state == "down":
        return True
    last = since if obs.last_frame_time is None else obs.last_frame_time
    return (now - last) > stream_down_s


def stream_frozen_bad(obs: StreamObservation, frozen_frames: int) -> bool | None:
    """Bad when ``frozen_frames`` or more consecutive identical frames arrived; no opinion unless live."""
    if obs.state != "live":
        return None
    return obs.identical_frames >= frozen_frames


def registration_failing_bad(status: str) -> bool:
    """Bad when a frame gave no usable registration (``failed`` or ``rejected``)."""
    return status != "ok"


def quality_bad(inlier_rmse_m: float | None, inlier_ratio: float | None, max_rmse_m: float, min_ratio: float) -> bool | None:
    """Bad when the inlier RMSE (m) exceeds ``max_rmse_m`` or the inlier ratio is below ``min_ratio``.

    No opinion when the result carries neither figure (a frame that failed before fitting).
    """
    if inlier_rmse_m is None and inlier_ratio is None:
        return None
    if inlier_rmse_m is not None and inlier_rmse_m > max_rmse_m:
        return True
    return inlier_ratio is not None and inlier_ratio < min_ratio


def scale_bad(
    scale: float | None,
    scale_spread: float | None,
    recent_scales: Sequence[float],
    max_spread: float,
    max_change: float,
) -> bool | None:
    """Bad when a frame's scale spread exceeds ``max_spread`` or its scale is off by more than
    ``max_change`` (fraction) from the median of the recent ok scales of this camera.

    No opinion for results without a scale (pnp).
    """
    if scale is None:
        return None
    if scale_spread is not None and scale_spread > max_spread:
        return True
    if len(recent_scales) and scale > 0:
        ref = float(np.median(np.asarray(recent_scales, dtype=np.float64)))
        if ref > 0 and abs(scale / ref - 1.0) > max_change:
            return True
    return False


def mean_pose(centres: Sequence[np.ndarray], rotations: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Robust mean pose: per-axis median centre and the chordal mean rotation (SVD projection of the sum)."""
    c = np.median(np.asarray(centres, dtype=np.float64).reshape(-1, 3), axis=0)
    u, _, vt = np.linalg.svd(np.sum(np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3), axis=0))
    r = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    return c, r


def drift_bad(dev: PoseDeviation, drift_m: float, drift_deg: float) -> bool:
    """Bad when the deviation exceeds ``drift_m`` metres or ``drift_deg`` degrees."""
    return dev.distance_m > drift_m or (dev.angle_deg is not None and dev.angle_deg > drift_deg)
