"""Georeference a pycolmap model in place: gather (model, site) pairs, fit robustly, apply the Sim3.

Three sources of site coordinates (metres, z up):

* camera centres CSV ``image,x,y,z`` (``--georef``; what the simulator writes in ``survey/gt/centres.csv``);
* ground control points CSV ``name,x,y,z`` with a pixel observations CSV ``image,gcp,u,v``
  (``--georef GCPS --gcp-observations OBS``), or OpenDroneMap's ``gcp_list.txt``; each GCP is
  triangulated in the model from >= 2 images;
* EXIF GPS (``--gps``): a topocentric East-North-Up CRS about the GPS centroid, or UTM (``--utm``, the
  zone from the grid's rule) or any projected ``--crs``, minus a rounded origin.

CSV coordinates are plain site metres (CRS ``local``) unless ``--crs`` names their CRS; an ODM list names
its own in its header line. The site frame is then that CRS minus a rounded float64 origin (a geographic
CRS gives a topocentric frame); every conversion is pyproj's (:mod:`edgeagent.survey.crs`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from edgeagent.errors import BadInputError, SurveyError
from edgeagent.survey.crs import (
    crs_label,
    frame_crs,
    frame_fields,
    geodetic_to,
    parse_crs,
    rounded_origin,
    topocentric_crs,
    transform,
    utm_epsg,
)
from edgeagent.survey.exif import read_exif
from edgeagent.survey.georef import (
    SimilarityFit,
    collinearity,
    is_odm_gcp_list,
    read_centres_csv,
    read_gcp_csv,
    read_gcp_observations_csv,
    read_odm_gcp_list,
    robust_similarity,
    triangulate_rays,
    upright_similarity,
)
from edgeagent.survey.gps_quality import DEFAULT_GPS_STD, GATE, altitude_drift, check_steps, classify_fixes

__all__ = ["georeference_model", "DEFAULT_THRESHOLDS", "apply_sim3", "prior_bundle_adjust", "check_point_errors",
           "site_frame_for", "into_frame"]

#: method -> (RANSAC inlier distance, largest accepted median residual), site metres.
DEFAULT_THRESHOLDS = {"centres": (1.0, 0.5), "gcp": (0.5, 0.25), "gps": (15.0, 10.0)}
#: Below this ratio of singular values the items are treated as collinear (upright 4-DOF fit).
COLLINEAR_RATIO = 0.12
#: Default of ``--min-georef-inliers``: below this fraction of the items supporting the fit the build
#: fails (a wrong CSV can still fit 3 items by chance; GPS bad in most photos is no site frame).
MIN_INLIER_FRACTION = 0.6
#: Between ``--min-georef-inliers`` and this fraction the build succeeds with a loud warning.
WARN_INLIER_FRACTION = 0.9
#: 1-sigma (horizontal, vertical metres) of ``--georef`` camera centres as position priors: surveyed
#: centres (the simulator's exact ones, or a total station's) are good to centimetres.
CENTRES_STD = (0.02, 0.02)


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


def site_frame_for(xyz: np.ndarray, crs: Any) -> tuple[np.ndarray, dict[str, Any]]:
    """Items at ``xyz`` (N,3) in ``crs`` define the site frame: ``(site coordinates (N,3) metres, frame
    fields)``. No CRS: the coordinates are site metres already; a projected CRS: minus the rounded mean
    (float64 origin); a geographic one (x = longitude, y = latitude degrees, z = ellipsoidal height):
    a topocentric ENU CRS about the mean, origin 0."""
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    if crs is None:
        return xyz.copy(), frame_fields(None, np.zeros(3))
    if crs.is_geographic:
        lla = xyz[:, [1, 0, 2]]
        origin_lla = lla.mean(axis=0)
        topo = topocentric_crs(*origin_lla)
        return geodetic_to(topo, lla), frame_fields(topo, np.zeros(3)) | {"origin_lla": origin_lla.tolist()}
    origin = rounded_origin(xyz)
    return xyz - origin, frame_fields(crs, origin)


def into_frame(xyz: np.ndarray, crs: Any, frame: dict[str, Any], what: str) -> np.ndarray:
    """Coordinates ``xyz`` (N,3) in ``crs`` (None: site metres) -> the site frame ``frame`` (its CRS minus
    its origin), converted by pyproj when the CRSs differ. Raises :class:`BadInputError` naming ``what``
    when one side has a CRS and the other none (plain site metres cannot be converted)."""
    target = frame_crs(frame)
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    if (crs is None) != (target is None):
        raise BadInputError(f"{what}: coordinates in {crs_label(crs)} but the site frame is {crs_label(target)}; "
                            f"give both in a CRS (--crs) or both in plain site metres")
    if crs is None:
        return xyz.copy()
    return transform(xyz, crs, target) - np.asarray(frame["origin"], np.float64)


def _gps_pairs(
    rec: Any, images: Path, utm: bool, std: tuple[float, float] | None, crs: Any = None
) -> tuple[list[str], np.ndarray, np.ndarray, dict, np.ndarray]:
    """Registered images with EXIF GPS in capture order (EXIF DateTimeOriginal, then the name): names,
    model centres, site positions, the
    frame fields and the (N,2) 1-sigma per fix (``std`` for all, else the EXIF/XMP accuracy tags, else
    :data:`~edgeagent.survey.gps_quality.DEFAULT_GPS_STD`). The site frame: ``crs`` (projected) or the
    UTM zone of the GPS centroid (``utm``) minus a rounded origin, else a topocentric ENU CRS about the
    centroid."""
    centres = _centres(rec)
    names, src, lla, sd = [], [], [], []
    infos = {n: read_exif(images / n) for n in centres}
    bad = [(n, problem) for n in sorted(infos) if (problem := infos[n].gps_problem())]
    if bad:
        raise BadInputError(f"{images}: {len(bad)} image(s) with EXIF GPS out of range: "
                            + "; ".join(f"{images / n}: {why}" for n, why in bad[:5]))
    order = sorted(centres, key=lambda n: (infos[n].datetime_original is None, infos[n].datetime_original or "", n))
    for n in order:
        c, info = centres[n], infos[n]
        if info.has_gps:
            names.append(n)
            src.append(c)
            lla.append([info.latitude, info.longitude, info.altitude if info.altitude is not None else 0.0])
            sd.append(std or (info.gps_std_xy or DEFAULT_GPS_STD[0], info.gps_std_z or DEFAULT_GPS_STD[1]))
    if len(names) < 3:
        raise BadInputError(
            f"{images}: --gps needs EXIF GPS in at least 3 registered images, {len(names)} have it"
        )
    lla = np.asarray(lla)
    origin_lla = lla.mean(axis=0)
    if crs is None and utm:
        crs = parse_crs(f"EPSG:{utm_epsg(origin_lla[0], origin_lla[1])}")
    if crs is not None:
        if crs.is_geographic:
            raise BadInputError(f"--crs {crs_label(crs)}: with --gps the site frame needs a projected CRS (metres); "
                                f"leave --crs out for a topocentric ENU frame")
        en = geodetic_to(crs, lla)
        origin = rounded_origin(en)
        dst = en - origin
        frame = frame_fields(crs, origin)
    else:
        topo = topocentric_crs(*origin_lla)
        dst = geodetic_to(topo, lla)
        frame = frame_fields(topo, np.zeros(3))
    frame["origin_lla"] = origin_lla.tolist()
    return names, np.asarray(src), dst, frame, np.asarray(sd, dtype=np.float64)


def _load_gcps(opts: Any, frame: dict | None) -> tuple[dict[str, np.ndarray], list, str, dict | None]:
    """GCP site positions and pixel observations: the CSV pair (``--georef`` name,x,y,z in site metres, or
    in ``--crs`` + ``--gcp-observations`` image,gcp,u,v) or OpenDroneMap's ``gcp_list.txt`` as
    ``--gcp-observations`` (its header line names the CRS; a ``--crs`` given too must be the same).

    ``frame`` is the site frame fixed by another source (GPS, camera centres), or None when the GCPs
    define it (:func:`site_frame_for`). Returns ``(positions, observations, source, frame the GCPs
    define or None)``.
    """
    obs_path = Path(opts.gcp_observations)
    # With --gps, --crs names the site frame's CRS, not the GCPs'.
    crs = None if getattr(opts, "gps", False) else parse_crs(getattr(opts, "crs", None), "--crs")
    if not is_odm_gcp_list(obs_path):
        if not opts.georef or getattr(opts, "gps", False):
            raise BadInputError(f"{obs_path}: an image,gcp,u,v CSV needs --georef GCPS.csv (name,x,y,z) and no --gps; "
                                f"OpenDroneMap's gcp_list.txt carries its own positions")
        raw = read_gcp_csv(opts.georef)
        obs = read_gcp_observations_csv(obs_path)
        source = str(opts.georef)
    else:
        header, rows = read_odm_gcp_list(obs_path)
        own_crs = parse_crs(header, f"{obs_path}: CRS line")
        if crs is not None and own_crs != crs:
            raise BadInputError(f"{obs_path}: the GCP list is in {crs_label(own_crs)} (its header {header!r}) "
                                f"but --crs is {crs_label(crs)}; leave --crs out or make them agree")
        crs = own_crs
        raw, obs = {}, []
        for x, y, z, u, v, image, gcp in rows:
            raw.setdefault(gcp, np.array([x, y, z]))
            obs.append((image, gcp, u, v))
        source = str(obs_path)
    names = sorted(raw)
    xyz = np.array([raw[n] for n in names]).reshape(-1, 3)
    own: dict | None = None
    if frame is None:
        site, own = site_frame_for(xyz, crs)
    else:
        site = into_frame(xyz, crs, frame, source)
    return dict(zip(names, site, strict=True)), obs, source, own


def _triangulate_gcps(
    rec: Any, gcps: dict[str, np.ndarray], obs: list, source: str, only: set[str] | None = None
) -> tuple[list[str], np.ndarray, np.ndarray, list[str]]:
    """Each GCP (of ``only``, default all) seen in >= 2 registered images triangulated in ``rec``'s frame:
    names, triangulated (N,3) model coordinates, known (N,3) site positions, notes."""
    by_name = {rec.image(i).name: rec.image(i) for i in rec.reg_image_ids()}
    rays: dict[str, tuple[list, list]] = {}
    notes = []
    for image, gcp, u, v in obs:
        if only is not None and gcp not in only:
            continue
        im = _lookup(by_name, image)
        if im is None:
            notes.append(f"{source}: image {image} is not registered, its observation of {gcp} is unused")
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
            raise BadInputError(f"{source}: GCP {gcp!r} has no position")
        if len(poses) < 2:
            notes.append(f"GCP {gcp}: seen in {len(poses)} registered image(s), needs 2")
            continue
        names.append(gcp)
        src.append(triangulate_rays(poses, dirs))
        dst.append(gcps[gcp])
    return names, np.asarray(src).reshape(-1, 3), np.asarray(dst).reshape(-1, 3), notes


#: NSSDA (FGDC-STD-007.3-1998) 90 % factors from the RMSEs: CE90 = 2.1460 RMSE_x (RMSE_x = RMSE_y) =
#: 1.5175 RMSE_r; LE90 = 1.6449 RMSE_z.
CE90_FACTOR, LE90_FACTOR = 2.1460 / np.sqrt(2.0), 1.6449


def check_point_errors(names: list[str], measured: np.ndarray, known: np.ndarray) -> dict[str, Any]:
    """Check-point accuracy (site metres): per point dx, dy, dz (measured - known), RMSE X, Y, XY
    (horizontal radial), Z, and CE90 / LE90 both by the NSSDA factors and as the empirical 90th
    percentiles of the horizontal and absolute vertical errors."""
    d = np.asarray(measured, dtype=np.float64) - np.asarray(known, dtype=np.float64)
    if not len(d):
        return {"count": 0}
    h = np.hypot(d[:, 0], d[:, 1])
    rmse = lambda a: round(float(np.sqrt(np.mean(a**2))), 4)  # noqa: E731
    rmse_xy, rmse_z = rmse(h), rmse(d[:, 2])
    return {
        "count": len(d),
        "rmse_x_m": rmse(d[:, 0]), "rmse_y_m": rmse(d[:, 1]), "rmse_xy_m": rmse_xy, "rmse_z_m": rmse_z,
        "ce90_m": round(CE90_FACTOR * rmse_xy, 4), "le90_m": round(LE90_FACTOR * rmse_z, 4),
        "ce90_empirical_m": round(float(np.percentile(h, 90)), 4),
        "le90_empirical_m": round(float(np.percentile(np.abs(d[:, 2]), 90)), 4),
        "points": {n: [round(float(v), 4) for v in row] for n, row in zip(names, d, strict=True)},
    }  # fmt: skip


def prior_bundle_adjust(
    rec: Any, names: list[str], positions: np.ndarray, std: np.ndarray, *, refine_intrinsics: bool = True,
    refine_principal_point: bool = False,
) -> dict[str, Any]:
    """Bundle adjustment of ``rec`` (already in the site frame) with position priors on the camera centres.

    ``positions`` (N,3) site metres for the images ``names`` and ``std`` (N,2) their horizontal and
    vertical 1-sigma (metres): each centre is pulled towards its prior with weight 1/sigma^2 next to the
    reprojection errors, so the model cannot bend away from the flight (pycolmap's pose-prior bundle
    adjuster, Gaussian prior loss: rejected fixes are never given). Intrinsics are refined as in mapping
    unless ``refine_intrinsics`` is False (known, fixed intrinsics).
    Returns the solver's summary fields (cost before/after, termination).
    """
    import pycolmap

    priors = []
    for n, x, sd in zip(names, positions, std, strict=True):
        im = rec.find_image_with_name(n)
        if im is None:
            continue
        pp = pycolmap.PosePrior()
        pp.corr_data_id = im.data_id
        pp.position = np.asarray(x, dtype=np.float64)
        pp.position_covariance = np.diag([sd[0] ** 2, sd[0] ** 2, sd[1] ** 2])
        pp.coordinate_system = pycolmap.PosePriorCoordinateSystem.CARTESIAN
        priors.append(pp)
    cfg = pycolmap.BundleAdjustmentConfig()
    for i in rec.reg_image_ids():
        cfg.add_image(i)
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = opts.refine_extra_params = refine_intrinsics
    opts.refine_principal_point = refine_principal_point and refine_intrinsics
    popts = pycolmap.PosePriorBundleAdjustmentOptions()
    try:
        summary = pycolmap.create_pose_prior_bundle_adjuster(opts, popts, cfg, priors, rec).solve()
    except Exception as exc:  # pycolmap raises plain RuntimeErrors
        raise SurveyError(f"bundle adjustment with position priors failed ({exc})") from exc
    out = {"priors": len(priors)}
    for key in ("initial_cost", "final_cost", "termination_type"):
        v = getattr(summary, key, None)
        if v is not None:
            out[key] = v if isinstance(v, int | float) else str(v)
    return out


def _robust_fit(method: str, src: np.ndarray, dst: np.ndarray, rec: Any, thr: float, seed: int, say: Any) -> SimilarityFit:
    if collinearity(dst) < COLLINEAR_RATIO and method != "gcp":
        say(f"survey: the {method} positions are nearly collinear: upright 4-DOF fit (photos assumed level)")
        return upright_similarity(src, dst, _up_in_model(rec), thr, seed=seed)
    return robust_similarity(src, dst, thr, seed=seed)


def _refit(fit: SimilarityFit, src: np.ndarray, dst: np.ndarray, inl: np.ndarray, rec: Any) -> SimilarityFit:
    """The same kind of fit on the inlier mask ``inl`` (no RANSAC: the mask is decided)."""
    from edgeagent.geometry import apply_transform, umeyama

    if inl.sum() < 3:
        return fit
    if fit.kind == "upright":
        m = upright_similarity(src[inl], dst[inl], _up_in_model(rec), 1e9).matrix
    else:
        m = umeyama(src[inl], dst[inl])
    res = np.linalg.norm(apply_transform(m, src) - dst, axis=1)
    return SimilarityFit(matrix=m, inliers=inl, residuals=res, kind=fit.kind, notes=fit.notes)


def _gps_fit(names, src, dst, std, rec, thr, seed, say) -> tuple[SimilarityFit, dict[str, str], dict]:
    """RANSAC start, then the GPS quality checks decide the inliers (stale fixes, jumps, disagreement
    beyond :data:`GATE` sigma), refitted until the set is stable; returns the fit, the rejected fixes with
    reasons and the quality record."""
    from edgeagent.geometry import apply_transform

    steps = check_steps(names, dst, src, float(np.median(std[:, 0])))
    for n, k in steps.stale.items():
        say(f"survey: GPS check: {n} repeats the fix of {k} (stale fix)")
    for j in steps.jump_steps:
        g, m = steps.steps[j - 1]
        say(f"survey: GPS check: step {names[j - 1]} -> {names[j]} is {g:.1f} m by GPS, {m:.1f} m in the reconstruction")
    fit = _robust_fit("gps", src, dst, rec, thr, seed, say)
    inl = fit.inliers & np.array([n not in steps.stale for n in names])
    fit = _refit(fit, src, dst, inl, rec)
    reasons: dict[str, str] = {}
    for _ in range(5):
        fitted = apply_transform(fit.matrix, src)
        new, reasons = classify_fixes(names, dst, fitted, std, steps)
        if new.sum() < 3 or np.array_equal(new, fit.inliers):
            break
        fit = _refit(fit, src, dst, new, rec)
    fitted = apply_transform(fit.matrix, src)
    drift = altitude_drift(dst, fitted, fit.inliers)
    quality = {
        "median_step_m": round(steps.median_step_m, 3),
        "scale_from_steps": round(steps.scale, 6),
        "stale_fixes": dict(steps.stale),
        "jump_steps": [[names[j - 1], names[j], round(float(steps.steps[j - 1, 0]), 2),
                        round(float(steps.steps[j - 1, 1]), 2)] for j in steps.jump_steps],
        "altitude_drift_m": round(drift, 3),
        "gate_sigma": GATE,
        "std_m": [round(float(np.median(std[:, 0])), 3), round(float(np.median(std[:, 1])), 3)],
    }
    if abs(drift) > 2 * float(np.median(std[:, 1])):
        say(f"survey: warning: GPS altitude drifts {drift:+.1f} m against the reconstruction over the flight "
            f"(a similarity absorbs part of a drift as tilt: check the height with GCPs)")
    return fit, reasons, quality


def _stats(res: np.ndarray) -> dict[str, float]:
    if not len(res):
        return {"median_m": None, "max_m": None, "rmse_m": None}
    return {"median_m": round(float(np.median(res)), 4), "max_m": round(float(np.max(res)), 4),
            "rmse_m": round(float(np.sqrt(np.mean(res**2))), 4)}


def georeference_model(rec: Any, images: Path, opts: Any, *, progress: Any = None) -> tuple[dict, dict]:
    """Fit and apply model -> site; returns ``(georeference manifest entry, frame fields)``.

    ``opts`` carries ``georef``, ``gcp_observations``, ``gps``, ``utm``, ``ransac_threshold_m``,
    ``max_median_residual_m``, ``min_georef_inliers``, ``gps_std`` and ``position_priors`` (see
    :class:`edgeagent.survey.build.BuildOptions`). Without any source the model keeps COLMAP's arbitrary
    frame and scale (method ``none``). With GPS the fixes are checked first (:mod:`edgeagent.survey.gps_quality`)
    and every rejected one is named with its reason; GPS and camera centres then enter a bundle adjustment
    as position priors (:func:`prior_bundle_adjust`), the similarity being only its start. Residuals
    (site metres) are reported for the inliers and for all items. Raises :class:`BadInputError` when
    fewer than 3 usable items remain and :class:`SurveyError` when fewer than ``min_georef_inliers`` of
    the items support the fit or the inlier median exceeds the limit (``rec`` is then left untouched).
    """
    say = progress.info if progress else (lambda s: None)
    notes: list[str] = []
    frame: dict[str, Any] = frame_fields(None, np.zeros(3))
    std = None
    check_names = set(getattr(opts, "check_points", ()) or ())
    gcps: dict[str, np.ndarray] = {}
    gcp_obs: list = []
    gcp_source = ""
    gcp_fit = not opts.gps and bool(opts.gcp_observations) and (bool(opts.georef) or is_odm_gcp_list(opts.gcp_observations))
    crs = parse_crs(getattr(opts, "crs", None), "--crs")
    if opts.gps:
        method = "gps"
        names, src, dst, frame, std = _gps_pairs(rec, images, opts.utm, getattr(opts, "gps_std", None), crs)
        source = str(images)
    elif gcp_fit:
        method = "gcp"
        gcps, gcp_obs, gcp_source, own = _load_gcps(opts, None)
        frame = own or frame
        unknown = check_names - set(gcps)
        if unknown:
            raise BadInputError(f"--check-points: {', '.join(sorted(unknown))} not in {gcp_source}")
        control = set(gcps) - check_names
        names, src, dst, notes = _triangulate_gcps(rec, gcps, gcp_obs, gcp_source, control)
        source = gcp_source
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
        src = np.asarray(src).reshape(-1, 3)
        dst, frame = site_frame_for(np.asarray(dst).reshape(-1, 3), crs)
        source = str(opts.georef)
        std = np.tile(np.asarray(CENTRES_STD, dtype=np.float64), (len(names), 1))
    else:
        if crs is not None:
            raise BadInputError(f"--crs {crs_label(crs)}: names the CRS of --georef / GCP coordinates, and none is given")
        say("survey: warning: not georeferenced (no --georef/--gps): the bundle's frame and scale are arbitrary")
        return {"method": "none", "residuals": None}, frame
    if opts.gcp_observations and method != "gcp":
        # GCPs beside another georeference: every one is a check point the fit never sees.
        gcps, gcp_obs, gcp_source, _ = _load_gcps(opts, frame)
        check_names = set(gcps)
    for note in notes:
        say(f"survey: {note}")
    what = {"centres": "camera centres", "gcp": "ground control points", "gps": "GPS positions"}[method]
    if len(names) < 3:
        raise BadInputError(
            f"{source}: {len(names)} usable {what} for the registered images, at least 3 are needed"
        )
    thr, max_med = DEFAULT_THRESHOLDS[method]
    if method == "gps":
        # RANSAC only starts the fit: wide enough for the GPS error of every good fix.
        thr = GATE * float(np.median(np.hypot(np.sqrt(2) * std[:, 0], std[:, 1])))
    thr = opts.ransac_threshold_m or thr
    max_med = opts.max_median_residual_m or max_med
    min_frac = getattr(opts, "min_georef_inliers", None) or MIN_INLIER_FRACTION
    quality: dict[str, Any] = {}
    if method == "gps":
        fit, rejected, quality = _gps_fit(names, src, dst, std, rec, thr, opts.seed, say)
    else:
        fit = _robust_fit(method, src, dst, rec, thr, opts.seed, say)
        rejected = {n: f"disagrees with the fit: {r:.3f} m > {thr:g} m" for n, r, i in
                    zip(names, fit.residuals, fit.inliers, strict=True) if not i}
    n_in = int(fit.inliers.sum())
    frac = n_in / len(names)
    need = max(3, int(np.ceil(min_frac * len(names))))
    listed = "; ".join(f"{n}: {r}" for n, r in rejected.items())
    if n_in < need:
        raise SurveyError(
            f"{source}: only {n_in} of {len(names)} {what} agree within {thr:.3g} m with one similarity "
            f"({frac:.0%}), {need} (--min-georef-inliers {min_frac:g}) are needed; rejected: {listed}"
        )
    if fit.median > max_med:
        raise SurveyError(
            f"{source}: georeference residuals too large (inlier median {fit.median:.3f} m > {max_med} m): wrong "
            f"CSV, wrong image names or a bad reconstruction"
        )
    fit_residuals = {"inliers": _stats(fit.residuals[fit.inliers]), "all": _stats(fit.residuals)}
    apply_sim3(rec, fit.matrix)
    ba: dict[str, Any] | None = None
    if std is not None and getattr(opts, "position_priors", True):
        inl_names = [n for n, i in zip(names, fit.inliers, strict=True) if i]
        fixed = bool(getattr(opts, "intrinsics", None)) and getattr(opts, "intrinsics_fixed", True)
        ba = prior_bundle_adjust(rec, inl_names, dst[fit.inliers], std[fit.inliers], refine_intrinsics=not fixed,
                                 refine_principal_point=getattr(opts, "refine_principal_point", False))
    # Final residuals: the centres (or triangulated GCPs) of the adjusted model against their positions.
    diff = None
    if method == "gcp":
        final = fit.residuals
    else:
        now = _centres(rec)
        diff = np.array([now[n] for n in names]) - dst
        final = np.linalg.norm(diff, axis=1)
    items = {}
    for k, (n, r, i) in enumerate(zip(names, final, fit.inliers, strict=True)):
        it: dict[str, Any] = {"residual_m": round(float(r), 4), "inlier": bool(i)}
        if diff is not None:
            it["residual_h_m"] = round(float(np.hypot(diff[k, 0], diff[k, 1])), 4)
            it["residual_z_m"] = round(float(-diff[k, 2]), 4)
        if n in rejected:
            it["rejected"] = rejected[n]
        items[n] = it
    scale = float(np.cbrt(np.linalg.det(fit.matrix[:3, :3])))
    inl_stats = _stats(final[fit.inliers])
    entry = {
        "method": method,
        "source": source,
        "fit": fit.kind,
        "items_used": len(names),
        "inliers": n_in,
        "inlier_fraction": round(frac, 4),
        "rejected": rejected,
        "ransac_threshold_m": thr,
        "min_georef_inliers": min_frac,
        "scale": scale,
        "model_to_site": fit.matrix.tolist(),
        "residuals": {"median_m": inl_stats["median_m"], "max_m": inl_stats["max_m"], "rmse_m": inl_stats["rmse_m"],
                      "all": _stats(final)},
        "similarity_residuals": fit_residuals,
        "position_priors": ba,
        "items": items,
    }
    if quality:
        entry["gps_quality"] = quality
    if check_names and gcps:
        c_names, c_xyz, c_known, c_notes = _triangulate_gcps(rec, gcps, gcp_obs, gcp_source, check_names)
        for note in c_notes:
            say(f"survey: check points: {note}")
        entry["check_points"] = check_point_errors(c_names, c_xyz, c_known) | {"source": gcp_source}
    say(
        f"survey: georeference {method} ({fit.kind}{', position priors in BA' if ba else ''}): {n_in}/{len(names)} "
        f"{what} support it; residual inliers median {inl_stats['median_m']:.3f} m, max {inl_stats['max_m']:.3f} m; "
        f"all {entry['residuals']['all']['median_m']:.3f} m, max {entry['residuals']['all']['max_m']:.3f} m"
    )
    for n, it in items.items():
        say(f"    {n:<32} {it['residual_m']:8.3f} m{'' if it['inlier'] else '  REJECTED: ' + it.get('rejected', '')}")
    c = entry.get("check_points")
    if c and c.get("count"):
        say(f"survey: check points ({c['count']}, never in the fit): RMSE XY {c['rmse_xy_m']:.3f} m, Z {c['rmse_z_m']:.3f} m, "
            f"CE90 {c['ce90_m']:.3f} m, LE90 {c['le90_m']:.3f} m")
    if frac < WARN_INLIER_FRACTION:
        say(f"survey: WARNING: only {n_in} of {len(names)} {what} ({frac:.0%}) support the georeference; "
            f"rejected: {listed}")
    return entry, frame
