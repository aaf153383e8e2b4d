"""Weights-free ``pnp`` registration: SIFT matches to survey keypoints -> absolute pose with unknown focal.

The frame's SIFT features (OpenCV) are matched to the stored SIFT descriptors of one or more survey images
(Lowe ratio test + mutual check). Matches to keypoints that have a 3D point give 2D-3D pairs for
pycolmap's LO-RANSAC absolute pose with focal-length estimation (P4Pf) and a non-linear refinement of
pose, focal length and radial k1; the camera is uncalibrated (COLMAP's SIMPLE_RADIAL, principal point at the
image centre) until its self-calibration (:mod:`edgeagent.registration.self_calibration`) is passed in.
The other matches, to survey keypoints without a 3D point, are triangulated with both poses known into a
sparse cloud of the current scene (cheirality and reprojection filtered).

Frames: image pixels with (0, 0) at the centre of the top-left pixel (OpenCV and COLMAP agree up to the
0.5 px convention handled in :func:`_colmap_px`); poses and clouds in the site frame (metres, z up);
``world_from_camera`` maps the frame camera's coordinates (x right, y down, z forward, metres) into the
site frame, i.e. the inverse of ``cam_from_world``.
"""

from __future__ import annotations

import contextlib
import ctypes
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from edgeagent.cloudops import crop_aoi
from edgeagent.config import PNP_MAX_ERROR_PX as _PNP_MAX_ERROR_PX
from edgeagent.geometry import rotation_angle_deg
from edgeagent.registration.common import Reject, StageTimer, check_thresholds
from edgeagent.registration.frame_quality import low_contrast_note, sift_grey
from edgeagent.registration.result import RegistrationResult

if TYPE_CHECKING:
    from edgeagent.config import RegistrationConfig
    from edgeagent.registration.camera_history import CameraHistory
    from edgeagent.registration.self_calibration import Intrinsics
    from edgeagent.survey.bundle import ReferenceBundle

__all__ = [
    "METHOD",
    "Features",
    "SurveyView",
    "sift_features",
    "match_descriptors",
    "triangulate_pairs",
    "register_pnp",
    "pose_disagreement",
]

METHOD = "pnp"

#: SIFT runs on the frame resized so that its long side is at most this many pixels: OpenCV's SIFT
#: doubles its input for the first octave, so 960 px still samples a 1920 px frame at full resolution.
SIFT_MAX_SIDE = 960
SIFT_FEATURES = 5000
RATIO = 0.8
#: FLANN KD-forest for the forward search (OpenCV's usual SIFT settings).
FLANN_TREES = 4
FLANN_CHECKS = 32
#: Seed of every KD-forest: FLANN draws its split choices from the C library's rand() and OpenCV's
#: thread-local RNG, so without a seed the same descriptors gave a different forest (and slightly
#: different matches and pose) depending on what ran before, in which thread.
FLANN_SEED = 0
#: Uncalibrated frames: pose, focal and k1 estimated this many rounds (the second RANSAC runs on the
#: camera the first refined).
PER_FRAME_ROUNDS = 2
#: RANSAC reprojection threshold (frame pixels at full resolution) for the absolute pose; defined in the
#: config, which refuses a ``registration.max_reproj_rmse_px`` at or above it.
PNP_MAX_ERROR_PX = _PNP_MAX_ERROR_PX
#: Triangulated points: reprojection bound (px, both views) and minimum triangulation angle (degrees).
TRI_MAX_ERROR_PX = 4.0
TRI_MIN_ANGLE_DEG = 1.5


@dataclass(frozen=True)
class Features:
    """Keypoints ``xy`` (M,2) float64, original-image pixels, and SIFT descriptors (M,128) float32."""

    xy: np.ndarray
    descriptors: np.ndarray


