"""edgeagent register: register one image end to end."""

from __future__ import annotations

import argparse

from edgeagent.commands._common import add_json, print_json, say

HELP = "register one camera image against the reference bundle"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--reference", required=True, metavar="REF", help="reference bundle folder")
    p.add_argument("--image", required=True, metavar="IMG", help="camera frame (any image file OpenCV reads)")
    p.add_argument("--method", choices=["pnp", "2dfm-ransac"], default=None,
                   help="registration method (default: registration.method of --config, else pnp)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--model", metavar="M.onnx", help="pointmap/1 ONNX model for 2dfm-ransac")
    src.add_argument("--sim", metavar="DIR", help="simulated pointmap model of a synthetic site (benchmarks, demo)")
    p.add_argument("--survey-image", metavar="NAME", help="survey image to register against (default: retrieval)")
    p.add_argument("--out", metavar="CLOUD.ply", help="write the site-frame cloud here when the frame registers")
    p.add_argument("--config", "-c", metavar="FILE", help="site config for thresholds and the area of interest")
    p.add_argument("--camera", metavar="NAME",
                   help="register as this camera, on its self-calibration in the config's database (read-only)")
    add_json(p)


def main(args: argparse.Namespace) -> int:
    from edgeagent.oneshot import register_image, result_to_dict

    shot = register_image(
        args.reference, args.image, method=args.method, model=args.model, sim=args.sim,
        survey_image=args.survey_image, out=args.out, config=args.config, camera=args.camera,
    )
    res = shot.result
    doc = result_to_dict(res)
    doc["candidates"] = shot.candidates
    doc["out"] = str(shot.out) if shot.out else None
    if args.json:
        print_json(doc)
    tag = " (simulated pointmaps)" if res.simulated else ""
    if res.ok:
        c = res.camera_centre
        m = doc["metrics"]
        say(f"{res.method}{tag}: ok against {res.survey_image}: centre [{c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f}] m, "
            f"{res.n_inliers}/{res.n_pairs} inliers, RMSE {m['inlier_rmse_m']:.3f} m, {m['cloud_points']} points"
            + (f" -> {shot.out}" if shot.out else ""))
        return 0
    say(f"{res.method}{tag}: {res.status} against {res.survey_image}: {res.reason}")
    return 1
