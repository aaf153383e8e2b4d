"""edgeagent survey: UAV photos to a georeferenced reference bundle."""

from __future__ import annotations

import argparse

from edgeagent.commands._common import add_json, print_json, say

HELP = "build, import, describe or inspect the reference bundle (the UAV survey)"


def _georef_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--georef", metavar="FILE",
        help="CSV of camera centres (image,x,y,z, site metres) or, with --gcp-observations, of ground control points (name,x,y,z)",
    )
    p.add_argument("--gcp-observations", metavar="FILE",
                   help="CSV image,gcp,u,v of GCP pixel observations, or OpenDroneMap's gcp_list.txt (positions included)")
    p.add_argument("--crs", metavar="CRS",
                   help="CRS of the --georef / GCP coordinates (EPSG:nnnn, WKT, PROJ string or a .prj/.wkt file; "
                        "default: plain site metres); with --gps the projected CRS of the site frame; with "
                        "import and no --georef, the CRS the model is already in (or ODM's "
                        "odm_georeferencing_model_geo.txt)")
    p.add_argument("--check-points", metavar="NAMES",
                   help="comma-separated GCP names kept out of the fit and reported as check points "
                        "(with --gps every GCP is one)")
    p.add_argument("--ransac-threshold", type=float, metavar="M", help="georeference inlier distance (site metres)")
    p.add_argument("--max-residual", type=float, metavar="M", help="largest accepted inlier median georeference residual (m)")
    p.add_argument("--min-georef-inliers", type=float, default=0.6, metavar="FRACTION",
                   help="fail unless this fraction of the georeference items support the fit; warn below 0.9 (0.6)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing REF")
    p.add_argument("--network-size", type=int, default=512, metavar="PX", help="long side of the saved network images (512)")
    p.add_argument("--describe", default="vlad", metavar="METHOD", help="global descriptor method, or 'none' (vlad)")
    add_json(p)


def configure(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="survey_command", metavar="SUBCOMMAND", required=True)
    b = sub.add_parser("build", help="UAV images -> reference bundle (pycolmap SfM)")
    b.add_argument("--images", required=True, metavar="DIR", help="folder of survey photos (searched recursively)")
    b.add_argument("--out", required=True, metavar="REF", help="reference bundle folder to create")
    b.add_argument("--gps", action="store_true", help="georeference from EXIF GPS (a topocentric ENU CRS about the GPS centroid)")
    b.add_argument("--utm", action="store_true", help="with --gps: site frame = WGS 84 UTM (zone from the GPS, Norway/Svalbard exceptions) minus an origin")
    b.add_argument("--gps-std", metavar="XY,Z",
                   help="GPS 1-sigma horizontal,vertical metres (default: EXIF/XMP accuracy tags, else 2,5: a non-RTK drone)")
    b.add_argument("--no-position-priors", action="store_true",
                   help="do not refine the model with the GPS / camera centres as position priors (similarity fit only)")
    b.add_argument("--matcher", choices=("exhaustive", "sequential", "spatial"),
                   help="image pairs to match (default: exhaustive up to 300 images)")
    b.add_argument("--mapper", choices=("auto", "incremental", "global"), default="auto",
                   help="SfM: incremental, global, or auto = incremental then global SfM if it stalls (auto)")
    b.add_argument("--max-features", type=int, default=8192, metavar="N", help="SIFT features per image (8192)")
    b.add_argument("--max-image-size", type=int, default=3200, metavar="PX", help="SIFT on images downscaled to this long side (3200)")
    b.add_argument("--sift-first-octave", type=int, default=None, choices=(-1, 0),
                   help="-1 upsamples first (COLMAP default), 0 is ~5x faster with fewer small features "
                        "(default: -1 up to 2000 px, 0 above: 12-20 MP drone photos)")
    b.add_argument("--threads", type=int, default=2, metavar="N", help="pycolmap threads (2)")
    b.add_argument("--min-registered", type=float, default=0.5, metavar="FRACTION",
                   help="fail unless the largest model registers this fraction of the images (0.5)")
    b.add_argument("--camera-model", default="SIMPLE_RADIAL", metavar="MODEL",
                   help="COLMAP camera model to estimate: SIMPLE_RADIAL (default), OPENCV, PINHOLE, RADIAL, ...")
    b.add_argument("--intrinsics", metavar="FILE",
                   help="known intrinsics: a COLMAP camera line (MODEL W H PARAMS) or an OpenCV calibration YAML")
    b.add_argument("--intrinsics-prior", action="store_true",
                   help="with --intrinsics: refine them from that start instead of keeping them fixed")
    b.add_argument("--refine-principal-point", action="store_true", help="refine the principal point in bundle adjustment")
    b.add_argument("--fresh", action="store_true", help="discard the work folder REF.work/ instead of resuming")
    b.add_argument("--work", metavar="DIR", help="work folder for the pycolmap database (default REF.work/ beside REF)")
    _georef_args(b)
    i = sub.add_parser("import", help="import a COLMAP model made elsewhere (COLMAP, Metashape, ODM)")
    i.add_argument("--colmap", required=True, metavar="SPARSE_DIR", help="COLMAP model folder (.bin or .txt)")
    i.add_argument("--images", required=True, metavar="DIR", help="the model's images (names as in the model)")
    i.add_argument("--out", required=True, metavar="REF", help="reference bundle folder to create")
    _georef_args(i)
    d = sub.add_parser("describe", help="(re)compute the bundle's global descriptors")
    d.add_argument("ref", metavar="REF")
    d.add_argument("--method", default="vlad", help="descriptor method (vlad) or an ONNX descriptor model")
    n = sub.add_parser("info", help="summary of a reference bundle")
    n.add_argument("ref", metavar="REF")
    add_json(n)
    v = sub.add_parser("verify", help="check every file of a bundle against its checksums (exit 2 naming a bad one)")
    v.add_argument("ref", metavar="REF")
    v.add_argument("--seal", action="store_true",
                   help="a bundle made before checksums existed: check its structure, then write checksums.json")
    add_json(v)