@dataclass(frozen=True)
class SurveyView:
    """What pnp needs of one survey image: all its keypoints, their 3D points, and its camera.

    ``xy`` (M,2) original survey px ((0,0) = centre of the top-left pixel); ``point3d_ids`` (M,) (-1 = none);
    ``xyz`` (M,3) site metres (NaN where no 3D point); ``descriptors`` (M,128) RootSIFT float32; ``K`` (3,3),
    ``dist`` OpenCV-order distortion (k1, k2, p1, p2[, k3]), ``cam_from_world`` (3,4).
    """

    name: str
    xy: np.ndarray
    point3d_ids: np.ndarray
    xyz: np.ndarray
    descriptors: np.ndarray
    K: np.ndarray
    dist: np.ndarray
    cam_from_world: np.ndarray
    #: The FLANN index over ``descriptors``, built once (lazily) and shared by every camera thread, and the
    #: lock its searches take.
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def index(self) -> Any:
        """The FLANN index over ``descriptors``, built once from the seed. OpenCV does not document a
        ``flann_Index`` as safe to search from several threads at once, so searches take
        :attr:`search_lock`; one index per thread instead would cost ~10 MB per survey image and
        thread (a 13 k-keypoint survey image of the small sim)."""
        index = self._cache.get("flann")
        if index is None:
            with _FLANN_BUILD:  # reentrant: flann_index takes it too
                index = self._cache.get("flann")
                if index is None:
                    index = self._cache["flann"] = flann_index(self.descriptors)
        return index

    @property
    def search_lock(self) -> threading.Lock:
        """Held around every search of :attr:`index`."""
        lock = self._cache.get("lock")
        if lock is None:
            lock = self._cache.setdefault("lock", threading.Lock())
        return lock

    @classmethod
    def from_bundle(cls, bundle: ReferenceBundle, name: str) -> SurveyView:
        kp = bundle.keypoints(name)
        cam = bundle.camera(name)
        ids = np.asarray(kp.point3d_ids, np.int64)
        rows = bundle.point_rows(ids)
        xyz = np.full((len(ids), 3), np.nan)
        ok = rows >= 0
        xyz[ok] = np.asarray(bundle.points_xyz, np.float64)[rows[ok]]
        return cls(
            name=name,
            xy=np.asarray(kp.xy, np.float64),
            point3d_ids=np.where(np.isfinite(xyz).all(1), ids, -1),
            xyz=xyz,
            descriptors=_survey_descriptors(np.asarray(kp.descriptors), _sift_normalization(bundle)),
            K=np.asarray(cam.K, np.float64),
            dist=np.asarray(cam.dist, np.float64).ravel(),
            cam_from_world=np.asarray(cam.cam_from_world, np.float64),
        )


def _root_sift(desc: np.ndarray) -> np.ndarray:
    """RootSIFT (L1 normalise, square root): unit L2 rows, float32; OpenCV and COLMAP SIFT then compare."""
    d = np.asarray(desc, dtype=np.float32)
    d = d / np.maximum(d.sum(axis=1, keepdims=True), 1e-12)
    return np.sqrt(d, dtype=np.float32)


def _sift_normalization(bundle: ReferenceBundle) -> str:
    # pycolmap's SIFT (L1_ROOT) unless the manifest says otherwise, as the retrieval stage reads it.
    feats = getattr(bundle, "manifest", {}).get("features")
    return str(feats.get("normalization", "L1_ROOT")) if isinstance(feats, dict) else "L1_ROOT"


def _survey_descriptors(desc: np.ndarray, normalization: str) -> np.ndarray:
    """Stored survey SIFT -> RootSIFT unit rows: COLMAP's L1_ROOT descriptors are RootSIFT already."""
    if normalization.upper() == "L1_ROOT":
        d = np.asarray(desc, np.float32)
        return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    return _root_sift(desc)


#: Per-thread OpenCV objects (a SIFT detector per feature count): one camera worker's detectAndCompute
#: never shares an object with another's.
_LOCAL = threading.local()
_FLANN_BUILD = threading.RLock()


