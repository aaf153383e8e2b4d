"""``edgeagent survey info``: a summary of a reference bundle."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from edgeagent.survey.bundle import ReferenceBundle

__all__ = ["bundle_info", "format_info"]


def bundle_info(ref: str | os.PathLike) -> dict[str, Any]:
    """Counts, track length, reprojection error (px), georeference (residuals in site metres) and the
    site-frame bounds (metres, 1st-99th percentile and full) of the bundle at ``ref``."""
    b = ReferenceBundle.load(ref)
    rec = b.reconstruction
    m = b.manifest
    src = m.get("source") or {}
    georef = dict(m.get("georeference") or {})
    xyz = b.points_xyz
    centres = np.array([b.camera(n).centre for n in b.image_names]).reshape(-1, 3)
    def box(a: np.ndarray, lo: float = 0.0, hi: float = 100.0) -> dict[str, list[float]]:
        if not len(a):
            return {"min": [], "max": []}
        return {
            "min": np.round(np.percentile(a, lo, axis=0), 3).tolist(),
            "max": np.round(np.percentile(a, hi, axis=0), 3).tolist(),
        }
    n_kp = int(b._offsets[-1])
    n_tie = int(sum(e.get("num_tie_points", 0) for e in m["images"]))
    return {
        "bundle": str(b.root),
        "format": m.get("format"),
        "created": m.get("created"),
        "images": len(src.get("images") or b.image_names),
        "registered_images": int(rec.num_reg_images()),
        "cameras": int(rec.num_cameras()),
        "points": int(rec.num_points3D()),
        "keypoints": n_kp,
        "tie_points": n_tie,
        "mean_track_length": round(float(rec.compute_mean_track_length()), 3),
        "mean_observations_per_image": round(float(rec.compute_mean_observations_per_reg_image()), 1),
        "mean_reprojection_error_px": round(float(rec.compute_mean_reprojection_error()), 4),
        "georeference": {
            "method": georef.get("method"),
            "fit": georef.get("fit"),
            "inliers": georef.get("inliers"),
            "items_used": georef.get("items_used"),
            "inlier_fraction": georef.get("inlier_fraction"),
            "residuals": georef.get("residuals"),
            "rejected": georef.get("rejected", {}),
            "gps_quality": georef.get("gps_quality"),
            "position_priors": georef.get("position_priors"),
            "check_points": georef.get("check_points"),
            "items": georef.get("items", {}),
        },
        "crs": b.crs,
        "crs_wkt": b.crs_wkt,
        "origin": b.origin.tolist(),
        "origin_lla": m.get("origin_lla"),
        "bounds_m": box(xyz),
        "bounds_1_99_m": box(xyz, 1.0, 99.0),
        "camera_bounds_m": box(centres),
        "skipped": src.get("skipped", []),
        "left_out": src.get("left_out", []),
        "network_size": m.get("network_size"),
        "descriptor": m.get("descriptor"),
        "descriptors_shape": list(b.descriptors.shape) if b.descriptors is not None else None,
    }


def format_info(info: dict[str, Any]) -> str:
    """Human-readable form of :func:`bundle_info` (for stderr)."""
    g = info["georeference"]
    r = g.get("residuals") or {}
    lines = [
        f"bundle        {info['bundle']}  ({info['format']}, {info['created']})",
        f"images        {info['registered_images']} registered of {info['images']}, {info['cameras']} camera(s)",
        f"points        {info['points']}  mean track {info['mean_track_length']}  reprojection "
        f"{info['mean_reprojection_error_px']} px",
        f"tie points    {info['tie_points']} of {info['keypoints']} keypoints",
        f"georeference  {g.get('method')} {g.get('fit') or ''}"
        + (f"  {g.get('inliers')}/{g.get('items_used')} inliers, median {r.get('median_m')} m, max {r.get('max_m')} m" if r else ""),
        f"frame         crs {info['crs']}, origin {info['origin']}"
        + (f", origin lat/lon/h {info['origin_lla']}" if info.get("origin_lla") else ""),
        f"bounds (m)    {info['bounds_1_99_m']['min']} .. {info['bounds_1_99_m']['max']} (1-99 %)",
        f"descriptors   {info['descriptors_shape'] or 'none'}",
    ]
    if (r or {}).get("all"):
        lines.append(f"  all items   median {r['all']['median_m']} m, max {r['all']['max_m']} m, RMSE {r['all']['rmse_m']} m")
    for n, why in (g.get("rejected") or {}).items():
        lines.append(f"  rejected    {n}: {why}")
    q = g.get("gps_quality") or {}
    if q:
        lines.append(f"  GPS check   median step {q.get('median_step_m')} m, {len(q.get('stale_fixes', {}))} stale fix(es), "
                     f"{len(q.get('jump_steps', []))} jump step(s), altitude drift {q.get('altitude_drift_m')} m")
    c = g.get("check_points") or {}
    if c:
        lines.append(f"  check pts   {c.get('count')}: RMSE XY {c.get('rmse_xy_m')} m, Z {c.get('rmse_z_m')} m, "
                     f"CE90 {c.get('ce90_m')} m, LE90 {c.get('le90_m')} m")
    for lo in info["left_out"]:
        lines.append(f"left out      {lo['name']}: {lo['reason']}")
    for s in info["skipped"]:
        lines.append(f"skipped       {s['name']}: {s['reason']}")
    return "\n".join(lines)
