"""Site-frame point-cloud operations shared by registration, densify, export and the benches: the crop to
the area of interest and voxel downsampling. Pure numpy, no I/O (a foundation module).

Clouds are ``(N, 3)`` points in the local site frame (metres, z up) with ``(N, 3)`` colours.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from edgeagent.errors import BadInputError

__all__ = ["crop_aoi", "sight_points", "voxel_downsample", "voxel_downsample_weighted", "voxel_cells"]


def crop_aoi(xyz: np.ndarray, aoi: Sequence[float]) -> np.ndarray:
    """(N,) bool mask of the points whose x, y lie in ``aoi = [xmin, ymin, xmax, ymax]`` (site frame,
    metres, bounds inclusive); all True for an empty ``aoi``."""
    if not aoi:
        return np.ones(len(xyz), dtype=bool)
    xmin, ymin, xmax, ymax = (float(v) for v in aoi)
    x, y = xyz[:, 0], xyz[:, 1]
    return (x >= xmin) & (x <= xmax) & (y >= ymin) & (y <= ymax)


def sight_points(xyz: np.ndarray, outside: np.ndarray, voxel_m: float, max_points: int, seed: int = 0) -> np.ndarray:
    """A frame's *sight points*: its points ``xyz[outside]`` beyond the area of interest, voxel-downsampled to
    ``voxel_m`` m as its cloud is, at most ``max_points`` of them (a seeded random subset); float32 (M,3).

    They are kept with the cloud as depth only: the site model's free-space test (docs/sitemodel.md "Seen
    through") needs to know how far a pixel sees *past* a voxel that has gone, and the background behind a
    thing near the AOI's edge lies outside it. They are never geometry (no voxel is hit by them, no export
    holds them). Empty when ``max_points`` is 0."""
    if max_points <= 0:
        return np.zeros((0, 3), np.float32)
    pts = np.asarray(xyz).reshape(-1, 3)[np.asarray(outside, bool).reshape(-1)]
    pts = pts[np.isfinite(pts).all(axis=1)]
    if not len(pts):
        return np.zeros((0, 3), np.float32)
    out, _, _ = voxel_downsample_weighted(pts, np.zeros((len(pts), 3), np.uint8), None, voxel_m)
    if len(out) > max_points:
        out = out[np.sort(np.random.default_rng(seed).choice(len(out), size=max_points, replace=False))]
    return np.ascontiguousarray(out, np.float32)


def voxel_downsample(xyz: np.ndarray, rgb: np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`voxel_downsample_weighted` without the weights."""
    out_xyz, out_rgb, _ = voxel_downsample_weighted(xyz, rgb, None, voxel_m)
    return out_xyz, out_rgb


def voxel_downsample_weighted(xyz: np.ndarray, rgb: np.ndarray, weight: np.ndarray | None,
                              voxel_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """One point per occupied voxel of edge ``voxel_m`` metres: the mean position (float32) and mean colour
    (uint8) of its points. Raises :class:`BadInputError` unless ``voxel_m`` is finite and positive.

    The grid is the site frame's own: voxel ``(i, j, k)`` is ``floor(p / voxel_m)`` (float64), so voxel
    edges lie on multiples of ``voxel_m`` from the site origin whatever the cloud holds. (The grid used to
    be anchored at each cloud's bounding-box minimum in registration, which moved every voxel with the
    cloud's lowest point: two clouds of one wall, or one cloud with a far point added, were downsampled on
    different grids; export already used the site grid.) Voxels come out in the order of their index
    (x-major, then y, then z); each mean is a float64 sum in input order over the points as given
    (float32 or float64) / count, rounded once to float32 (colours to the nearest integer, clipped to
    0-255), so the result does not depend on the sort's implementation
    (tests/registration/test_fast_paths.py pins it to a plain per-voxel loop). ``weight`` (N,) per-point
    confidences, when given, come out as each voxel's mean (float32); None gives None.
    """
    if not (math.isfinite(voxel_m) and voxel_m > 0):
        raise BadInputError(f"voxel size must be a finite positive number of metres, got {voxel_m!r}")
    xyz = np.asarray(xyz)
    if weight is not None:
        weight = np.asarray(weight, np.float64).reshape(-1)
        if len(weight) != len(xyz):
            raise BadInputError(f"cloud has {len(xyz)} points but {len(weight)} weights")
    if len(xyz) == 0:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8), None if weight is None else np.zeros(0, np.float32)
    if xyz.dtype not in (np.float32, np.float64):
        xyz = xyz.astype(np.float64)
    xyz = np.ascontiguousarray(xyz)
    n = len(xyz)
    cells, dims = voxel_cells(xyz, voxel_m)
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
    out_xyz = np.take(xyz, first, axis=0).astype(np.float32, copy=False)
    out_rgb = np.take(rgb, first, axis=0)
    if out_rgb.dtype != np.uint8:  # float colours: rounded as the voxel means are
        out_rgb = np.clip(np.rint(out_rgb.astype(np.float64)), 0, 255).astype(np.uint8)
    out_w = None if weight is None else np.take(weight, first).astype(np.float32)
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
        if out_w is not None:
            out_w[multi] = np.bincount(bins, weights=np.take(weight, rows), minlength=multi.size) / seg_len
    return out_xyz, out_rgb, out_w


def voxel_cells(xyz: np.ndarray, voxel_m: float) -> tuple[list[np.ndarray], list[int]]:
    """(N,3) points (site frame, m) -> each point's site-grid voxel ``floor(p / voxel_m)`` less the
    smallest one (3 x (N,) int64, so the counts start at 0), and the occupied box's size in voxels (3 ints)."""
    cells = []
    # Column by column: a reduction or cast over a strided (N, 3) array is many times slower.
    for c in range(3):
        cell = np.floor(xyz[:, c].astype(np.float64) / voxel_m).astype(np.int64)
        cell -= cell.min()
        cells.append(cell)
    return cells, [int(cell.max()) + 1 for cell in cells]
