"""edgeagent bench holdout: real calibrated photos held out of the survey, registered as one self-calibrating camera.

The issue-30 check on real photos: a calibrated scene (fountain-P11, Strecha et al. 2008, as
openMVG/SfM_quality_evaluation ships it: ``images/*.jpg`` and ``gt_dense_cameras/*.jpg.camera``) is
surveyed with its K from all but every ``--every``-th photo (``survey build --georef`` of their GT
centres); the held-out photos are then the frames of one camera of unknown intrinsics. They go through
the daemon's entry point (``registration.register_camera_frame``: pnp with a per-frame focal, the camera's
self-calibration over its frames, then pnp on the fit), pass after pass, as a fixed camera that sees those
views again and again, until its fit is final (generation 2) and one more pass has registered on it. Each
pass is scored against the GT poses through the similarity of the bundle's survey cameras onto their GT
centres (the bundle sits within millimetres of that frame already; the fit takes out what is left).
Nothing of the ground truth reaches the method: the camera's name is one for every held-out photo, its
intrinsics are its own fit's.

A ``.camera`` file (Strecha's format) holds 3 lines of K, a line of zeros (no distortion), 3 lines of the
camera-to-world rotation R, the camera centre C and the image size: x = K R^T (X - C). Its K is read in
COLMAP's pixels (0, 0 = the top-left corner of the image; the half-pixel question is below the figures),
and the principal points printed are in those pixels.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from edgeagent.bench.methods import daemon_path
from edgeagent.jsonio import json_default

HELP = "real calibrated photos held out of the survey, registered as one self-calibrating camera (issue 30)"
#: The camera every held-out photo is registered as.
CAMERA = "holdout"
#: After the final fit, this many passes are scored on it.
SCORED_PASSES = 1
#: A camera whose fit is not final after this many passes is reported as it stands.
MAX_PASSES = 6
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff")


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--images", required=True, metavar="DIR", help="every photo of the scene (the survey's and the held-out ones)")
    p.add_argument("--cameras", required=True, metavar="DIR",
                   help="ground-truth cameras, one Strecha .camera file per photo (NAME.camera, e.g. 0000.jpg.camera)")
    p.add_argument("--reference", required=True, metavar="REF",
                   help="the survey of the photos not held out (survey build --intrinsics K --georef their GT centres)")
    held = p.add_mutually_exclusive_group()
    held.add_argument("--every", type=int, default=4, metavar="N",
                      help="photos 0, N, 2N, ... of the sorted names are held out (default %(default)s)")
    held.add_argument("--held-out", metavar="NAMES", help="comma list of the photos held out instead")
    p.add_argument("--principal-point", choices=["auto", "fit", "centre"], default="auto",
                   help="registration.self_calibration_principal_point for the camera (default %(default)s, the config's)")
    p.add_argument("--json", metavar="FILE", help="write the document here")


def read_camera(path: Path) -> dict[str, Any]:
    """A Strecha ``.camera`` file: ``{K, R (camera-to-world), C, size, cam_from_world}``; raises
    :class:`~edgeagent.errors.BadInputError` naming the file and line when it is not one."""
    from edgeagent.errors import BadInputError

    try:
        lines = [ln.split() for ln in path.read_text().splitlines() if ln.strip()]
        rows = [[float(v) for v in ln] for ln in lines]
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise BadInputError(f"{path}: not a .camera file ({exc})") from exc
    if len(rows) < 9 or any(len(r) != 3 for r in rows[:8]) or len(rows[8]) != 2:
        raise BadInputError(f"{path}: expected 3 lines of K, 1 of distortion, 3 of R, 1 of the centre and 1 of the "
                            f"image size (3 numbers each, 2 on the last); got {len(rows)} lines")
    K, R, C = np.array(rows[0:3]), np.array(rows[4:7]), np.array(rows[7])
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
        raise BadInputError(f"{path}: lines 5-7 are not a rotation matrix")
    if np.any(np.abs(rows[3]) > 0):
        raise BadInputError(f"{path}: line 4 (distortion) is {rows[3]}: only undistorted cameras are read")
    cfw = np.eye(4)
    cfw[:3, :3], cfw[:3, 3] = R.T, -R.T @ C
    return {"K": K, "R": R, "C": C, "size": (int(rows[8][0]), int(rows[8][1])), "cam_from_world": cfw}


def write_camera(path: Path, K: np.ndarray, cam_from_world: np.ndarray, size: tuple[int, int]) -> Path:
    """Write a camera as a Strecha ``.camera`` file (the reverse of :func:`read_camera`)."""
    cfw = np.asarray(cam_from_world, np.float64)
    R = cfw[:3, :3].T
    C = -R @ cfw[:3, 3]
    rows = [*np.asarray(K, np.float64), np.zeros(3), *R, C]
    path.write_text("".join(" ".join(f"{v:.10g}" for v in r) + "\n" for r in rows) + f"{size[0]} {size[1]}\n")
    return path


def split(names: Sequence[str], every: int) -> tuple[list[str], list[str]]:
    """(held out, surveyed): names 0, every, 2 * every, ... of the sorted ``names`` are held out."""
    ordered = sorted(names)
    held = ordered[::every]
    return held, [n for n in ordered if n not in held]


def run_bench(images: Path, cameras: Path, reference: Path, every: int = 4, principal_point: str = "auto",
              progress: bool = True, held_out: Sequence[str] | None = None) -> dict[str, Any]:
    """Register the held-out photos of ``images`` (every ``every``-th, or the names ``held_out``) against
    ``reference`` as one self-calibrating camera, pass after pass; the JSON document (module docstring)."""
    import cv2

    from edgeagent.bench.conditions import align_to_truth
    from edgeagent.config import Config, RegistrationConfig
    from edgeagent.errors import BadInputError, RetrievalError
    from edgeagent.registration import refused_frame, register_camera_frame
    from edgeagent.registration.metrics import pose_errors
    from edgeagent.registration.self_calibration import CameraCalibration, Intrinsics, SelfCalibration
    from edgeagent.retrieval.retriever import Retriever
    from edgeagent.survey.bundle import ReferenceBundle

    if every < 2:
        raise BadInputError(f"--every {every}: expected 2 or more (every N-th photo held out)")
    names = sorted(p.name for p in images.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not names:
        raise BadInputError(f"{images}: no photos ({', '.join(IMAGE_SUFFIXES)})")
    truth = {}
    for n in names:
        cam = cameras / f"{n}.camera"
        if not cam.exists():
            raise BadInputError(f"{cam}: no ground-truth camera for photo {n}")
        truth[n] = read_camera(cam)
    if held_out:
        missing = sorted(set(held_out) - set(names))
        if missing:
            raise BadInputError(f"--held-out: {', '.join(missing)} not among the photos of {images}")
        held, surveyed = sorted(held_out), [n for n in names if n not in held_out]
    else:
        held, surveyed = split(names, every)
    if len(held) < 2:
        raise BadInputError(f"{len(held)} photo(s) held out: one camera's self-calibration needs 2 or more")
    bundle = ReferenceBundle.load(reference)
    inside = sorted(set(held) & set(bundle.image_names))
    if inside:
        raise BadInputError(f"{reference}: its survey holds the held-out photo(s) {', '.join(inside)}: build it from "
                            f"the others only ({', '.join(surveyed)})")
    align, alignment = align_to_truth(bundle, {n: truth[n]["C"] for n in surveyed})
    scale = float(np.cbrt(np.linalg.det(align[:3, :3])))
    cfg = Config(registration=RegistrationConfig(method="pnp", self_calibration_frames=len(held),
                                                 self_calibration_principal_point=principal_point))
    calibration = SelfCalibration.from_config(cfg.registration)
    if bundle.descriptors is None:
        raise BadInputError(f"{reference}: the bundle has no global descriptors, so the held-out photos cannot pick "
                            "their survey images as the daemon does (build it without --describe none)")
    retriever = Retriever(bundle, top_k=cfg.retrieval.top_k, rerank=cfg.retrieval.rerank)
    frames, picks = {}, {}
    for n in held:
        bgr = cv2.imread(str(images / n), cv2.IMREAD_COLOR)
        if bgr is None:
            raise BadInputError(f"{images / n}: cannot read the photo")
        frames[n] = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        # A photo's survey images are retrieved once: the photo does not change between passes (the daemon
        # caches a camera's too), and the floor row registers against the same ones.
        try:
            picks[n] = [c.name for c in retriever.query(frames[n])]
        except RetrievalError as exc:
            picks[n] = exc

    def register_all(cal: Any, k: int | None = None) -> list[dict[str, Any]]:
        """Every held-out photo registered on ``cal``, in order; a row each, scored when ok."""
        rows = []
        for n in held:
            rgb, pick = frames[n], picks[n]
            if isinstance(pick, RetrievalError):
                res = refused_frame(rgb, cfg, f"retrieval failed: {pick}")
            else:
                res, _ = register_camera_frame(CAMERA, rgb, bundle, pick, cfg, cal)
            row: dict[str, Any] = {"image": n, "status": res.status, "reason": res.reason or "",
                                   "survey_image": res.survey_image,
                                   "model": (res.extras.get("intrinsics") or {}).get("model"),
                                   "focal_px": res.extras.get("focal_px"), "n_inliers": res.n_inliers,
                                   "reproj_rmse_px": res.extras.get("reproj_rmse_px")}
            if res.ok:
                centre = align[:3, :3] @ np.asarray(res.camera_centre, np.float64) + align[:3, 3]
                rot = align[:3, :3] / scale @ np.asarray(res.camera_rotation, np.float64)
                pe = pose_errors(centre, rot, truth[n]["cam_from_world"])
                row.update(centre_err_m=pe["centre_err_m"], rot_err_deg=pe["rotation_err_deg"])
            rows.append(row)
            if progress:
                what = "true K" if k is None else f"pass {k + 1}"
                sys.stderr.write(f"\r\x1b[2Kbench holdout: {what}, {n}: {res.status}")
                sys.stderr.flush()
        return rows

    load0 = os.getloadavg()
    passes: list[dict[str, Any]] = []
    scored_left = SCORED_PASSES
    for k in range(MAX_PASSES):
        intr = calibration.state(CAMERA).intrinsics
        rows = register_all(calibration, k)
        passes.append({"pass": k + 1, "on_fit": None if intr is None else intr.generation, **_summary(rows)})
        if intr is not None and intr.generation >= 2:
            scored_left -= 1
            if scored_left <= 0:
                break
    state = calibration.state(CAMERA)
    K = np.median([truth[n]["K"] for n in held], axis=0)
    fit = state.intrinsics
    calib: dict[str, Any] = {"state": state.state, "reason": state.reason, "refits": state.refits,
                             "true": {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}}
    if fit is not None:
        calib.update(fit.todict())
        calib["focal_err_rel"] = fit.focal_px / float(np.sqrt(K[0, 0] * K[1, 1])) - 1.0
        # K of a .camera file read in COLMAP's pixels (0, 0 = the top-left corner), ours from the top-left
        # pixel's centre
        calib["principal_point_err_px"] = float(np.hypot(fit.cx + 0.5 - K[0, 2], fit.cy + 0.5 - K[1, 2]))
    final = next((p for p in reversed(passes) if p["on_fit"] == 2), passes[-1])
    # The floor: the same registration on the photos' true K (square pixels: sqrt(fx fy); no distortion),
    # held fixed. A ground-truth row (uses_ground_truth), never the headline.
    f_true = float(np.sqrt(K[0, 0] * K[1, 1]))
    w, h = truth[held[0]]["size"]
    true_k = Intrinsics(w, h, f_true, K[0, 2] - 0.5, K[1, 2] - 0.5, generation=2, rmse_px=1.0)
    floor_cal = SelfCalibration(len(held), [CameraCalibration(CAMERA, "calibrated", true_k, needed=len(held)).todict()])
    floor = {"uses_ground_truth": True, "focal_px": f_true, **_summary(register_all(floor_cal))}
    if progress:
        sys.stderr.write("\n")
    return {"bench": "holdout", "images": str(images), "reference": str(reference), "every": None if held_out else every,
            "held_out": held, "surveyed": surveyed, "path": daemon_path("pnp", densify="none"), "uses_ground_truth": False,
            "principal_point": principal_point, "survey_alignment": alignment,
            "survey_choice": "retrieval",
            "calibration": calib, "passes": passes,
            "centre_err_median_m": final["centre_err_median_m"], "rot_err_median_deg": final["rot_err_median_deg"],
            "true_k": floor,
            "load_avg_start": load0, "load_avg_end": os.getloadavg()}


def _summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """A pass's figures over its rows (medians and maxima over the ok ones)."""
    ok = [r for r in rows if "centre_err_m" in r]

    def stat(f: Any, key: str) -> float | None:
        return float(f([r[key] for r in ok])) if ok else None

    return {"ok": len(ok), "frames": len(rows),
            "centre_err_median_m": stat(np.median, "centre_err_m"), "centre_err_max_m": stat(np.max, "centre_err_m"),
            "rot_err_median_deg": stat(np.median, "rot_err_deg"), "rot_err_max_deg": stat(np.max, "rot_err_deg"),
            "frames_detail": rows}


