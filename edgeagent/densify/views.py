"""Views for stereo: a registered frame, the survey images, and how to pick the sources of a frame.

Pure functions (numpy/OpenCV) except :func:`survey_view`, which reads the bundle's network image.
Pixels in OpenCV's convention ((0, 0) at the top-left pixel's centre), metres in the site frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from edgeagent.densify.planesweep import View, to_grey

if TYPE_CHECKING:
    from edgeagent.survey.bundle import ReferenceBundle

__all__ = ["frame_view", "survey_view", "scaled_K", "SourceChoice", "select_sources", "depth_range", "height_range",
           "visible_points"]


def scaled_K(K: np.ndarray, s: float) -> np.ndarray:
    """``K`` for the image resized by ``s`` (OpenCV pixel convention: ``u' = (u + 0.5) s - 0.5``)."""
    k = np.array(K, dtype=np.float64)
    k[0, 0] *= s
    k[1, 1] *= s
    k[0, 2] = (k[0, 2] + 0.5) * s - 0.5
    k[1, 2] = (k[1, 2] + 0.5) * s - 0.5
    return k


def frame_view(rgb: np.ndarray, K: np.ndarray, cam_from_world: np.ndarray, *, long_side: int,
               live: bool = True, name: str = "") -> tuple[View, np.ndarray]:
    """A registered frame as a stereo view at ``long_side`` pixels (never upsampled).

    ``K``: pinhole at the frame's size; ``cam_from_world``: (3, 4) or (4, 4) site -> camera (metres).
    Returns the view and the resized RGB (for the cloud's colours).
    """
    h, w = rgb.shape[:2]
    s = min(1.0, long_side / float(max(h, w)))
    small = rgb if s == 1.0 else cv2.resize(rgb, (round(w * s), round(h * s)), interpolation=cv2.INTER_AREA)
    cfw = np.asarray(cam_from_world, dtype=np.float64)[:3]
    return View(to_grey(small), scaled_K(K, small.shape[1] / w), cfw[:, :3], cfw[:, 3], live=live, name=name), small


def survey_view(bundle: ReferenceBundle, name: str) -> View:
    """Survey image ``name`` as a (past, not live) view: its network-size image, undistorted."""
    cam = bundle.camera(name)
    rgb = bundle.network_image(name)
    s = rgb.shape[1] / float(cam.width)
    K = scaled_K(cam.K, s)
    if np.any(cam.dist != 0):
        rgb = cv2.undistort(rgb, K, cam.dist)
    cfw = cam.cam_from_world
    grey = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)  # uint8: a quarter of the memory
    return View(grey, K, cfw[:, :3], cfw[:, 3], live=False, name=name)


