"""Open3D point-cloud registration baselines of the paper's Table 1 (benchmark only, never the daemon).

* ``fpfh-ransac`` and ``fgr``: global registration from FPFH features, no initial alignment;
* ``icp-p2p-<v>`` and ``icp-p2l-<v>``: ICP point-to-point / point-to-plane after a ``v`` metre voxel filter,
  started from the ground truth offset by (1, 1, 1) m and 5 degrees about z (paper §4.1).

Every baseline gets the frame's pointmap *at the correct metric scale* as its source (the scale comes from
ground truth): an advantage over the paper's protocol, which had to cope with the network's unknown scale
(2DFM-RANSAC recovers it itself). The target is the survey's sparse SfM cloud (site frame). Parameters
follow Open3D's registration tutorials, scaled to the voxel size: normals within 2 voxels (30
neighbours), FPFH within 5 voxels (100 neighbours), RANSAC correspondences within 1.5 voxels with the
edge-length (0.9) and distance checkers and 100 000 iterations at 0.999 confidence, FGR within 0.5
voxels, ICP correspondences within 3 voxels (the t_icp tutorial's 0.07 m at 0.025 m), 50 iterations.

Normals are oriented towards the cloud's sensors before FPFH (``source_views`` / ``target_views``: each
normal is flipped to face its nearest viewpoint): FPFH's angles depend on the normals' signs, and Open3D's
unoriented normals take a sign from the eigen-solver that does not rotate with the cloud, so the same
cloud in two poses gets different features (FPFH-RANSAC and FGR then fail even on an exact copy; see
tests/registration/test_baselines.py). The source is a pointmap in its camera's coordinates: its viewpoint
is the origin (the default); the target's are the survey cameras' centres (the bench passes them).

Frames: source in the frame camera's coordinates scaled to metres; targets and results in the site frame.
Each function returns the 4x4 rigid transform source -> site and the time it took (seconds).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from edgeagent.geometry import rotation_from_axis_angle

__all__ = ["GLOBAL_VOXEL_M", "BASELINES", "fpfh_ransac", "fgr", "icp", "perturbed_init", "run_baseline"]

#: Voxel size (m) for the global methods' features: the coarser of the paper's ICP voxels, a site-scale
#: version of the tutorial's 5 cm on a room.
GLOBAL_VOXEL_M = 0.25
#: The default source viewpoint: a pointmap's camera, at the origin of its coordinates.
ORIGIN = np.zeros((1, 3))


def _pcd(xyz: np.ndarray):
    import open3d as o3d

    p = o3d.geometry.PointCloud()
    p.points = o3d.utility.Vector3dVector(np.asarray(xyz, dtype=np.float64))
    return p


def _orient(pcd, views: np.ndarray | None) -> None:
    """Flip each normal of ``pcd`` to face the nearest of ``views`` ((k, 3) points; None: leave them)."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    if views is None or not pcd.has_normals():
        return
    views = np.asarray(views, np.float64).reshape(-1, 3)
    pts = np.asarray(pcd.points)
    n = np.asarray(pcd.normals)
    _, k = cKDTree(views).query(pts)
    flip = np.sum(n * (views[k] - pts), axis=1) < 0
    n = np.where(flip[:, None], -n, n)
    pcd.normals = o3d.utility.Vector3dVector(n)


def _prepare(xyz: np.ndarray, voxel: float, fpfh: bool, views: np.ndarray | None = None):
    import open3d as o3d

    down = _pcd(xyz).voxel_down_sample(voxel)
    down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
    _orient(down, views)
    feat = None
    if fpfh:
        feat = o3d.pipelines.registration.compute_fpfh_feature(
            down, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100)
        )
    return down, feat