def format_table(doc: dict[str, Any]) -> str:
    al = doc["survey_alignment"]
    lines = [f"bench holdout: {len(doc['held_out'])} photos held out ({', '.join(doc['held_out'])}) of "
             f"{len(doc['held_out']) + len(doc['surveyed'])}, one camera, principal point {doc['principal_point']}, "
             f"survey images by {doc['survey_choice']}",
             f"survey frame onto the GT frame by its {al['cameras']} cameras: shift {al['shift_m']:.4f} m, rotation "
             f"{al['rotation_deg']:.4f} deg, scale {al['scale']:.5f}, residual median {al['residual_median_m']:.4f} m",
             f"{'pass':>4} {'on fit':>7} {'ok':>5} {'centre med':>11} {'max':>7} {'rot med':>8} {'max':>7}"]
    for p in doc["passes"]:
        fmt = (lambda v, d: "-" if v is None else f"{v:.{d}f}")  # noqa: E731
        lines.append(f"{p['pass']:>4} {('gen ' + str(p['on_fit'])) if p['on_fit'] else 'none':>7} "
                     f"{p['ok']:>2}/{p['frames']:<2} {fmt(p['centre_err_median_m'], 4):>11} {fmt(p['centre_err_max_m'], 4):>7} "
                     f"{fmt(p['rot_err_median_deg'], 3):>8} {fmt(p['rot_err_max_deg'], 3):>7}")
    fl = doc["true_k"]
    if fl["centre_err_median_m"] is not None:
        lines.append(f"on the true K held fixed (focal {fl['focal_px']:.1f} px; ground truth, a floor): {fl['ok']}/"
                     f"{fl['frames']} ok, centre {fl['centre_err_median_m']:.4f} m, rotation {fl['rot_err_median_deg']:.3f} deg")
    c = doc["calibration"]
    t = c["true"]
    if c.get("focal_px") is not None:
        lines.append(f"self-calibration: {c['state']}, focal {c['focal_px']:.1f} px (true {t['fx']:.1f} / {t['fy']:.1f}, "
                     f"{c['focal_err_rel'] * 100:+.2f} %), principal point ({c['cx'] + 0.5:.1f}, {c['cy'] + 0.5:.1f}) (true "
                     f"({t['cx']:.1f}, {t['cy']:.1f}), {c['principal_point_err_px']:.1f} px off; {c['principal_point']}, "
                     f"sd {c['cx_sd_px'] or float('nan'):.2f} / {c['cy_sd_px'] or float('nan'):.2f} px), k1 {c['k1']:.5f}, "
                     f"k2 {c['k2']:.5f}, fit {c['rmse_px']:.2f} px, generation {c['generation']}")
    else:
        lines.append(f"self-calibration: {c['state']}" + (f" ({c['reason']})" if c.get("reason") else ""))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from edgeagent.errors import BadInputError

    images, cameras, reference = Path(args.images), Path(args.cameras), Path(args.reference)
    for d, what in ((images, "--images"), (cameras, "--cameras")):
        if not d.is_dir():
            raise BadInputError(f"{what} {d}: not a folder")
    if not (reference / "reference.json").exists():
        raise BadInputError(f"{reference}: not a reference bundle (no reference.json)")
    held = [n.strip() for n in args.held_out.split(",") if n.strip()] if args.held_out else None
    doc = run_bench(images, cameras, reference, args.every, principal_point=args.principal_point, held_out=held)
    print(format_table(doc))
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=1, default=json_default) + "\n")
    return 0
