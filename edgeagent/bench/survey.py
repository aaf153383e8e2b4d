"""edgeagent bench survey: reference bundle load time (target <= 2 s for 300 images).

Fabricates a geometrically consistent bundle (``edgeagent.survey.fabricate``) of ``--images`` survey
images with ``--keypoints`` SIFT keypoints each, then times ``ReferenceBundle.load`` cold (first open)
and warm, plus the first ``tie_points`` / ``camera`` / ``network_image`` call per image.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

HELP = "reference bundle load time (fabricated 300-image bundle)"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    p.add_argument("--images", type=int, default=300, help="survey images in the fabricated bundle (300)")
    p.add_argument("--keypoints", type=int, default=8000, help="SIFT keypoints per image (8000)")
    p.add_argument("--points", type=int, default=100_000, help="3D points (100000)")
    p.add_argument("--work", metavar="DIR", help="folder for the bundle (default: a temporary folder)")
    p.add_argument("--repeat", type=int, default=5, help="timed loads (5)")
    p.add_argument("--site", metavar="SIM_DIR",
                   help="instead: build a bundle from this simulator output (--georef GT centres) and score it")
    p.add_argument("--max-features", type=int, default=8192, help="with --site: SIFT features per image (8192)")
    p.add_argument("--sift-first-octave", type=int, default=-1, choices=(-1, 0), help="with --site (-1)")


def _run_site(args: argparse.Namespace) -> int:
    """Build from a simulator site with GT centres, then score it against the GT (Done-when figures)."""
    import tempfile

    from edgeagent.console import print_json, say
    from edgeagent.survey.build import BuildOptions, build_survey
    from edgeagent.survey.evaluate import evaluate_against_sim

    site = Path(args.site)
    with tempfile.TemporaryDirectory(prefix="bench-survey-") as tmpd:
        work = Path(args.work) if args.work else Path(tmpd)
        ref = work / "ref"
        opts = BuildOptions(georef=str(site / "survey" / "gt" / "centres.csv"), max_features=args.max_features,
                            sift_first_octave=args.sift_first_octave, overwrite=True, describe=None)
        report = build_survey(site / "survey" / "images", ref, opts)
        figures = {"bench": "survey-site", "site": str(site), **evaluate_against_sim(ref, site),
                   "build_timings_s": report["timings"], "mapper": report["mapper"],
                   "max_features": args.max_features, "sift_first_octave": args.sift_first_octave}
    say(
        f"{figures['registered']}/{figures['survey_images']} registered, centre error median "
        f"{figures['centre_error_median_m']} m, tie-point error median {figures['tie_point_error_median_m']} m, "
        f"build {report['timings']['total_s']} s"
    )
    print_json(figures)
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2) + "\n")
    return 0


def run(args: argparse.Namespace) -> int:
    import tempfile

    if args.site:
        return _run_site(args)

    import numpy as np

    from edgeagent.console import print_json, say
    from edgeagent.survey.bundle import ReferenceBundle
    from edgeagent.survey.fabricate import fabricate_bundle

    with tempfile.TemporaryDirectory(prefix="bench-survey-") as tmpd:
        work = Path(args.work) if args.work else Path(tmpd)
        ref = work / f"ref{args.images}"
        t0 = time.perf_counter()
        if not (ref / "reference.json").is_file():
            say(f"fabricating a {args.images}-image bundle in {ref} ...")
            fabricate_bundle(ref, n_images=args.images, keypoints_per_image=args.keypoints, n_points=args.points)
        fab_s = time.perf_counter() - t0
        loads = []
        for _ in range(args.repeat):
            t = time.perf_counter()
            b = ReferenceBundle.load(ref)
            loads.append(time.perf_counter() - t)
        t = time.perf_counter()
        n_tie = 0
        for name in b.image_names:
            n_tie += len(b.tie_points(name).xy)
            b.camera(name)
        per_image_ms = (time.perf_counter() - t) * 1000 / len(b)
        t = time.perf_counter()
        b.network_image(b.image_names[0])
        net_ms = (time.perf_counter() - t) * 1000
        size_mb = sum(f.stat().st_size for f in ref.rglob("*") if f.is_file()) / 1e6
        figures = {
            "bench": "survey",
            "images": len(b),
            "keypoints": int(b._offsets[-1]),
            "points": len(b.point_ids),
            "tie_points": n_tie,
            "bundle_mb": round(size_mb, 1),
            "load_s_first": round(loads[0], 3),
            "load_s_median": round(float(np.median(loads)), 3),
            "load_s_max": round(max(loads), 3),
            "target_load_s": 2.0,
            "tie_points_and_camera_ms_per_image": round(per_image_ms, 2),
            "network_image_first_ms": round(net_ms, 2),
            "fabricate_s": round(fab_s, 1),
        }
    say(
        f"load {figures['images']} images / {figures['keypoints']} keypoints / {figures['points']} points: "
        f"first {figures['load_s_first']} s, median {figures['load_s_median']} s (target <= 2 s)"
    )
    print_json(figures)
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2) + "\n")
    return 0