def _thread_sift(n_features: int) -> Any:
    import cv2

    per = getattr(_LOCAL, "sift", None)
    if per is None:
        per = _LOCAL.sift = {}
    if n_features not in per:
        per[n_features] = cv2.SIFT_create(nfeatures=n_features)
    return per[n_features]


def _seed_c_rand(seed: int) -> None:
    # No C library handle: forests stay unseeded.
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).srand(ctypes.c_uint(seed))


def sift_features(image_rgb: np.ndarray, max_side: int = SIFT_MAX_SIDE, n_features: int = SIFT_FEATURES,
                  contrast: str = "none") -> Features:
    """SIFT keypoints (original-image pixels) and RootSIFT descriptors of an RGB uint8 image.

    ``contrast`` (``registration.contrast``): ``clahe`` equalises the grey image's local contrast at SIFT's
    resolution before detection, ``auto`` only a frame too flat to fill SIFT's budget as it is, ``none``
    leaves it (:func:`edgeagent.registration.frame_quality.sift_grey`)."""
    gray, f, _ = sift_grey(image_rgb, max_side, contrast)
    sift = _thread_sift(n_features)
    kps, desc = sift.detectAndCompute(gray, None)
    if desc is None or not kps:
        return Features(np.zeros((0, 2)), np.zeros((0, 128), np.float32))
    xy = np.array([k.pt for k in kps], dtype=np.float64)
    xy = (xy + 0.5) / f - 0.5
    return Features(xy, _root_sift(desc))


def match_descriptors(
    a: np.ndarray, b: np.ndarray, ratio: float = RATIO, index_b: Any = None, index_a: Any = None,
    lock_b: threading.Lock | None = None,
) -> np.ndarray:
    """Ratio-test + mutual nearest-neighbour matches between unit descriptor rows; (K,2) index pairs (a, b).

    Both searches run in FLANN KD-forests (``index_a`` / ``index_b``, reusable: build them with
    :func:`flann_index`): forward two-nearest with Lowe's ratio test, then the matched ``b`` rows are
    searched back in ``a`` and only pairs that pick each other are kept. ``lock_b`` is held around the
    search of a shared ``index_b``.
    """
    if len(a) < 2 or len(b) < 2:
        return np.zeros((0, 2), np.int64)
    index_b = index_b if index_b is not None else flann_index(b)
    query = np.ascontiguousarray(a, np.float32)
    with lock_b if lock_b is not None else contextlib.nullcontext():
        idx, dist2 = index_b.knnSearch(query, 2, params={"checks": FLANN_CHECKS})
    idx = idx.astype(np.int64)
    # FLANN returns squared L2 distances.
    ok = (idx[:, 0] >= 0) & (np.sqrt(np.maximum(dist2[:, 0], 0)) < ratio * np.sqrt(np.maximum(dist2[:, 1], 0)))
    qa = np.flatnonzero(ok)
    qb = idx[qa, 0]
    if len(qa) == 0:
        return np.zeros((0, 2), np.int64)
    index_a = index_a if index_a is not None else flann_index(a)
    back, _ = index_a.knnSearch(np.ascontiguousarray(b[qb], np.float32), 1, params={"checks": FLANN_CHECKS})
    mutual = back[:, 0].astype(np.int64) == qa
    return np.stack([qa[mutual], qb[mutual]], 1)


def flann_index(desc: np.ndarray) -> Any:
    """A FLANN randomised KD-forest over descriptor rows (float32), built from :data:`FLANN_SEED`: the
    same rows give the same forest in any thread and any order (builds take one lock, because the C
    library's rand() state is process-wide)."""
    import cv2

    data = np.ascontiguousarray(desc, np.float32)
    with _FLANN_BUILD:
        _seed_c_rand(FLANN_SEED)
        cv2.setRNGSeed(FLANN_SEED)
        return cv2.flann_Index(data, {"algorithm": 1, "trees": FLANN_TREES})


def _colmap_px(xy: np.ndarray) -> np.ndarray:
    # COLMAP puts (0, 0) at the top-left *corner* of the image; we use pixel centres.
    return np.asarray(xy, np.float64) + 0.5


