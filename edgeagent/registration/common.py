"""What the registration methods share: the rejection signal, the acceptance thresholds, the stage timer
and the pointmap -> site-frame cloud (cropped and voxel-downsampled by :mod:`edgeagent.cloudops`, the one
crop and voxel grid that export, densify and the benches use too).

``pnp`` and ``dfm_ransac`` both import from here and never from each other. Pure numpy (OpenCV for the pointmap transform and colours). Clouds
are in the site frame (metres, z up); pointmaps in the frame camera's coordinates.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from edgeagent.cloudops import crop_aoi, sight_points, voxel_downsample
from edgeagent.pointmap.base import ImageMapping

if TYPE_CHECKING:
    from edgeagent.config import RegistrationConfig

__all__ = [
    "Reject",
    "StageTimer",
    "check_thresholds",
    "network_colours",
    "pointmap_cloud",
    "pointmap_cloud_and_sight",
    "depth_consistency_mask",
]


class Reject(Exception):
    """A frame cannot be registered for a reason that belongs in the record (caught by the method that raised it, never escapes it)."""


class StageTimer:
    """Wall time of consecutive stages, in milliseconds, added into a ``timings`` dict by stage name.

    The clock starts when the timer is made; :meth:`lap` books the time since the last lap (or the
    start) under ``name`` (adding to what is there) and restarts the clock.
    """

    def __init__(self, timings: dict[str, float]):
        self.timings = timings
        self._t0 = time.perf_counter()

    def lap(self, name: str) -> None:
        t1 = time.perf_counter()
        self.timings[name] = self.timings.get(name, 0.0) + 1e3 * (t1 - self._t0)
        self._t0 = t1


# ----------------------------------------------------------------------------------------- acceptance


def check_thresholds(
    n_inliers: int, inlier_ratio: float, rmse_m: float, scale_spread: float, reg: RegistrationConfig,
    *, rmse_limit_m: float | None = None,
) -> str:
    """The first acceptance threshold of ``[registration]`` that a fit fails, as a reason; '' when none.

    ``rmse_limit_m`` replaces ``max_inlier_rmse_m`` when the method derives its limit from it (2dfm-ransac:
    the larger of it and ``max_inlier_rmse_rel`` x the median range); the reason names both then.
    """
    if n_inliers < reg.min_inliers:
        return f"too few inliers: {n_inliers} < registration.min_inliers = {reg.min_inliers}"
    if inlier_ratio < reg.min_inlier_ratio:
        return f"inlier ratio {inlier_ratio:.3f} < registration.min_inlier_ratio = {reg.min_inlier_ratio}"
    if rmse_limit_m is None:
        if not rmse_m <= reg.max_inlier_rmse_m:
            return f"inlier RMSE {rmse_m:.3f} m > registration.max_inlier_rmse_m = {reg.max_inlier_rmse_m}"
    elif not rmse_m <= rmse_limit_m:
        return (f"residual RMSE {rmse_m:.3f} m (pairs within 3x the RANSAC distance) > {rmse_limit_m:.3f} m "
                f"(registration.max_inlier_rmse_m = {reg.max_inlier_rmse_m}, "
                f"max_inlier_rmse_rel = {reg.max_inlier_rmse_rel} x the median range)")
    if not scale_spread <= reg.max_scale_spread:
        return f"scale spread {scale_spread:.3f} > registration.max_scale_spread = {reg.max_scale_spread}"
    return ""


# --------------------------------------------------------------------------------------------- cloud


def network_colours(frame_rgb: np.ndarray, frame_map: ImageMapping) -> np.ndarray:
    """The frame resized and cropped exactly as ``frame_map`` says: (net_h, net_w, 3) uint8 colours."""
    import cv2

    m = frame_map
    rw, rh = round(m.orig_w * m.scale), round(m.orig_h * m.scale)
    interp = cv2.INTER_AREA if m.scale < 1 else cv2.INTER_LINEAR
    small = cv2.resize(np.ascontiguousarray(frame_rgb[..., :3]), (rw, rh), interpolation=interp)
    out = np.full((m.net_h, m.net_w, 3), 128, np.uint8)
    crop = small[m.crop_y : m.crop_y + m.net_h, m.crop_x : m.crop_x + m.net_w]
    out[: crop.shape[0], : crop.shape[1]] = crop
    return out


#: The relative range tolerance never goes below this (a floor for a noise-free map).
FILTER_MIN_REL = 0.01
#: Of a pixel's 8 neighbours, this many must agree with its range (a pixel in the corner of a surface
#: patch still has 3 on its side).
FILTER_MIN_SUPPORT = 2


def depth_consistency_mask(
    pts_frame: np.ndarray, valid: np.ndarray, sigmas: float = 4.0
) -> tuple[np.ndarray, dict[str, float]]:
    """Pixels of a pointmap whose range is supported by their neighbours: (H,W) bool, figures.

    A check that does not trust the confidence: each pixel's distance from the camera ``|Q|`` is compared
    with its 8 neighbours' (the ``valid`` ones); it is kept when at least ``FILTER_MIN_SUPPORT`` of them
    lie within the tolerance of it. A pixel on a continuous surface has its side of the window agreeing,
    even at a depth edge; a random gross outlier (a depth off by a large factor) has none, and a flying
    pixel (blended across a depth edge, a random way between the two sides) at most a chance neighbour.
    The tolerance is ``sigmas`` robust standard deviations of the relative deviation from the 5x5 median
    (1.4826 x its median over the image: the map's own noise level, estimated from the map), at least
    ``FILTER_MIN_REL``. Statistical outlier removal at the pixel grid's scale, O(H W) (OpenCV).
    Returns the mask (``valid`` and supported) and ``{"noise_rel", "tolerance_rel", "kept"}``.
    """
    import cv2

    pts = np.asarray(pts_frame, np.float32)
    rng = np.sqrt(np.einsum("hwi,hwi->hw", pts, pts))
    valid = np.asarray(valid, bool) & np.isfinite(rng) & (rng > 0)
    if not valid.any():
        return valid, {"noise_rel": float("nan"), "tolerance_rel": float("nan"), "kept": 0.0}
    img = np.where(valid, rng, 0).astype(np.float32)
    med = cv2.medianBlur(img, 5)
    # The noise level from every 7th valid pixel (a median of ~25 000 is as good as of all, at a tenth).
    sel = np.flatnonzero(valid.ravel())[::7]
    dev = np.abs(img.ravel()[sel] - med.ravel()[sel]) / img.ravel()[sel]
    noise = float(1.4826 * np.median(dev))
    tol = max(FILTER_MIN_REL, sigmas * noise)
    h, w = img.shape
    # Invalid pixels are 0 and the border -1: never within the tolerance of a valid pixel's range.
    pad = cv2.copyMakeBorder(img, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=-1.0)
    tol_img = np.float32(tol) * img
    support = np.zeros((h, w), np.uint8)
    for dy in range(3):
        for dx in range(3):
            if dy == 1 and dx == 1:
                continue
            agree = cv2.compare(cv2.absdiff(pad[dy : dy + h, dx : dx + w], img), tol_img, cv2.CMP_LE)
            cv2.add(support, agree & 1, dst=support)
    mask = valid & (support >= FILTER_MIN_SUPPORT)
    return mask, {"noise_rel": noise, "tolerance_rel": tol, "kept": float(mask.sum() / max(valid.sum(), 1))}


def pointmap_cloud(*args: Any, **kwargs: Any) -> tuple[np.ndarray, np.ndarray]:
    """:func:`pointmap_cloud_and_sight` without the sight points."""
    xyz, rgb, _ = pointmap_cloud_and_sight(*args, **kwargs)
    return xyz, rgb


def pointmap_cloud_and_sight(
    pts_frame: np.ndarray,
    conf_frame: np.ndarray,
    conf_threshold: float,
    frame_rgb: np.ndarray | None,
    frame_map: ImageMapping,
    transform: np.ndarray,
    *,
    aoi: Sequence[float] = (),
    voxel_m: float = 0.05,
    max_points: int = 200_000,
    seed: int = 0,
    keep: np.ndarray | None = None,
    net_rgb: np.ndarray | None = None,
    sight_max_points: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The frame's confident pointmap (H,W,3) mapped by ``transform`` into the site frame, and its sight points.

    Colours come from the original ``frame_rgb`` (h,w,3 uint8) at each network pixel's original position
    (grey when no frame is given); ``net_rgb``, the frame already resized and cropped as ``frame_map``
    says (``PairPointmaps.frame_net_rgb``, the network's input), saves that resize when given with it. Cropped to ``aoi``, voxel-downsampled to ``voxel_m`` metres, then at most
    ``max_points`` kept (a seeded random subset). ``keep`` (H,W) bool, when given, also masks the pixels
    (e.g. :func:`depth_consistency_mask`). Returns float32 (N,3) metres and uint8 (N,3), and the confident
    points beyond ``aoi``, at most ``sight_max_points`` (:func:`edgeagent.cloudops.sight_points`; float32 (M,3)).
    """
    import cv2

    mask = conf_frame > conf_threshold
    if keep is not None:
        mask &= keep
    if not np.isfinite(pts_frame.reshape(-1)).all():  # per-pixel test only when needed (it is slow)
        mask &= np.isfinite(pts_frame).all(axis=-1)
    # Flat pixel indices and np.take: boolean indexing of an (H, W, 3) array is several times slower.
    sel = np.flatnonzero(mask)
    pts = np.take(np.asarray(pts_frame).reshape(-1, 3), sel, axis=0).astype(np.float32, copy=False)
    # cv2.transform is a SIMD 3x4 affine map, several times faster than numpy's (N,3) @ (3,3).
    xyz = cv2.transform(pts.reshape(-1, 1, 3), np.asarray(transform[:3], np.float64)).reshape(-1, 3)
    sight = np.zeros((0, 3), np.float32)
    if aoi:
        in_aoi = crop_aoi(xyz, aoi)
        if sight_max_points > 0:
            sight = sight_points(xyz, ~in_aoi, voxel_m, sight_max_points, seed)
        inside = np.flatnonzero(in_aoi)
        xyz, sel = np.take(xyz, inside, axis=0), sel[inside]
    if frame_rgb is not None and len(xyz):
        fits = net_rgb is not None and net_rgb.shape == (frame_map.net_h, frame_map.net_w, 3)
        net = net_rgb if fits else network_colours(frame_rgb, frame_map)
        rgb = np.take(np.asarray(net, np.uint8).reshape(-1, 3), sel, axis=0)
    else:
        rgb = np.full((len(xyz), 3), 128, np.uint8)
    xyz, rgb = voxel_downsample(xyz, rgb, voxel_m)
    if len(xyz) > max_points:
        sel = np.sort(np.random.default_rng(seed).choice(len(xyz), size=max_points, replace=False))
        xyz, rgb = xyz[sel], rgb[sel]
    return xyz, rgb, sight
