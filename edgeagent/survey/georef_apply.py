"""Georeference a pycolmap model in place: gather (model, site) pairs, fit robustly, apply the Sim3.

Three sources of site coordinates (metres, z up):

* camera centres CSV ``image,x,y,z`` (``--georef``; what the simulator writes in ``survey/gt/centres.csv``);
* ground control points CSV ``name,x,y,z`` with a pixel observations CSV ``image,gcp,u,v``
  (``--georef GCPS --gcp-observations OBS``); each GCP is triangulated in the model from >= 2 images;
* EXIF GPS (``--gps``): local ENU about the GPS centroid, or UTM minus a rounded origin (``--utm``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from edgeagent.errors import BadInputError, SurveyError
from edgeagent.survey.exif import read_exif
from edgeagent.survey.georef import (
    SimilarityFit,
    collinearity,
    lla_to_enu,
    lla_to_utm,
    read_centres_csv,
    read_gcp_csv,
    read_gcp_observations_csv,
    robust_similarity,
    triangulate_rays,
    upright_similarity,
    utm_epsg,
)

__all__ = ["georeference_model", "DEFAULT_THRESHOLDS", "apply_sim3"]

#: method -> (RANSAC inlier distance, largest accepted median residual), site metres.
DEFAULT_THRESHOLDS = {"centres": (1.0, 0.5), "gcp": (0.5, 0.25), "gps": (15.0, 10.0)}
#: Below this ratio of singular values the items are treated as collinear (upright 4-DOF fit).
COLLINEAR_RATIO = 0.12
#: At least this fraction of the items must be inliers: a wrong CSV can still fit 3 items by chance.
MIN_INLIER_FRACTION = 0.5


def _lookup(table: dict[str, Any], name: str) -> Any:
    """CSV rows may name an image with or without folder/suffix."""
    if name in table:
        return table[name]
    p = Path(name)
    for key in (p.name, p.stem, p.with_suffix("").as_posix()):
        if key in table:
            return table[key]
    return None


def _centres(rec: Any) -> dict[str, np.ndarray]:
    return {rec.image(i).name: np.asarray(rec.image(i).projection_center(), dtype=np.float64) for i in rec.reg_image_ids()}


def _up_in_model(rec: Any) -> np.ndarray:
    """Site +z in model coordinates, assuming upright photos: minus the mean image-down (+y) direction."""
    downs = []
    for i in rec.reg_image_ids():
        r = np.asarray(rec.image(i).cam_from_world().rotation.matrix())
        downs.append(r.T @ np.array([0.0, 1.0, 0.0]))
    d = np.mean(downs, axis=0)
    return -d / np.linalg.norm(d)


def apply_sim3(rec: Any, matrix: np.ndarray) -> None:
    """Transform a pycolmap model in place by the 4x4 similarity ``matrix`` (new world = s R old + t)."""
    import pycolmap

    rec.transform(pycolmap.Sim3d(np.asarray(matrix, dtype=np.float64)[:3, :4]))


def _gps_pairs(rec: Any, images: Path, utm: bool) -> tuple[list[str], np.ndarray, np.ndarray, dict]:
    centres = _centres(rec)
    names, src, lla = [], [], []
    for n, c in sorted(centres.items()):
        info = read_exif(images / n)
        if info.has_gps:
            names.append(n)
            src.append(c)
            lla.append([info.latitude, info.longitude, info.altitude if info.altitude is not None else 0.0])
    if len(names) < 3:
        raise BadInputError(
            f"{images}: --gps needs EXIF GPS in at least 3 registered images, {len(names)} have it"
        )
    lla = np.asarray(lla)
    origin_lla = lla.mean(axis=0)
    if utm:
        epsg = utm_epsg(origin_lla[0], origin_lla[1])
        en = lla_to_utm(lla, epsg)
        origin = np.round(en.mean(axis=0))
        dst = en - origin
        frame = {"crs": f"EPSG:{epsg}", "origin": origin.tolist()}
    else:
        dst = lla_to_enu(lla, origin_lla)
        frame = {"crs": "local", "origin": [0.0, 0.0, 0.0]}
    frame["origin_lla"] = origin_lla.tolist()
    return names, np.asarray(src), dst, frame


def _gcp_pairs(rec: Any, gcp_csv: Path, obs_csv: Path) -> tuple[list[str], np.ndarray, np.ndarray, list[str]]:
    gcps = read_gcp_csv(gcp_csv)
    obs = read_gcp_observations_csv(obs_csv)
    by_name = {rec.image(i).name: rec.image(i) for i in rec.reg_image_ids()}
    rays: dict[str, tuple[list, list]] = {}
    notes = []
    for image, gcp, u, v in obs:
        im = _lookup(by_name, image)
        if im is None:
            notes.append(f"{obs_csv}: image {image} is not registered, its observation of {gcp} is unused")
            continue
        cam = rec.camera(im.camera_id)
        # Observations are in pixel-centre convention; COLMAP's image plane starts at the pixel corner.
        xy = cam.cam_from_img(np.array([u + 0.5, v + 0.5]))
        if xy is None:
            continue
        poses, dirs = rays.setdefault(gcp, ([], []))
        poses.append(np.asarray(im.cam_from_world().matrix()))
        dirs.append(np.array([xy[0], xy[1], 1.0]))
    names, src, dst = [], [], []
    for gcp, (poses, dirs) in sorted(rays.items()):
        if gcp not in gcps:
            raise BadInputError(f"{obs_csv}: GCP {gcp!r} is not in {gcp_csv}")
        if len(poses) < 2:
            notes.append(f"GCP {gcp}: seen in {len(poses)} registered image(s), needs 2")
            continue
        names.append(gcp)
        src.append(triangulate_rays(poses, dirs))
        dst.append(gcps[gcp])
    return names, np.asarray(src).reshape(-1, 3), np.asarray(dst).reshape(-1, 3), notes


def georeference_model(rec: Any, images: Path, opts: Any, *, progress: Any = None) -> tuple[dict, dict]:
    """Fit and apply model -> site; returns ``(georeference manifest entry, frame fields)``.

    ``opts`` carries ``georef``, ``gcp_observations``, ``gps``, ``utm``, ``ransac_threshold_m`` and
    ``max_median_residual_m`` (see :class:`edgeagent.survey.build.BuildOptions`). Without any source the
    model keeps COLMAP's arbitrary frame and scale (method ``none``). Raises :class:`BadInputError`
    when fewer than 3 usable items remain and :class:`SurveyError` when the residuals are too large.
    """
    say = progress.info if progress else (lambda s: None)
    notes: list[str] = []
    frame: dict[str, Any] = {"crs": "local", "origin": [0.0, 0.0, 0.0]}
    if opts.gps:
        method = "gps"
        names, src, dst, frame = _gps_pairs(rec, images, opts.utm)
        source = str(images)
    elif opts.georef and opts.gcp_observations:
        method = "gcp"
        names, src, dst, notes = _gcp_pairs(rec, Path(opts.georef), Path(opts.gcp_observations))
        source = str(opts.georef)
    elif opts.georef:
        method = "centres"
        table = read_centres_csv(opts.georef)
        names, src, dst = [], [], []
        for n, c in sorted(_centres(rec).items()):
            x = _lookup(table, n)
            if x is not None:
                names.append(n)
                src.append(c)
                dst.append(x)
        src, dst = np.asarray(src).reshape(-1, 3), np.asarray(dst).reshape(-1, 3)
        source = str(opts.georef)
    else:
        say("survey: warning: not georeferenced (no --georef/--gps): the bundle's frame and scale are arbitrary")
        return {"method": "none", "residuals": None}, frame
    for note in notes:
        say(f"survey: {note}")
    what = {"centres": "camera centres", "gcp": "ground control points", "gps": "GPS positions"}[method]
    if len(names) < 3:
        raise BadInputError(
            f"{source}: {len(names)} usable {what} for the registered images, at least 3 are needed"
        )
    thr, max_med = DEFAULT_THRESHOLDS[method]
    thr = opts.ransac_threshold_m or thr
    max_med = opts.max_median_residual_m or max_med
    if collinearity(dst) < COLLINEAR_RATIO and method != "gcp":
        fit: SimilarityFit = upright_similarity(src, dst, _up_in_model(rec), thr, seed=opts.seed)
        say(f"survey: {what} are nearly collinear: upright 4-DOF fit (photos assumed level)")
    else:
        fit = robust_similarity(src, dst, thr, seed=opts.seed)
    n_in = int(fit.inliers.sum())
    items = {
        n: {"residual_m": round(float(r), 4), "inlier": bool(i)}
        for n, r, i in zip(names, fit.residuals, fit.inliers, strict=True)
    }
    scale = float(np.cbrt(np.linalg.det(fit.matrix[:3, :3])))
    entry = {
        "method": method,
        "source": source,
        "fit": fit.kind,
        "items_used": len(names),
        "inliers": n_in,
        "ransac_threshold_m": thr,
        "scale": scale,
        "model_to_site": fit.matrix.tolist(),
        "residuals": {"median_m": round(fit.median, 4), "max_m": round(fit.max, 4)},
        "items": items,
    }
    say(
        f"survey: georeference {method} ({fit.kind}): {n_in}/{len(names)} inliers, residual median "
        f"{fit.median:.3f} m, max {fit.max:.3f} m"
    )
    for n, it in items.items():
        say(f"    {n:<32} {it['residual_m']:8.3f} m{'' if it['inlier'] else '  (outlier)'}")
    need = max(3, int(np.ceil(MIN_INLIER_FRACTION * len(names))))
    if n_in < need:
        raise SurveyError(
            f"{source}: only {n_in} of {len(names)} {what} agree within {thr} m with one similarity, {need} are "
            f"needed (wrong CSV or image names?)"
        )
    if fit.median > max_med:
        raise SurveyError(
            f"{source}: georeference residuals too large (median {fit.median:.3f} m > {max_med} m): wrong CSV, "
            f"wrong image names or a bad reconstruction"
        )
    apply_sim3(rec, fit.matrix)
    return entry, frame
