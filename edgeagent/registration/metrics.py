"""Accuracy of a registered cloud against a ground-truth cloud (paper eqs. 11-15), and pose errors.

Pure numpy/scipy. The paper's eq. 11 writes the point-to-point distance as a squared norm; its mean,
median and RMSE (eqs. 12-15) are in metres, so plain (unsquared) distances are used here.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from edgeagent.cloudops import crop_aoi
from edgeagent.geometry import rotation_angle_deg

__all__ = ["GroundTruthCloud", "cloud_errors", "pose_errors", "summarise"]


#: Distances up to this (m) are exact; beyond it they come from a coarse copy of the GT cloud.
NEAR_M = 3.0
#: Voxel (m) of the coarse copy: a far distance is off by at most its half diagonal (0.13 m, < 5 %).
COARSE_VOXEL_M = 0.15


class GroundTruthCloud:
    """A ground-truth cloud (site frame, metres) cropped to the area of interest, with its KD-trees.

    A nearest-neighbour query far from a dense cloud visits a huge number of KD-tree cells (a badly
    registered cloud tens of metres off took minutes per frame), so distances are exact up to
    :data:`NEAR_M` and, beyond, measured against one point per :data:`COARSE_VOXEL_M` voxel of the GT.
    """

    def __init__(self, xyz: np.ndarray, aoi: Sequence[float] = ()):
        xyz = np.asarray(xyz, dtype=np.float64)
        self.aoi = tuple(aoi)
        self.xyz = xyz[crop_aoi(xyz, self.aoi)]
        self.tree = cKDTree(self.xyz)
        if len(self.xyz):
            cell = np.floor((self.xyz - self.xyz.min(0)) / COARSE_VOXEL_M).astype(np.int64)
            _, first = np.unique(cell, axis=0, return_index=True)
            self.coarse = cKDTree(self.xyz[first])

    def distances(self, cloud_xyz: np.ndarray) -> np.ndarray:
        """Distance (m) from each point of ``cloud_xyz`` inside the AOI to its nearest ground-truth point."""
        pts = np.asarray(cloud_xyz, dtype=np.float64).reshape(-1, 3)
        pts = pts[crop_aoi(pts, self.aoi) & np.isfinite(pts).all(axis=1)]
        if len(pts) == 0 or len(self.xyz) == 0:
            return np.zeros(0)
        d, _ = self.tree.query(pts, k=1, distance_upper_bound=NEAR_M)
        far = ~np.isfinite(d)
        if far.any():
            d[far], _ = self.coarse.query(pts[far], k=1)
        return d


def cloud_errors(distances: np.ndarray) -> dict[str, float]:
    """Mean (eq. 12), standard deviation (13), median (14) and RMSE (15) of distances, metres."""
    d = np.asarray(distances, dtype=np.float64)
    if len(d) == 0:
        return {"mean_m": float("nan"), "std_m": float("nan"), "median_m": float("nan"), "rmse_m": float("nan"), "points": 0}
    return {
        "mean_m": float(d.mean()),
        "std_m": float(d.std()),
        "median_m": float(np.median(d)),
        "rmse_m": float(np.sqrt(np.mean(d**2))),
        "points": int(len(d)),
    }


def pose_errors(centre: np.ndarray, rotation: np.ndarray, gt_cam_from_world: np.ndarray) -> dict[str, float]:
    """Camera-centre error (m) and rotation error (degrees) of a site-frame pose against a GT cam_from_world."""
    gt = np.asarray(gt_cam_from_world, dtype=np.float64)
    gt_r = gt[:3, :3].T  # world_from_camera rotation
    gt_c = -gt_r @ gt[:3, 3]
    return {
        "centre_err_m": float(np.linalg.norm(np.asarray(centre, np.float64) - gt_c)),
        "rotation_err_deg": rotation_angle_deg(gt_r, np.asarray(rotation, np.float64)),
    }


def summarise(per_frame: list[dict[str, float]], keys: Sequence[str]) -> dict[str, float]:
    """Median over frames of each key (NaN entries skipped); ``frames`` = frames with a finite value."""
    out: dict[str, float] = {}
    n = 0
    for k in keys:
        vals = np.array([f[k] for f in per_frame if k in f and f[k] is not None], dtype=np.float64)
        vals = vals[np.isfinite(vals)]
        out[k] = float(np.median(vals)) if len(vals) else float("nan")
        n = max(n, len(vals))
    out["frames"] = n
    return out
