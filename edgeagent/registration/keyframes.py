"""A camera's own accepted frames as extra reference views with known 2D-3D correspondences (issue 30, item 3).

The survey was flown once, at one hour under one sky, from a drone; a crane camera sees the site from its
own place, at every hour. Long-term localization keeps the query side's own past images as references
(experience-based navigation, Churchill & Newman, IJRR 2013; the keyframe maps of visual SLAM, Mur-Artal
et al., T-RO 2015): a frame matches its own camera's earlier frames with no viewpoint change and, with
enough of them kept, under a nearer light. Here a **keyframe** is an accepted frame's inlier keypoints
with their SIFT descriptors and the survey's 3D points pnp matched them to (the survey's point ids, so
pnp's de-duplication counts a point once whichever view it came through), and the camera's calibrated
intrinsics and the frame's pose. Its other keypoints are not kept: matched, they would lend no pair (they
carry no 3D point), and they were 80-95 % of a keyframe's memory (:meth:`Keyframes.nbytes`). The matches
to a keyframe stay mutual (each keyframe keypoint picks its frame keypoint back among all the frame's),
which is what keeps a smaller set from matching loosely. pnp pools the 2D-3D pairs of the retrieved survey images and
of the camera's keyframes nearest its last accepted pose (:meth:`Keyframes.views`); a keyframe is never
the recorded ``survey_image`` and lends no triangulation.

**Admission** (:meth:`Keyframes.offer`): only a frame that passed every check, registered on the camera's
self-calibration (model ``self-calibrated``, not a misfit retry, the fit past its probation), ok through
pnp's thresholds and the camera history's checks, with at least :data:`MIN_INLIERS_FACTOR` x
``registration.min_inliers`` inliers. Its 3D points are the survey's (a keyframe adds no geometry of its
own), so one that slipped through can only repeat pairs its frame's RANSAC already judged inliers.

**Ageing**: at most ``keep`` keyframes per camera; a new one replaces the one nearest its pose when the
camera has ``keep`` already (the same view, newer light), and every keyframe older than ``max_age_s``
(default 30 days: the site changes) or made before the camera's calibration was last dropped (its
``lineage``, :meth:`SelfCalibration.lineage`: a zoom, or a fit found wrong) is dropped. The planned
refinement of a fit (generation 1 -> 2) keeps them: what a keyframe lends, its keypoints' pixels and the
survey's 3D points, does not depend on the intrinsics (its K and pose serve no triangulation), and the
frames just after the refit, on the new fit's probation, are those that need them most (seed 2's mast
camera: four of its frames refused with 6-13 inliers when the refit had dropped them, docs/registration.md
"Conditions"). In memory, per daemon run (the frame path holds one; it starts empty).

Frames: site frame (metres), rotations camera -> site; pixels of the original frame.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from edgeagent.geometry import rotation_angle_deg

if TYPE_CHECKING:
    from edgeagent.registration.pnp import Features, SurveyView
    from edgeagent.registration.result import RegistrationResult
    from edgeagent.registration.self_calibration import Intrinsics

__all__ = ["Keyframes", "MIN_INLIERS_FACTOR", "MAX_AGE_S"]

#: A keyframe's frame had at least this many times ``registration.min_inliers`` inliers.
MIN_INLIERS_FACTOR = 3
#: Keyframes older than this (s) are dropped: the site changes.
MAX_AGE_S = 30 * 86_400.0


@dataclass(frozen=True)
class _Keyframe:
    view: SurveyView
    centre: np.ndarray
    rotation: np.ndarray
    at: float
    lineage: int


def _nearness(a_c: np.ndarray, a_r: np.ndarray, b_c: np.ndarray, b_r: np.ndarray) -> float:
    # Degrees of view direction first (a slewing crane), a metre counting as a degree.
    return rotation_angle_deg(a_r, b_r) + float(np.linalg.norm(a_c - b_c))


class Keyframes:
    """Every camera's keyframes. ``per_frame``: keyframes lent to one frame (0 = off); ``keep``: kept per
    camera; ``max_age_s``: their age limit. Thread-safe."""

    def __init__(self, per_frame: int = 2, keep: int = 12, max_age_s: float = MAX_AGE_S):
        self.per_frame = int(per_frame)
        self.keep = int(keep)
        self.max_age_s = float(max_age_s)
        self._lock = threading.Lock()
        self._kf: dict[str, list[_Keyframe]] = {}
        self._last: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    @property
    def enabled(self) -> bool:
        return self.per_frame > 0

    def __len__(self) -> int:
        with self._lock:
            return sum(len(v) for v in self._kf.values())

    def count(self, camera: str) -> int:
        with self._lock:
            return len(self._kf.get(camera, ()))

    def nbytes(self, camera: str | None = None) -> int:
        """Bytes the keyframes' arrays hold (keypoints, 3D points, ids, descriptors; ``camera``'s, or every
        camera's), without the FLANN index a keyframe builds when first matched."""
        with self._lock:
            views = [k.view for c, v in self._kf.items() if camera is None or c == camera for k in v]
        return sum(v.xy.nbytes + v.point3d_ids.nbytes + v.xyz.nbytes + v.descriptors.nbytes for v in views)

    def _prune(self, camera: str, lineage: int, now: float) -> list[_Keyframe]:
        kept = [k for k in self._kf.get(camera, []) if k.lineage == lineage and now - k.at <= self.max_age_s]
        self._kf[camera] = kept
        return kept

    def views(self, camera: str, lineage: int, now: float | None = None) -> list[SurveyView]:
        """The camera's keyframes (at most ``per_frame``) for its next frame, nearest its last accepted pose
        first; only those made since its calibration ``lineage`` began (:meth:`SelfCalibration.lineage`)."""
        if not self.enabled:
            return []
        now = time.time() if now is None else now
        with self._lock:
            kept = self._prune(camera, lineage, now)
            last = self._last.get(camera)
            if last is not None:
                kept = sorted(kept, key=lambda k: _nearness(k.centre, k.rotation, *last))
            else:
                kept = kept[::-1]  # newest first
            return [k.view for k in kept[: self.per_frame]]

    def seen(self, camera: str, result: RegistrationResult) -> None:
        """Note ``camera``'s latest ok pose (the keyframes lent next are those nearest it)."""
        if result.ok and result.camera_centre is not None and result.camera_rotation is not None:
            with self._lock:
                self._last[camera] = (np.asarray(result.camera_centre, np.float64), np.asarray(result.camera_rotation, np.float64))

    def offer(self, camera: str, result: RegistrationResult, features: Features, intrinsics: Intrinsics,
              survey_views: Sequence[SurveyView], min_inliers: int, now: float | None = None, *, lineage: int = 0) -> bool:
        """Keep ``result`` (``camera``'s frame, registered on ``intrinsics``, its SIFT ``features``) as a keyframe
        when it passed every check (module docstring); ``survey_views``: the survey images it was matched
        against (its inliers' point ids are read from them); ``lineage``: the camera's calibration lineage
        (:meth:`SelfCalibration.lineage`; the camera's keyframes of another are dropped). Returns whether it
        was kept."""
        from edgeagent.registration.pnp import SurveyView

        intr_note = (result.extras or {}).get("intrinsics") or {}
        if (not self.enabled or not result.ok or result.pose_pairs is None or intr_note.get("model") != "self-calibrated"
                or "misfit" in intr_note or int(result.n_inliers or 0) < MIN_INLIERS_FACTOR * int(min_inliers)):
            return False
        now = time.time() if now is None else now
        x2, x3 = (np.asarray(a, np.float64) for a in result.pose_pairs)
        ids: dict[bytes, int] = {}
        for v in survey_views:
            has = v.point3d_ids >= 0
            ids.update(zip((r.tobytes() for r in np.asarray(v.xyz[has], np.float64)), v.point3d_ids[has].tolist(), strict=True))
        rows = {r.tobytes(): i for i, r in enumerate(np.asarray(features.xy, np.float64))}
        pid = np.full(len(features.xy), -1, np.int64)
        xyz = np.full((len(features.xy), 3), np.nan)
        for a, b in zip(x2, x3, strict=True):
            i, p = rows.get(a.tobytes()), ids.get(b.tobytes())
            if i is not None and p is not None:
                pid[i], xyz[i] = p, b
        carry = pid >= 0
        if int(carry.sum()) < min_inliers:
            return False
        wfc = np.asarray(result.world_from_camera, np.float64)
        cfw = np.hstack([wfc[:3, :3].T, (-wfc[:3, :3].T @ wfc[:3, 3])[:, None]])
        # Only the keypoints that carry a survey point: the others could only be matched to lend nothing.
        view = SurveyView(name=f"keyframe:{camera}@{now:.1f}", xy=np.asarray(features.xy, np.float64)[carry],
                          point3d_ids=pid[carry], xyz=xyz[carry],
                          descriptors=np.asarray(features.descriptors, np.float32)[carry],
                          K=intrinsics.K, dist=intrinsics.dist, cam_from_world=cfw)
        kf = _Keyframe(view, wfc[:3, 3].copy(), wfc[:3, :3].copy(), now, int(lineage))
        with self._lock:
            kept = self._prune(camera, kf.lineage, now)
            if len(kept) >= self.keep:
                nearest = min(range(len(kept)), key=lambda j: _nearness(kept[j].centre, kept[j].rotation, kf.centre, kf.rotation))
                kept.pop(nearest)
            kept.append(kf)
        return True