def _undistort(xy: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Original pixels -> normalised camera coordinates (N,2), distortion (OpenCV order) removed."""
    import cv2

    if len(xy) == 0:
        return np.zeros((0, 2))
    coeffs = np.zeros(5)
    d = np.asarray(dist, np.float64).ravel()[:5]
    coeffs[: len(d)] = d
    return cv2.undistortPoints(xy.reshape(-1, 1, 2).astype(np.float64), K, coeffs).reshape(-1, 2)


def triangulate_pairs(
    n1: np.ndarray, cfw1: np.ndarray, n2: np.ndarray, cfw2: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear (DLT) triangulation of normalised image points seen by two posed cameras.

    ``n1``, ``n2`` (N,2) normalised coordinates; ``cfw*`` (3,4) cam_from_world. Returns site XYZ (N,3), the
    depths in both cameras (N,2) and the triangulation angle (N,) in degrees.
    """
    a = np.empty((len(n1), 4, 4))
    a[:, 0] = n1[:, :1] * cfw1[2] - cfw1[0]
    a[:, 1] = n1[:, 1:] * cfw1[2] - cfw1[1]
    a[:, 2] = n2[:, :1] * cfw2[2] - cfw2[0]
    a[:, 3] = n2[:, 1:] * cfw2[2] - cfw2[1]
    _, _, vt = np.linalg.svd(a)
    x = vt[:, -1]
    with np.errstate(divide="ignore", invalid="ignore"):
        xyz = x[:, :3] / x[:, 3:]
    d1 = xyz @ cfw1[2, :3] + cfw1[2, 3]
    d2 = xyz @ cfw2[2, :3] + cfw2[2, 3]
    c1 = -cfw1[:3, :3].T @ cfw1[:3, 3]
    c2 = -cfw2[:3, :3].T @ cfw2[:3, 3]
    r1 = xyz - c1
    r2 = xyz - c2
    cosang = np.einsum("ni,ni->n", r1, r2) / np.maximum(np.linalg.norm(r1, axis=1) * np.linalg.norm(r2, axis=1), 1e-12)
    ang = np.degrees(np.arccos(np.clip(cosang, -1, 1)))
    return xyz, np.stack([d1, d2], 1), ang


def pose_disagreement(wfc_a: np.ndarray, wfc_b: np.ndarray) -> dict[str, float]:
    """Centre distance (m) and rotation angle (degrees) between two world_from_camera maps (4x4, Sim3 ok)."""
    from edgeagent.geometry import sim3_parts

    _, ra, ta = sim3_parts(wfc_a)
    _, rb, tb = sim3_parts(wfc_b)
    return {"centre_m": float(np.linalg.norm(ta - tb)), "angle_deg": rotation_angle_deg(ra, rb)}


def register_pnp(
    frame_rgb: np.ndarray,
    views: Sequence[SurveyView],
    reg: RegistrationConfig,
    *,
    aoi: Sequence[float] = (),
    frame_features: Features | None = None,
    rank_views: bool = False,
    intrinsics: Intrinsics | None = None,
    history: CameraHistory | None = None,
    extra_views: Sequence[SurveyView] = (),
) -> RegistrationResult:
    """Register one frame (h,w,3 uint8 RGB) against survey views by PnP with an unknown focal length and
    radial distortion (k1), or on a calibrated camera.

    ``reg`` is a :class:`~edgeagent.config.RegistrationConfig` (acceptance thresholds, seed). Records
    ``focal_px`` and ``reproj_rmse_px`` in ``extras``; ``inlier_rmse_m`` is the inliers' object-space
    residual (distance of each 3D point from its pixel's viewing ray, metres). The cloud is the sparse,
    freshly triangulated scene, cropped to ``aoi``. Never raises for bad data (status ``rejected``).

    ``frame_features``: the frame's :func:`sift_features`, when the caller has them already.
    ``rank_views``: order the views by their 2D-3D pairs (most first) before pooling, so the best-matching
    view's pairs win the de-duplication and it is recorded as ``survey_image``: the re-ranking that
    retrieval would otherwise do with a SIFT and a matching of its own (the daemon passes cosine-ranked
    views). ``extras["view_pairs"]`` holds ``{name: pairs}`` either way.

    ``intrinsics``: the camera's :class:`~edgeagent.registration.self_calibration.Intrinsics` (its
    self-calibration): the pose is estimated on that camera (focal, principal point and radial distortion
    fixed, P3P) and the triangulation undistorts the frame's keypoints; ``extras["intrinsics"]`` says
    which camera model was used.

    ``extra_views``: the camera's keyframes (:mod:`edgeagent.registration.keyframes`): their 2D-3D pairs are
    pooled after the survey views' (never ranked first, never the ``survey_image``, no triangulation).
    """
    timings: dict[str, float] = {}
    counts: dict[str, Any] = {"survey_image": views[0].name if views else None, "gate": None}
    try:
        return _register(frame_rgb, views, reg, aoi, frame_features, timings, counts, rank_views, intrinsics, history,
                         extra_views)
    except Reject as exc:
        return RegistrationResult(status="rejected", method=METHOD, reason=str(exc), timings_ms=timings, **counts)
    except (ValueError, np.linalg.LinAlgError) as exc:
        return RegistrationResult(
            status="rejected", method=METHOD, reason=f"numerical failure: {exc}", timings_ms=timings, **counts
        )


def _register(frame_rgb, views, reg, aoi, frame_features, timings, counts, rank_views=False, intrinsics=None, history=None,
              extra_views=()):
    import pycolmap

    from edgeagent.registration.self_calibration import Intrinsics, normalise, project

    lap = StageTimer(timings).lap
    if not views:
        raise Reject("no survey image to match against")
    h, w = frame_rgb.shape[:2]
    feats = frame_features if frame_features is not None else sift_features(frame_rgb, contrast=reg.contrast)
    lap("features")
    if len(feats.xy) < 4:
        raise Reject(f"too few SIFT keypoints in the frame ({len(feats.xy)}){low_contrast_note(frame_rgb)}")

    tri: list[tuple[np.ndarray, np.ndarray, SurveyView]] = []  # (frame rows, survey rows, view)
    per_view: list[tuple[SurveyView, np.ndarray, np.ndarray]] = []  # (view, matches, has a 3D point)
    n_matches = 0
    frame_index = flann_index(feats.descriptors)
    for view in views:
        if not (view.point3d_ids >= 0).any():
            continue
        m = match_descriptors(feats.descriptors, view.descriptors, index_b=view.index, index_a=frame_index,
                              lock_b=view.search_lock)
        n_matches += len(m)
        per_view.append((view, m, view.point3d_ids[m[:, 1]] >= 0))
    if rank_views:
        per_view.sort(key=lambda v: -int(v[2].sum()))  # stable: ties keep the retrieval order
        if per_view:
            counts["survey_image"] = per_view[0][0].name
    kf_view: list[tuple[SurveyView, np.ndarray, np.ndarray]] = []
    for view in extra_views:  # the camera's keyframes: pairs only, after the survey's
        m = match_descriptors(feats.descriptors, view.descriptors, index_b=view.index, index_a=frame_index,
                              lock_b=view.search_lock)
        n_matches += len(m)
        kf_view.append((view, m, view.point3d_ids[m[:, 1]] >= 0))
    pairs_2d, pairs_3d, pair_pid = [], [], []
    for view, m, has3d in per_view + kf_view:
        pairs_2d.append(feats.xy[m[has3d, 0]])
        pairs_3d.append(view.xyz[m[has3d, 1]])
        pair_pid.append(view.point3d_ids[m[has3d, 1]])
    for view, m, has3d in per_view:
        tri.append((m[~has3d, 0], m[~has3d, 1], view))
    view_pairs = {view.name: int(has3d.sum()) for view, _, has3d in per_view + kf_view}
    counts["n_matches"] = n_matches
    lap("matching")
    if not pairs_2d:
        raise Reject(f"survey image(s) {', '.join(v.name for v in views)} have no tie points")
    x2 = np.concatenate(pairs_2d)
    x3 = np.concatenate(pairs_3d)
    pid = np.concatenate(pair_pid)
    # A frame keypoint or a 3D point used twice (through several survey images) would double its vote.
    _, first = np.unique(pid, return_index=True)
    keep = np.sort(first)
    x2, x3 = x2[keep], x3[keep]
    _, first = np.unique(np.round(x2, 2), axis=0, return_index=True)
    keep = np.sort(first)
    x2, x3 = x2[keep], x3[keep]
    counts["n_pairs"] = len(x2)
    if len(x2) < max(6, reg.min_inliers):
        raise Reject(f"too few 2D-3D pairs: {len(x2)} (registration.min_inliers = {reg.min_inliers})"
                     f"{low_contrast_note(frame_rgb)}")

    if intrinsics is not None and (intrinsics.width, intrinsics.height) != (w, h):
        raise ValueError(f"intrinsics are for {intrinsics.width}x{intrinsics.height} px, the frame is {w}x{h}")
    if intrinsics is None:
        # Focal and radial k1 of this frame: P4Pf RANSAC (distortion-free), then both refined over its
        # inliers (a wide-angle lens's barrel distortion otherwise bends the pose by metres).
        f0 = 1.2 * max(w, h)
        cam = pycolmap.Camera(model="SIMPLE_RADIAL", width=w, height=h, params=[f0, w / 2.0, h / 2.0, 0.0])
    else:
        cam = pycolmap.Camera(model="RADIAL", width=w, height=h, params=intrinsics.colmap_params())
    eo = pycolmap.AbsolutePoseEstimationOptions()
    eo.estimate_focal_length = intrinsics is None
    eo.ransac.max_error = PNP_MAX_ERROR_PX
    eo.ransac.confidence = reg.ransac_confidence
    eo.ransac.max_num_trials = max(1000, reg.ransac_max_iters * 5)
    eo.ransac.random_seed = reg.seed
    ro = pycolmap.AbsolutePoseRefinementOptions()
    ro.refine_focal_length = intrinsics is None
    ro.refine_extra_params = intrinsics is None
    out = pycolmap.estimate_and_refine_absolute_pose(_colmap_px(x2), x3, cam, eo, ro)
    if out is not None and intrinsics is None and PER_FRAME_ROUNDS > 1:
        # P4Pf's RANSAC is distortion-free: under a wide lens its inliers stay near the image centre. Once
        # focal and k1 are refined on them, RANSAC again on that camera (P3P) reaches the corners.
        eo2 = pycolmap.AbsolutePoseEstimationOptions()
        eo2.estimate_focal_length = False
        eo2.ransac.max_error = PNP_MAX_ERROR_PX
        eo2.ransac.confidence = reg.ransac_confidence
        eo2.ransac.max_num_trials = max(1000, reg.ransac_max_iters * 5)
        eo2.ransac.random_seed = reg.seed
        again = pycolmap.estimate_and_refine_absolute_pose(_colmap_px(x2), x3, cam, eo2, ro)
        if again is not None and int(np.sum(again["inlier_mask"])) > int(np.sum(out["inlier_mask"])):
            out = again
    lap("pose")
    if out is None:
        raise Reject(f"absolute pose failed on {len(x2)} 2D-3D pairs (no consistent pose)")
    cfw = np.asarray(out["cam_from_world"].matrix(), np.float64)
    inl = np.asarray(out["inlier_mask"], bool).ravel()
    if intrinsics is None:
        focal = float(cam.params[0])
        intr = Intrinsics(w, h, focal, float(cam.params[1]) - 0.5, float(cam.params[2]) - 0.5, float(cam.params[3]))
    else:
        intr = intrinsics
        focal = intr.focal_px
    uv, z = project(intr, cfw, x3[inl])
    err = np.linalg.norm(uv - x2[inl], axis=1)
    reproj = float(np.sqrt(np.mean(err**2))) if inl.any() else float("inf")
    obj_err = err * np.abs(z) / focal  # pixel error at the point's depth, metres
    rmse_m = float(np.sqrt(np.mean(obj_err**2))) if inl.any() else float("inf")
    n_inl = int(inl.sum())
    ratio = n_inl / len(x2)
    r_wc = cfw[:3, :3].T
    centre = -r_wc @ cfw[:3, 3]
    wfc = np.eye(4)
    wfc[:3, :3] = r_wc
    wfc[:3, 3] = centre
    counts.update(n_inliers=n_inl, inlier_ratio=ratio, inlier_rmse_m=rmse_m, scale=1.0, scale_spread=0.0, gate="pnp")
    extras: dict[str, Any] = {
        "focal_px": focal,
        "reproj_rmse_px": reproj,
        "intrinsics": ({"model": "per-frame focal", "k1": intr.k1} if intrinsics is None else
                       {"model": "self-calibrated", "generation": intr.generation, "cx": intr.cx, "cy": intr.cy,
                        "k1": intr.k1, "k2": intr.k2}),
        "survey_images": [v.name for v, _, _ in per_view] if rank_views else [v.name for v in views],
        "view_pairs": view_pairs,
    }
    counts["extras"] = extras
    if not (np.isfinite(cfw).all() and focal > 0):
        raise Reject("absolute pose is not finite")
    reason = check_thresholds(n_inl, ratio, rmse_m, 0.0, reg)
    if not reason and not reproj <= reg.max_reproj_rmse_px:
        reason = (f"reprojection RMSE {reproj:.2f} px over {n_inl} inliers > registration.max_reproj_rmse_px = "
                  f"{reg.max_reproj_rmse_px}")
    if not reason and history is not None:
        reason = history.judge(focal, centre, r_wc, reg)
    if reason:
        raise Reject(reason + low_contrast_note(frame_rgb))

    xyz_all, rgb_all = [], []
    for frows, srows, view in tri:
        if len(frows) == 0:
            continue
        nf = normalise(intr, feats.xy[frows])
        ns = _undistort(view.xy[srows], view.K, view.dist)
        xyz, depth, ang = triangulate_pairs(nf, cfw[:3], ns, view.cam_from_world)
        ok = np.isfinite(xyz).all(1) & (depth > 0).all(1) & (ang >= TRI_MIN_ANGLE_DEG)
        uvf, _ = project(intr, cfw, xyz)
        ok &= np.linalg.norm(uvf - feats.xy[frows], axis=1) <= TRI_MAX_ERROR_PX
        ns_back = xyz @ view.cam_from_world[:3, :3].T + view.cam_from_world[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            ns_back = ns_back[:, :2] / ns_back[:, 2:]
        ok &= np.linalg.norm((ns_back - ns) * view.K[0, 0], axis=1) <= TRI_MAX_ERROR_PX
        xyz_all.append(xyz[ok])
        px = np.clip(np.rint(feats.xy[frows[ok]]).astype(np.int64), 0, [w - 1, h - 1])
        rgb_all.append(frame_rgb[px[:, 1], px[:, 0], :3])
    xyz = np.concatenate(xyz_all) if xyz_all else np.zeros((0, 3))
    rgb = np.concatenate(rgb_all) if rgb_all else np.zeros((0, 3), np.uint8)
    inside = crop_aoi(xyz, aoi)
    xyz, rgb = xyz[inside].astype(np.float32), rgb[inside].astype(np.uint8)
    extras["n_triangulated"] = len(xyz)
    lap("triangulation")
    return RegistrationResult(
        status="ok",
        method=METHOD,
        world_from_camera=wfc,
        camera_centre=centre,
        camera_rotation=r_wc,
        timings_ms=timings,
        cloud_xyz=xyz,
        cloud_rgb=rgb,
        pose_pairs=(x2[inl].copy(), x3[inl].copy()),
        **counts,
    )
