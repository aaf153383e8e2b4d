"""The camera's view for the dashboard: a frame made into one small JPEG, with its registered points.

:func:`make_thumbnail` is pure (numpy and OpenCV's JPEG codec, imported when called so that the readers
never load OpenCV); :meth:`edgeagent.store.db.Store.put_thumbnail` writes it, replacing the camera's
previous one (one row per camera: the table stays as small as the number of cameras).

The overlay points are the registration's cloud projected back into the frame by its own pose: for pnp,
the tie points it matched and triangulated; for a densified or 2dfm-ransac cloud, a sample of its
points. They need a focal length (pnp's ``focal_px``, or the cross-check's ``pnp_focal_px``) with the
principal point at the image centre, as pnp assumes; without one there is no overlay.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from edgeagent.geometry import sim3_parts
from edgeagent.records import RegistrationResult

__all__ = ["THUMB_MAX_SIDE", "THUMB_QUALITY", "THUMB_MAX_POINTS", "ThumbnailImage", "make_thumbnail", "project_points"]

#: Long side of a thumbnail, pixels: a dashboard pane is ~60 cells, ~120 half-block pixels, wide.
THUMB_MAX_SIDE = 320
#: JPEG quality: at 320 x 180 a frame is 8-20 kB.
THUMB_QUALITY = 75
#: At most this many overlay points are kept (an even sample of the cloud).
THUMB_MAX_POINTS = 400


@dataclass(frozen=True)
class ThumbnailImage:
    """A JPEG of ``width`` x ``height`` pixels and the overlay points in its pixels (or None)."""

    jpeg: bytes
    width: int
    height: int
    points: tuple[tuple[float, float], ...] | None


def _focal(extras: dict[str, Any]) -> float | None:
    f = extras.get("focal_px")
    if f is None and isinstance(extras.get("cross_check"), dict):
        f = extras["cross_check"].get("pnp_focal_px")
    try:
        f = float(f)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    return f if np.isfinite(f) and f > 0 else None


def project_points(xyz: np.ndarray, world_from_camera: np.ndarray, focal_px: float, width: int, height: int,
                   max_points: int = THUMB_MAX_POINTS) -> np.ndarray:
    """Site-frame points (N, 3) projected into a ``width`` x ``height`` frame (pixels, (M, 2)) by the
    camera -> site transform (rigid or Sim3) and a pinhole with the principal point at the centre;
    points behind the camera or outside the frame are dropped, at most ``max_points`` kept (evenly)."""
    pts = np.asarray(xyz, np.float64).reshape(-1, 3)
    if len(pts) == 0:
        return np.zeros((0, 2))
    if len(pts) > max_points:
        pts = pts[np.linspace(0, len(pts) - 1, max_points).astype(np.int64)]
    s, r, t = sim3_parts(world_from_camera)
    cam = (pts - t) @ r / s  # R^T (X - t) / s, row-wise
    z = cam[:, 2]
    front = z > 1e-6
    cam, z = cam[front], z[front]
    uv = focal_px * cam[:, :2] / z[:, None] + [(width - 1) / 2.0, (height - 1) / 2.0]
    inside = (uv[:, 0] >= 0) & (uv[:, 0] <= width - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= height - 1)
    return uv[inside]


def make_thumbnail(rgb: np.ndarray, result: RegistrationResult | None = None, *, max_side: int = THUMB_MAX_SIDE,
                   quality: int = THUMB_QUALITY) -> ThumbnailImage:
    """A frame (H, W, 3) uint8 RGB as a JPEG whose long side is at most ``max_side`` pixels, with the
    points of ``result`` (a :class:`~edgeagent.records.RegistrationResult`, or None)
    projected into it when it is ok and has a focal length. Raises ValueError on a non-image array."""
    import cv2

    img = np.asarray(rgb)
    if img.ndim != 3 or img.shape[2] < 3 or img.shape[0] < 1 or img.shape[1] < 1:
        raise ValueError(f"thumbnail: expected an (H, W, 3) image, got shape {img.shape}")
    h, w = img.shape[:2]
    k = min(1.0, max_side / max(h, w))
    tw, th = max(1, round(w * k)), max(1, round(h * k))
    small = cv2.resize(np.ascontiguousarray(img[:, :, :3]), (tw, th), interpolation=cv2.INTER_AREA) if k < 1 else img[:, :, :3]
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(np.ascontiguousarray(small, np.uint8), cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("thumbnail: JPEG encoding failed")
    points = None
    if result is not None and getattr(result, "ok", False) and result.world_from_camera is not None:
        f = _focal(result.extras or {})
        xyz = np.asarray(result.cloud_xyz).reshape(-1, 3)
        if f is not None and len(xyz):
            uv = project_points(xyz, result.world_from_camera, f, w, h) * [tw / w, th / h]
            points = tuple((round(float(x), 1), round(float(y), 1)) for x, y in uv)
    return ThumbnailImage(buf.tobytes(), tw, th, points)