def main(args: argparse.Namespace) -> int:
    from pathlib import Path

    cmd = args.survey_command
    if cmd == "info":
        from edgeagent.survey.info import bundle_info, format_info

        info = bundle_info(args.ref)
        if args.json:
            print_json(info)
        else:
            say(format_info(info))
        return 0
    if cmd == "verify":
        from edgeagent.survey.checksums import seal, verify

        report = verify(args.ref, hashes=True)
        if args.seal and not report.sealed:
            seal(args.ref)
            report = verify(args.ref, hashes=True)
        doc = {"ref": str(args.ref), "ok": True, "sealed": report.sealed, "files": report.files,
               "bytes": report.bytes, "notes": report.notes}
        if args.json:
            print_json(doc)
        say(f"survey: {args.ref}: ok, {report.files} files ({report.bytes / 1e6:.1f} MB) match checksums.json"
            if report.sealed else f"survey: {args.ref}: structure ok; " + "; ".join(report.notes))
        return 0
    if cmd == "describe":
        from edgeagent.errors import SurveyError
        from edgeagent.survey.build import describe_bundle

        if not (Path(args.ref) / "reference.json").is_file():
            raise SurveyError(f"{args.ref}: not a reference bundle (no reference.json)")
        result = describe_bundle(Path(args.ref), args.method)
        if result != args.method:
            raise SurveyError(f"{args.ref}: global descriptors not written ({result})")
        say(f"survey: {args.ref}: descriptors ({args.method}) written")
        return 0
    from edgeagent.survey.build import BuildOptions

    common = dict(
        georef=args.georef,
        gcp_observations=args.gcp_observations,
        crs=args.crs,
        overwrite=args.overwrite,
        network_size=args.network_size,
        ransac_threshold_m=args.ransac_threshold,
        max_median_residual_m=args.max_residual,
        min_georef_inliers=args.min_georef_inliers,
        check_points=tuple(n.strip() for n in (args.check_points or "").split(",") if n.strip()),
        describe=None if args.describe == "none" else args.describe,
    )
    if cmd == "build":
        from edgeagent.errors import BadInputError
        from edgeagent.survey.build import build_survey
        from edgeagent.survey.gps_quality import parse_std

        try:
            gps_std = parse_std(args.gps_std) if args.gps_std else None
        except ValueError as exc:
            raise BadInputError(f"--gps-std {exc}") from None
        opts = BuildOptions(
            gps_std=gps_std, position_priors=not args.no_position_priors, camera_model=args.camera_model,
            intrinsics=args.intrinsics, intrinsics_fixed=not args.intrinsics_prior,
            refine_principal_point=args.refine_principal_point,
            gps=args.gps, utm=args.utm, matcher=args.matcher, mapper=args.mapper, fresh=args.fresh, num_threads=args.threads,
            max_features=args.max_features, max_image_size=args.max_image_size,
            sift_first_octave=args.sift_first_octave,
            min_registered_fraction=args.min_registered, work=args.work, **common,
        )
        report = build_survey(args.images, args.out, opts)
    else:
        from edgeagent.survey.importer import import_colmap

        report = import_colmap(args.colmap, args.images, args.out, BuildOptions(**common))
    say(
        f"survey: {report['bundle']}: {report['images_registered']}/{report['images_usable']} images registered, "
        f"{report['points']} points, georeference {georef_summary(report['georeference'])}, "
        f"{report['timings'].get('total_s')} s"
    )
    if args.json:
        print_json(report)
    return 0


def georef_summary(g: dict) -> str:
    """One line: method, how many items support the fit, inlier and all-item residuals, the rejected ones."""
    res = g.get("residuals") or {}
    if not res:
        return str(g.get("method"))
    text = f"{g.get('method')}: {g.get('inliers')}/{g.get('items_used')} support it"
    text += f" (inliers median {res.get('median_m')} m, max {res.get('max_m')} m"
    if res.get("all"):
        text += f"; all median {res['all'].get('median_m')} m, max {res['all'].get('max_m')} m"
    text += ")"
    rejected = g.get("rejected") or {}
    if rejected:
        text += f"; GPS rejected for {len(rejected)}: " if g.get("method") == "gps" else f"; rejected {len(rejected)}: "
        text += ", ".join(f"{n} ({r.split(':')[0]})" for n, r in rejected.items())
    if g.get("check_points"):
        c = g["check_points"]
        text += f"; check points {c.get('count')}: RMSE XY {c.get('rmse_xy_m')} m, Z {c.get('rmse_z_m')} m"
    return text