def fpfh_ransac(source_xyz: np.ndarray, target_xyz: np.ndarray, voxel: float = GLOBAL_VOXEL_M, seed: int = 0,
                source_views: np.ndarray | None = ORIGIN, target_views: np.ndarray | None = None):
    """FPFH feature matching + RANSAC (Open3D global registration tutorial). -> (4x4, seconds).

    ``source_views`` / ``target_views``: sensor positions the normals are oriented towards (see above)."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    o3d.utility.random.seed(seed)
    t0 = time.perf_counter()
    src, fs = _prepare(source_xyz, voxel, True, source_views)
    tgt, ft = _prepare(target_xyz, voxel, True, target_views)
    dist = 1.5 * voxel
    res = reg.registration_ransac_based_on_feature_matching(
        src, tgt, fs, ft, True, dist,
        reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(dist)],
        reg.RANSACConvergenceCriteria(100000, 0.999),
    )
    return np.asarray(res.transformation), time.perf_counter() - t0


def fgr(source_xyz: np.ndarray, target_xyz: np.ndarray, voxel: float = GLOBAL_VOXEL_M, seed: int = 0,
        source_views: np.ndarray | None = ORIGIN, target_views: np.ndarray | None = None):
    """Fast Global Registration on FPFH features (Open3D tutorial). -> (4x4, seconds); views as fpfh_ransac."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    o3d.utility.random.seed(seed)
    t0 = time.perf_counter()
    src, fs = _prepare(source_xyz, voxel, True, source_views)
    tgt, ft = _prepare(target_xyz, voxel, True, target_views)
    res = reg.registration_fgr_based_on_feature_matching(
        src, tgt, fs, ft, reg.FastGlobalRegistrationOption(maximum_correspondence_distance=0.5 * voxel)
    )
    return np.asarray(res.transformation), time.perf_counter() - t0


def icp(source_xyz: np.ndarray, target_xyz: np.ndarray, init: np.ndarray, voxel: float, point_to_plane: bool):
    """ICP after a ``voxel`` filter from ``init`` (4x4 source -> site). -> (4x4, seconds)."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    t0 = time.perf_counter()
    src = _pcd(source_xyz).voxel_down_sample(voxel)
    tgt, _ = _prepare(target_xyz, voxel, False)  # normals on the target, for point-to-plane
    est = reg.TransformationEstimationPointToPlane() if point_to_plane else reg.TransformationEstimationPointToPoint()
    res = reg.registration_icp(
        src, tgt, 3 * voxel, np.asarray(init, dtype=np.float64), est,
        reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=50),
    )
    return np.asarray(res.transformation), time.perf_counter() - t0


def perturbed_init(gt: np.ndarray, source_xyz: np.ndarray, offset_m=(1.0, 1.0, 1.0), yaw_deg: float = 5.0) -> np.ndarray:
    """The paper's ICP start: ground truth (4x4 source -> site) then 5 degrees about the vertical through
    the registered cloud's centroid and a (1, 1, 1) m shift. Rotating about the centroid (not the site
    origin) keeps the offset the stated one whatever the site's coordinates."""
    centroid = (np.asarray(source_xyz, np.float64) @ gt[:3, :3].T + gt[:3, 3]).mean(axis=0)
    r = rotation_from_axis_angle([0.0, 0.0, 1.0], np.radians(yaw_deg))
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = centroid - r @ centroid + np.asarray(offset_m, np.float64)
    return m @ gt


#: Table 1 rows: name -> (needs initial alignment, runner(source, target, gt, seed, views) -> (4x4, s)).
BASELINES: dict[str, tuple[bool, Callable]] = {
    "fpfh-ransac": (False, lambda s, t, gt, seed, v: fpfh_ransac(s, t, seed=seed, source_views=v[0], target_views=v[1])),
    "fgr": (False, lambda s, t, gt, seed, v: fgr(s, t, seed=seed, source_views=v[0], target_views=v[1])),
    "icp-p2p-0.05": (True, lambda s, t, gt, seed, v: icp(s, t, perturbed_init(gt, s), 0.05, False)),
    "icp-p2p-0.25": (True, lambda s, t, gt, seed, v: icp(s, t, perturbed_init(gt, s), 0.25, False)),
    "icp-p2l-0.05": (True, lambda s, t, gt, seed, v: icp(s, t, perturbed_init(gt, s), 0.05, True)),
    "icp-p2l-0.25": (True, lambda s, t, gt, seed, v: icp(s, t, perturbed_init(gt, s), 0.25, True)),
}


def run_baseline(name: str, source_xyz: np.ndarray, target_xyz: np.ndarray, gt: np.ndarray, seed: int = 0,
                 source_views: np.ndarray | None = ORIGIN, target_views: np.ndarray | None = None):
    """Run baseline ``name`` (a key of :data:`BASELINES`). -> (4x4 source -> site, seconds).

    ``source_views`` / ``target_views``: the global methods' normal orientation (see the module docstring)."""
    return BASELINES[name][1](source_xyz, target_xyz, gt, seed, (source_views, target_views))
