"""What the registration methods share: the rejection signal, the acceptance thresholds, the stage timer
and the site-frame cloud helpers (crop to the area of interest, voxel downsampling, pointmap -> cloud).

``pnp`` and ``dfm_ransac`` both import from here and never from each other; ``metrics`` and the benches
crop with the same :func:`crop_aoi`. Pure numpy (OpenCV for the pointmap transform and colours). Clouds
are in the site frame (metres, z up); pointmaps in the frame camera's coordinates.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from edgeagent.pointmap.base import ImageMapping

if TYPE_CHECKING:
    from edgeagent.config import RegistrationConfig

__all__ = [
    "Reject",
    "StageTimer",
    "check_thresholds",
    "crop_aoi",
    "voxel_downsample",
    "network_colours",
    "pointmap_cloud",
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


def voxel_downsample(xyz: np.ndarray, rgb: np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean position and colour per occupied voxel of edge ``voxel_m`` (metres); float32 / uint8 out.

    Voxels come out in the order of their index (x-major over the cloud's bounding box); each mean is a
    float64 sum in input order / count, rounded once to float32 (colours to the nearest integer), so the
    result does not depend on the sort's implementation (tests/registration/test_fast_paths.py pins it to
    a plain per-voxel loop).
    """
    xyz = np.asarray(xyz)
    if len(xyz) == 0:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)
    # float32 throughout: site coordinates are local (tens to hundreds of metres), so voxel means keep
    # sub-millimetre precision, at half the memory traffic of float64.
    xyz = np.ascontiguousarray(xyz, dtype=np.float32)
    n = len(xyz)
    cells, dims = _voxel_cells(xyz, voxel_m)
    # One sort of the voxel index packed with the point's row (the row in the low bits): the voxel order
    # with ties in input order, from np.sort (several times faster than an argsort of the keys).
    row_bits = max(1, (n - 1).bit_length())
    if dims[0] * dims[1] * dims[2] <= 1 << (62 - row_bits):
        key = cells[0] * dims[1]
        key += cells[1]
        key *= dims[2]
        key += cells[2]
        packed = np.sort((key << row_bits) | np.arange(n, dtype=np.int64))
        order = packed & ((1 << row_bits) - 1)
        ks = packed >> row_bits
        new_run = np.empty(n, bool)
        new_run[0] = True
        np.not_equal(ks[1:], ks[:-1], out=new_run[1:])
    else:  # a huge extent at a small voxel: the same order from a (stable) lexicographic sort of the cells
        order = np.lexsort(cells[::-1])
        sc = np.stack([c[order] for c in cells], axis=1)
        new_run = np.r_[True, (sc[1:] != sc[:-1]).any(axis=1)]
    starts = np.flatnonzero(new_run)
    counts = np.diff(starts, append=n)
    rgb = np.asarray(rgb).reshape(n, 3)
    # At a cloud's own density most voxels hold one point: those are copied (the mean of one point is the
    # point, its colour the colour), and sums are taken only over the voxels of several points.
    first = np.take(order, starts)
    out_xyz = np.take(xyz, first, axis=0)
    out_rgb = np.take(rgb, first, axis=0)
    if out_rgb.dtype != np.uint8:  # float colours: rounded as the voxel means are
        out_rgb = np.clip(np.rint(out_rgb.astype(np.float64)), 0, 255).astype(np.uint8)
    multi = np.flatnonzero(counts > 1)
    if multi.size:
        seg_start, seg_len = starts[multi], counts[multi]
        offsets = np.cumsum(seg_len) - seg_len
        rows = np.take(order, np.repeat(seg_start - offsets, seg_len) + np.arange(int(seg_len.sum())))
        bins = np.repeat(np.arange(multi.size), seg_len)
        # bincount: float64 sums in input order, whatever the sort (a float32 reduceat's order is its own).
        sums = np.stack([np.bincount(bins, weights=col, minlength=multi.size)
                         for col in (*np.take(xyz, rows, axis=0).T, *np.take(rgb, rows, axis=0).T)], axis=1)
        means = sums / seg_len[:, None]
        out_xyz[multi] = means[:, :3]
        out_rgb[multi] = np.clip(np.rint(means[:, 3:]), 0, 255).astype(np.uint8)
    return out_xyz, out_rgb


def _voxel_cells(xyz: np.ndarray, voxel_m: float) -> tuple[list[np.ndarray], list[int]]:
    """(N,3) float32 -> (each point's voxel coordinates in the cloud's bounding box, 3 x (N,) int64; the
    box's size in voxels, 3 ints)."""
    inv = np.float32(1.0 / voxel_m)
    # Column by column: a reduction or cast over a strided (N, 3) float32 array is many times slower.
    cells = []
    for c in range(3):
        col = xyz[:, c]
        cells.append(((col - col.min()) * inv).astype(np.int64))
    return cells, [int(cell.max()) + 1 for cell in cells]


def crop_aoi(xyz: np.ndarray, aoi: Sequence[float]) -> np.ndarray:
    """Mask of points whose x, y lie in ``aoi = [xmin, ymin, xmax, ymax]`` (site frame, m); all if empty."""
    if not aoi:
        return np.ones(len(xyz), dtype=bool)
    xmin, ymin, xmax, ymax = (float(v) for v in aoi)
    x, y = xyz[:, 0], xyz[:, 1]
    return (x >= xmin) & (x <= xmax) & (y >= ymin) & (y <= ymax)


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


def pointmap_cloud(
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
) -> tuple[np.ndarray, np.ndarray]:
    """The frame's confident pointmap (H,W,3) mapped by ``transform`` into the site frame.

    Colours come from the original ``frame_rgb`` (h,w,3 uint8) at each network pixel's original position
    (grey when no frame is given); ``net_rgb``, the frame already resized and cropped as ``frame_map``
    says (``PairPointmaps.frame_net_rgb``, the network's input), saves that resize when given with it. Cropped to ``aoi``, voxel-downsampled to ``voxel_m`` metres, then at most
    ``max_points`` kept (a seeded random subset). ``keep`` (H,W) bool, when given, also masks the pixels
    (e.g. :func:`depth_consistency_mask`). Returns float32 (N,3) metres and uint8 (N,3).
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
    if aoi:
        inside = np.flatnonzero(crop_aoi(xyz, aoi))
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
    return xyz, rgb
