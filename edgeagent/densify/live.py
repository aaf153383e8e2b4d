"""The daemon's densifier: keeps recent registered frames of every camera as stereo sources and turns a
weights-free (``pnp``) registration's sparse cloud into a dense one.

Sources of a frame: the other cameras' recent frames, the same camera's frames at other poses (a
slewing crane, a panning PTZ), and the survey images (the site as it was: never evidence where a live
view disagrees, see :mod:`~edgeagent.densify.planesweep`). Frames older than ``max_age_s`` are
dropped: the site moves on. Thread-safe: camera jobs call :meth:`Densifier.densify` concurrently; the
registry is under one lock, the stereo itself runs outside it.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections import deque
from typing import TYPE_CHECKING

import numpy as np

from edgeagent.cloudops import crop_aoi, sight_points, voxel_downsample_weighted
from edgeagent.densify.cloud import DenseCloud, DenseParams, densify_view
from edgeagent.densify.planesweep import View
from edgeagent.densify.views import frame_view, survey_view
from edgeagent.geometry import invert_transform, rotation_angle_deg, sim3_parts
from edgeagent.registration.result import RegistrationResult

if TYPE_CHECKING:
    from edgeagent.survey.bundle import ReferenceBundle

__all__ = ["Densifier", "frame_intrinsics"]


def frame_intrinsics(result: RegistrationResult, width: int, height: int) -> np.ndarray | None:
    """Pinhole K of a registered frame (OpenCV pixel convention): pnp's focal length, the principal
    point at the image centre (what pnp assumed) or the camera's self-calibrated one. None when the result
    has no focal length."""
    f = result.extras.get("focal_px")
    if f is None or not np.isfinite(f) or f <= 0:
        return None
    intr = result.extras.get("intrinsics") or {}
    cx = intr.get("cx", (width - 1) / 2.0)
    cy = intr.get("cy", (height - 1) / 2.0)
    return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


def frame_distortion(result: RegistrationResult) -> np.ndarray | None:
    """The frame's radial distortion (OpenCV order k1, k2, p1, p2) when pnp registered it on a
    self-calibrated camera with distortion, else None (a pinhole)."""
    intr = result.extras.get("intrinsics") or {}
    k1, k2 = float(intr.get("k1") or 0.0), float(intr.get("k2") or 0.0)
    return None if k1 == 0.0 and k2 == 0.0 else np.array([k1, k2, 0.0, 0.0])


@dataclasses.dataclass
class _Recent:
    view: View
    at: float


class Densifier:
    """Dense clouds for registered frames; one per daemon, shared by the camera jobs."""

    def __init__(self, bundle: ReferenceBundle, params: DenseParams | None = None, *, keep_per_camera: int = 3,
                 max_age_s: float = 600.0, voxel_m: float = 0.05, max_points: int = 200_000,
                 aoi: tuple[float, ...] = (), survey_sources: bool = True, sight_max_points: int = 0):
        self.bundle = bundle
        self.params = params or DenseParams()
        self.keep = keep_per_camera
        self.max_age_s = max_age_s
        self.voxel_m = voxel_m
        self.max_points = max_points
        self.sight_max_points = sight_max_points
        self.aoi = aoi
        self._lock = threading.Lock()
        self._recent: dict[str, deque[_Recent]] = {}
        self._survey: list[View] | None = None if survey_sources else []
        self._scene = np.asarray(bundle.points_xyz, dtype=np.float64)

    def _survey_views(self) -> list[View]:
        with self._lock:
            if self._survey is None:
                self._survey = [survey_view(self.bundle, n) for n in self.bundle.image_names]
            return self._survey

    def _remember(self, camera: str, view: View, now: float) -> None:
        """Keep ``view`` unless the camera already has one from (nearly) the same pose."""
        with self._lock:
            q = self._recent.setdefault(camera, deque(maxlen=self.keep))
            kept = [r for r in q if np.linalg.norm(r.view.centre - view.centre) >= 0.05
                    or rotation_angle_deg(r.view.R, view.R) >= 0.5]
            q.clear()
            q.extend(kept)
            q.append(_Recent(view, now))

    def _live(self, now: float) -> list[View]:
        with self._lock:
            return [r.view for q in self._recent.values() for r in q if now - r.at <= self.max_age_s]

    def frame(self, camera: str, frame_rgb: np.ndarray, result: RegistrationResult,
              now: float) -> tuple[View, np.ndarray] | str:
        """The registered frame as a stereo view (and its colours at stereo resolution), or why not."""
        if not result.ok or result.world_from_camera is None:
            return "not registered"
        h, w = frame_rgb.shape[:2]
        K = frame_intrinsics(result, w, h)
        if K is None:
            return "no focal length (densify needs pnp's)"
        scale, _, _ = sim3_parts(result.world_from_camera)
        if abs(scale - 1.0) > 1e-6:
            return "a pointmap registration (its cloud is dense already)"
        cfw = invert_transform(result.world_from_camera)
        dist = frame_distortion(result)
        if dist is not None:
            # Stereo runs on pinhole geometry: the frame resampled onto its undistorted pinhole image (same K).
            import cv2

            frame_rgb = cv2.undistort(frame_rgb, K, dist)
        return frame_view(frame_rgb, K, cfw, long_side=self.params.long_side, name=f"{camera}@{now:.1f}")

    def remember(self, camera: str, view: View, now: float) -> None:
        """Offer ``view`` (a registered frame of ``camera`` at ``now``) as a source for later frames."""
        self._remember(camera, view, now)

    def dense_cloud(self, view: View, colours: np.ndarray, now: float) -> DenseCloud:
        """Stereo for ``view`` against the live frames remembered so far and the survey images."""
        return densify_view(view, colours, self._live(now) + self._survey_views(), self._scene, self.params)

    def densify(self, camera: str, frame_rgb: np.ndarray, result: RegistrationResult, *,
                now: float | None = None) -> RegistrationResult:
        """``result`` with its cloud replaced by the frame's dense cloud (AOI-cropped, voxel-downsampled,
        at most ``max_points``; its depths beyond the AOI, at most ``sight_max_points``, as ``sight_xyz``)
        and ``extras["densify"]`` saying what was done; unchanged but for that note when the frame cannot be
        densified (no pose, no focal length, no sources). The frame is then remembered as a source for the
        next frames."""
        now = time.time() if now is None else now
        made = self.frame(camera, frame_rgb, result, now)
        if isinstance(made, str):
            return result if not result.ok else dataclasses.replace(
                result, extras={**result.extras, "densify": {"points": 0, "sources": [], "time_s": 0.0, "reason": made}})
        view, colours = made
        dense = self.dense_cloud(view, colours, now)
        self.remember(camera, view, now)
        note = {"points": 0, "sources": [s.view.name for s in dense.sources], "time_s": round(dense.time_s, 3),
                "reason": dense.reason}
        if dense.n == 0:
            return dataclasses.replace(result, extras={**result.extras, "densify": note})
        keep = crop_aoi(dense.xyz, self.aoi)
        sight = sight_points(dense.xyz, ~keep, self.voxel_m, self.sight_max_points) if self.aoi else None
        xyz, rgb, weight = voxel_downsample_weighted(dense.xyz[keep], dense.rgb[keep], dense.weight[keep], self.voxel_m)
        if len(xyz) > self.max_points:
            pick = np.random.default_rng(0).choice(len(xyz), self.max_points, replace=False)
            xyz, rgb, weight = xyz[pick], rgb[pick], weight[pick]
        note["points"] = len(xyz)
        note["edge_points"] = int(np.count_nonzero(weight < 1.0))
        timings = {**result.timings_ms, "densify": 1e3 * dense.time_s}
        return dataclasses.replace(result, cloud_xyz=xyz.astype(np.float32), cloud_rgb=rgb, cloud_weight=weight,
                                   sight_xyz=sight,
                                   timings_ms=timings, extras={**result.extras, "densify": note})
