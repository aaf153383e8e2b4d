"""Accuracy of a bundle against the simulator's ground truth (used by tests and ``bench survey --site``)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from edgeagent.survey.bundle import ReferenceBundle
from edgeagent.survey.georef import read_centres_csv

__all__ = ["surface_distances", "mesh_distances", "evaluate_against_sim"]


def surface_distances(points: np.ndarray, cloud: np.ndarray, k: int = 8) -> np.ndarray:
    """Distance (m) of each point (N,3) to the surface sampled by ``cloud`` (M,3): the distance to the
    plane through its ``k`` nearest cloud points (so the cloud's sampling spacing does not count)."""
    from scipy.spatial import cKDTree

    _, idx = cKDTree(cloud).query(points, k=k)
    nb = cloud[idx]
    mean = nb.mean(axis=1)
    centred = nb - mean[:, None, :]
    _, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", centred, centred))
    return np.abs(np.einsum("ni,ni->n", points - mean, vecs[:, :, 0]))


def mesh_distances(points: np.ndarray, mesh_path: str | os.PathLike) -> np.ndarray:
    """Exact distance (m) of each point (N,3) to the triangle mesh in ``mesh_path`` (a PLY)."""
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(mesh_path))
    if len(mesh.triangles) == 0:
        raise ValueError(f"{mesh_path}: no triangles")
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    pts = o3d.core.Tensor(np.asarray(points, np.float32).reshape(-1, 3))
    return scene.compute_distance(pts).numpy().astype(np.float64)


def evaluate_against_sim(ref: str | os.PathLike, site: str | os.PathLike, stage: int = 0) -> dict[str, Any]:
    """Camera-centre errors (m) against ``survey/gt/centres.csv`` and tie-point (3D point) distances (m)
    to the GT surface of the simulator output ``site``: the exact mesh ``gt/mesh_<stage>.ply`` (every
    point scored), or for a site generated before meshes were written, the cloud ``gt/cloud_<stage>.ply``
    (points over its xy footprint only)."""
    site = Path(site)
    b = ReferenceBundle.load(ref)
    gt = read_centres_csv(site / "survey" / "gt" / "centres.csv")
    err = np.array([np.linalg.norm(b.camera(n).centre - gt[n]) for n in b.image_names if n in gt])
    mesh = site / "gt" / f"mesh_{stage}.ply"
    if mesh.exists():
        inside = np.ones(len(b.points_xyz), bool)
        d = mesh_distances(b.points_xyz, mesh)
        scored_against = str(mesh.relative_to(site))
    else:
        import open3d as o3d

        cloud = np.asarray(o3d.io.read_point_cloud(str(site / "gt" / f"cloud_{stage}.ply")).points)
        # The GT cloud samples the site inside its hoarding; the rendered ground plane extends beyond it, so
        # only points over the cloud's footprint can be scored.
        lo, hi = cloud[:, :2].min(axis=0), cloud[:, :2].max(axis=0)
        inside = np.all((b.points_xyz[:, :2] >= lo) & (b.points_xyz[:, :2] <= hi), axis=1)
        d = surface_distances(b.points_xyz[inside], cloud)
        scored_against = f"gt/cloud_{stage}.ply"
    return {
        "survey_images": len(gt),
        "registered": len(b),
        "registered_fraction": round(len(b) / max(1, len(gt)), 4),
        "centre_error_median_m": round(float(np.median(err)), 4),
        "centre_error_max_m": round(float(np.max(err)), 4),
        "tie_point_error_median_m": round(float(np.median(d)), 4),
        "tie_point_error_p90_m": round(float(np.percentile(d, 90)), 4),
        "points": len(b.point_ids),
        "points_scored": int(inside.sum()),
        "scored_against": scored_against,
    }