def _project(view: View, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    cam = pts @ view.R.T + view.t
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (cam[:, :2] / z[:, None]) @ view.K[:2, :2].T + view.K[:2, 2]
    return uv, z


def visible_points(view: View, pts: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Mask of ``pts`` (N, 3) in front of ``view`` and inside its image (``margin`` px inside)."""
    uv, z = _project(view, pts)
    w, h = view.size
    return (z > 0.1) & (uv[:, 0] >= margin) & (uv[:, 0] <= w - 1 - margin) & (uv[:, 1] >= margin) & (uv[:, 1] <= h - 1 - margin)


def depth_range(view: View, pts: np.ndarray, *, percentiles: tuple[float, float] = (1.0, 99.0),
                margin: float = 0.25) -> tuple[float, float] | None:
    """Depths (m) that ``view`` sees, from the survey points in its image: the percentiles widened by
    ``margin`` (a fraction); None when fewer than 20 points are in view."""
    inside = visible_points(view, pts)
    if inside.sum() < 20:
        return None
    _, z = _project(view, pts[inside])
    lo, hi = np.percentile(z, percentiles)
    return float(lo * (1.0 - margin)), float(hi * (1.0 + margin))


#: Survey points in view that make a surface: fewer and :func:`height_range` gives no range; the top of the
#: range reaches the height of the highest this many.
MIN_SURFACE_POINTS = 20


def height_range(view: View, pts: np.ndarray, *, percentiles: tuple[float, float] = (1.0, 99.0),
                 margin_m: float = 1.0, up_to_top: bool = False) -> tuple[float, float] | None:
    """Site heights z (m) of the surfaces ``view`` sees, from the survey points in its image, widened by
    ``margin_m``; None when fewer than :data:`MIN_SURFACE_POINTS` points are in view.

    ``up_to_top``: the top reaches at least the :data:`MIN_SURFACE_POINTS`-th highest point in view. A roof
    is a small share of what a camera sees (the small site's upper cabin roof: 153 of some 22 000 points in
    the cab camera's view, under 1 %), so the upper percentile alone ends below it; a count of points, not a
    share, says a surface is there."""
    inside = visible_points(view, pts)
    if inside.sum() < MIN_SURFACE_POINTS:
        return None
    z = pts[inside, 2]
    lo, hi = np.percentile(z, percentiles)
    if up_to_top:
        hi = max(float(hi), float(np.partition(z, len(z) - MIN_SURFACE_POINTS)[len(z) - MIN_SURFACE_POINTS]))
    return float(lo - margin_m), float(hi + margin_m)


@dataclass(frozen=True)
class SourceChoice:
    """A chosen source and why: ``overlap`` fraction of the frame's scene points it sees, median
    triangulation ``angle_deg`` at those points."""

    view: View
    overlap: float
    angle_deg: float
    score: float


def select_sources(ref: View, candidates: Sequence[View], scene_pts: np.ndarray, *, max_sources: int = 4,
                   min_overlap: float = 0.25, min_angle_deg: float = 1.5, max_angle_deg: float = 40.0,
                   max_axis_deg: float = 60.0, live_bonus: float = 1.5, min_live: int = 0) -> list[SourceChoice]:
    """The sources of ``ref`` among ``candidates``: those that see enough of the frame's scene points
    (``scene_pts``, site frame, e.g. the survey tie points in the frame's view) from a baseline that
    gives depth (triangulation angle between ``min_angle_deg`` and ``max_angle_deg``), with a viewing
    direction close enough for window matching (``max_axis_deg``). Ranked by overlap times an angle
    preference peaking near 10 degrees; live views get ``live_bonus``. Best first.

    ``min_live``: the best ``min_live`` qualifying live views are taken first, whatever their rank against
    the survey images. Only live views can show what was built since the survey (the sweep never takes a
    survey image as evidence where a live view disagrees), and a depth needs ``SweepParams.min_sources``
    agreeing sources: with fewer live views among the sources than that, new geometry can get no depth at
    all, however well the survey images fit the rest of the frame (docs/densify.md, "New geometry")."""
    pts = scene_pts[visible_points(ref, scene_pts)]
    if len(pts) < 20:
        return []
    if len(pts) > 400:
        pts = pts[np.linspace(0, len(pts) - 1, 400).astype(int)]
    c_ref = ref.centre
    axis_ref = ref.R[2]
    out = []
    for cand in candidates:
        if cand is ref or np.linalg.norm(cand.centre - c_ref) < 1e-3:
            continue
        axis = np.degrees(np.arccos(np.clip(axis_ref @ cand.R[2], -1.0, 1.0)))
        if axis > max_axis_deg:
            continue
        seen = visible_points(cand, pts, margin=4.0)
        overlap = float(seen.mean())
        if overlap < min_overlap:
            continue
        a = pts[seen] - c_ref
        b = pts[seen] - cand.centre
        cos = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
        angle = float(np.degrees(np.median(np.arccos(np.clip(cos, -1.0, 1.0)))))
        if not min_angle_deg <= angle <= max_angle_deg:
            continue
        pref = np.exp(-0.5 * (np.log(angle / 10.0) / 0.8) ** 2)
        score = overlap * pref * (live_bonus if cand.live else 1.0)
        out.append(SourceChoice(cand, overlap, angle, float(score)))
    out.sort(key=lambda c: -c.score)
    # Diversity: a source from (nearly) the viewpoint of one already chosen adds no evidence, only a
    # second vote for the same mistakes (a panning camera offers many such frames).
    chosen: list[SourceChoice] = []

    def take(pool: list[SourceChoice], limit: int) -> None:
        for c in pool:
            if len(chosen) >= limit:
                return
            base = np.linalg.norm(c.view.centre - c_ref)
            if all(c is not o for o in chosen) and all(np.linalg.norm(c.view.centre - o.view.centre) > 0.25 * base for o in chosen):
                chosen.append(c)

    take([c for c in out if c.view.live], min(min_live, max_sources))
    take(out, max_sources)
    chosen.sort(key=lambda c: -c.score)
    return chosen
