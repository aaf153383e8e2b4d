"""Synthetic surfaces for the progress tests: points on axis-aligned planes, and which of them a box hides
from a camera (the clouds a camera above a small site would see)."""

from __future__ import annotations

import numpy as np

#: Point spacing (m) on a plane: several points per 0.25 m voxel.
STEP = 0.04


def plane(axis: int, at: float, lo: tuple, hi: tuple) -> np.ndarray:
    """Points every STEP on the plane ``axis = at`` over the other two axes' [lo, hi) (3-vectors)."""
    other = [a for a in range(3) if a != axis]
    u, v = np.meshgrid(np.arange(lo[other[0]], hi[other[0]], STEP), np.arange(lo[other[1]], hi[other[1]], STEP))
    out = np.zeros((u.size, 3))
    out[:, axis], out[:, other[0]], out[:, other[1]] = at, u.ravel(), v.ravel()
    return out


def hidden(points: np.ndarray, cam: np.ndarray, lo, hi) -> np.ndarray:
    """Which points the box [lo, hi] hides from ``cam`` (the segment from the camera to the point enters it)."""
    d = points - cam
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (np.asarray(lo) - cam) / d, (np.asarray(hi) - cam) / d
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    return (tmax > tmin) & (tmin < 1.0 - 1e-6) & (tmax > 0)
