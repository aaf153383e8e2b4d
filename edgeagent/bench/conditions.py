"""edgeagent bench conditions: registration over times of day, weather and camera response, per condition.

For every crane-camera frame of a site generated with ``sim generate --conditions``: the survey images come
from the daemon's retriever (``survey_picker``: ground truth chooses them only when the bundle has no
global descriptors, and the output says so), the frame goes through the daemon's entry point
``registration.register_frame`` (the frame-quality gate included), and its pose is scored against the GT
pose. The frame's condition is read from the ground truth for the grouping only; nothing of it reaches
the method. One row per condition:
``{frames, ok, within_5cm_0.5deg, within_25cm_2deg, within_50cm_5deg, wrong_ok, centre_err_median_m,
rot_err_median_deg}``; ``wrong_ok`` counts frames reported ok whose camera is more than 0.5 m or 2 deg off,
the medians are over the ok frames. ``rejected`` (reason -> count) says why the others were refused.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from edgeagent.bench.methods import daemon_path
from edgeagent.jsonio import json_default

HELP = "registration per condition (time of day, weather, camera) on a site generated with --conditions"

#: (key, centre metres, rotation degrees) of the accuracy bands.
BANDS = (("within_5cm_0.5deg", 0.05, 0.5), ("within_25cm_2deg", 0.25, 2.0), ("within_50cm_5deg", 0.50, 5.0))
#: An ok frame further off than this is a wrong pose reported as right.
WRONG_M, WRONG_DEG = 0.5, 2.0
ROW_KEYS = ("frames", "ok", *(b[0] for b in BANDS), "wrong_ok", "centre_err_median_m", "rot_err_median_deg")


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sim", required=True, metavar="DIR", action="append",
                   help="a site generated with sim generate --conditions; repeat for several sites of one survey (the "
                        "same preset and seed, other conditions), registered one after another as later days of the "
                        "same cameras (each camera's self-calibration carries over)")
    p.add_argument("--reference", required=True, metavar="DIR",
                   help="reference bundle of its survey (survey build; the plain site's of the same preset and seed serves)")
    p.add_argument("--method", choices=["pnp", "2dfm-ransac"], default="pnp")
    p.add_argument("--frames", type=int, default=0, metavar="N", help="at most N frames, spread over the cameras (0 = all)")
    p.add_argument("--seed", type=int, default=0)
    from edgeagent.config import RegistrationConfig

    default = RegistrationConfig()
    p.add_argument("--contrast", choices=["none", "clahe", "auto"], default=default.contrast,
                   help="registration.contrast (pnp; default: the config's, %(default)s)")
    p.add_argument("--self-calibration-frames", type=int, default=8, metavar="N",
                   help="registration.self_calibration_frames: frames per self-calibration fit (0 = off, pnp's per-frame focal)")
    p.add_argument("--principal-point", choices=["auto", "fit", "centre"], default=default.self_calibration_principal_point,
                   help="registration.self_calibration_principal_point (default: the config's, %(default)s)")
    p.add_argument("--keyframes", type=int, default=default.keyframes, metavar="N",
                   help="lend each calibrated camera's frame its N keyframes nearest its last pose (0 = off; "
                        "registration/keyframes.py; default: the config's, %(default)s)")
    p.add_argument("--json", metavar="FILE", help="write the document here (also after every frame)")


def summarise(per_frame: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per-frame records ``{condition, status, reason, centre_err_m, rot_err_deg}`` -> one row per condition
    (in first-seen order), keys :data:`ROW_KEYS` plus ``rejected`` {reason: count}."""
    rows: dict[str, dict[str, Any]] = {}
    for name in dict.fromkeys(f["condition"] for f in per_frame):
        fr = [f for f in per_frame if f["condition"] == name]
        ok = [f for f in fr if f["status"] == "ok"]
        ce = np.array([f["centre_err_m"] for f in ok], np.float64)
        re = np.array([f["rot_err_deg"] for f in ok], np.float64)
        row: dict[str, Any] = {"frames": len(fr), "ok": len(ok)}
        for key, m, deg in BANDS:
            row[key] = int(np.count_nonzero((ce <= m) & (re <= deg)))
        row["wrong_ok"] = int(np.count_nonzero((ce > WRONG_M) | (re > WRONG_DEG)))
        row["centre_err_median_m"] = float(np.median(ce)) if len(ce) else None
        row["rot_err_median_deg"] = float(np.median(re)) if len(re) else None
        row["rejected"] = dict(Counter(reason_kind(f["reason"]) for f in fr if f["status"] != "ok"))
        rows[name] = row
    return rows


def reason_kind(reason: str) -> str:
    """A rejection reason without its numbers (``"too dark: sensor noise ..."`` -> ``"too dark"``)."""
    head = reason.split(":")[0].split(" > ")[0].strip()
    if reason.startswith("Sim3 alone (") and "): " in reason:  # "Sim3 alone (pnp's reason): why it is refused"
        head = "Sim3 alone: " + reason.split("): ", 1)[1].split(":")[0].strip()
    elif head.startswith("uncalibrated wide-angle lens"):
        head = "uncalibrated wide-angle lens"
    elif head.startswith("per-frame lens model astray"):
        head = "per-frame lens model astray"
    head = re.sub(r"(?<![A-Za-z0-9])\d+(\.\d+)?(?![A-Za-z0-9])", "N", head)
    return head + (" (low-contrast frame)" if "low-contrast frame" in reason else "")


def run_bench(sim_dir: Path | Sequence[Path], reference: Path, method: str = "pnp", n_frames: int = 0, seed: int = 0,
              progress: bool = True, checkpoint: Any = None, self_calibration_frames: int = 8,
              contrast: str = "auto", keyframes: int = 0, principal_point: str = "auto") -> dict[str, Any]:
    """Register every frame (or ``n_frames`` of each site) of ``sim_dir`` with ``method``; the JSON document.

    ``sim_dir``: one site or several of the same survey (their ``survey/gt/centres.csv`` identical, else
    :class:`BadInputError`), registered in the order given with one self-calibration for all: the same
    cameras on later days."""
    import cv2

    from edgeagent.bench.registration import Site, survey_picker
    from edgeagent.config import Config, RegistrationConfig, SiteConfig
    from edgeagent.errors import BadInputError, RetrievalError
    from edgeagent.registration import refused_frame, register_camera_frame
    from edgeagent.registration.keyframes import Keyframes
    from edgeagent.registration.metrics import pose_errors
    from edgeagent.registration.self_calibration import SelfCalibration
    from edgeagent.survey.bundle import ReferenceBundle

    sim_dirs = [Path(sim_dir)] if isinstance(sim_dir, (str, Path)) else [Path(d) for d in sim_dir]
    sites = [Site(d) for d in sim_dirs]
    site = sites[0]
    conds: dict[tuple[int, str, int], str] = {}
    for k, (d, st) in enumerate(zip(sim_dirs, sites, strict=True)):
        if k and (d / "survey" / "gt" / "centres.csv").read_bytes() != (sim_dirs[0] / "survey" / "gt" / "centres.csv").read_bytes():
            raise BadInputError(f"{d}: its survey is not {sim_dirs[0]}'s (survey/gt/centres.csv differs): several "
                                "--sim sites must share one survey (the same preset and seed)")
        for cam in st.meta["cameras"]:
            for f in cam["frames"]:
                if "condition" not in f:
                    raise BadInputError(f"{d / 'sim.json'}: camera {cam['name']} frame {f['index']} has no "
                                        "condition: generate the site with sim generate --conditions")
                conds[(k, cam["name"], f["index"])] = f["condition"]["name"]
    bundle = ReferenceBundle.load(reference)
    align, alignment = survey_alignment(bundle, sim_dirs[0])
    cfg = Config(site=SiteConfig(aoi=site.aoi), registration=RegistrationConfig(method=method, seed=seed,
                                                                      self_calibration_frames=self_calibration_frames,
                                                                      self_calibration_principal_point=principal_point,
                                                                      contrast=contrast))
    pick, survey_choice = survey_picker(bundle, cfg)
    sources: list[Any] = [None] * len(sites)
    if method == "2dfm-ransac":
        from edgeagent.sim.pointmap_model import SimulatedPointmap

        sources = [SimulatedPointmap(d, seed=seed) for d in sim_dirs]
    # Each camera self-calibrates from its own frames, in their order, as in the daemon.
    calibration = SelfCalibration.from_config(cfg.registration)
    kf = Keyframes(keyframes) if keyframes > 0 else None
    # ... and each keeps its recent accepted poses as the daemon's frame path does (pnp's focal check, the
    # Sim3 alone held against the mount), its mount and mast as a site's config would give them.
    histories = camera_histories(site.meta, cfg, align)
    frames = [(k, f) for k, st in enumerate(sites) for f in (st.pick(n_frames) if n_frames else list(st.frames))]
    load0 = os.getloadavg()
    per_frame: list[dict[str, Any]] = []

    def document() -> dict[str, Any]:
        return {"bench": "conditions", "sim": str(sim_dirs[0]), "sims": [str(d) for d in sim_dirs], "reference": str(reference), "method": method,
                "path": daemon_path(method, densify="none"), "uses_ground_truth": False,  # poses only: bench/methods.py
                "survey_choice": survey_choice, "survey_alignment": alignment,
                "self_calibration_frames": self_calibration_frames, "principal_point": principal_point, "contrast": contrast, "keyframes": keyframes, "frames": len(per_frame), "load_avg_start": load0,
                "load_avg_end": os.getloadavg(), "lens": site.meta.get("conditions", {}).get("lens", "pinhole"),
                "conditions": summarise(per_frame), "calibration": _calibrations(site, calibration),
                "keyframes_kept": len(kf) if kf is not None else 0,
                "keyframes_mb": round(kf.nbytes() / 1e6, 3) if kf is not None else 0.0,
                "per_frame": per_frame}  # fmt: skip

    for i, (k, f) in enumerate(frames):
        bgr = cv2.imread(str(f["file"]), cv2.IMREAD_COLOR)
        if bgr is None:
            raise BadInputError(f"{f['file']}: cannot read the frame")
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        try:
            names = pick(rgb, f)
        except RetrievalError as exc:  # as the daemon's frame path: the gate's reason, else a failed retrieval
            res = refused_frame(rgb, cfg, f"retrieval failed: {exc}")
        else:
            hist = histories[f["camera"]]
            res, _ = register_camera_frame(f["camera"], rgb, bundle, names, cfg, calibration, sources[k], keyframes=kf,
                                           history=hist)
            hist.accept(res)
        rec: dict[str, Any] = {"site": k, "camera": f["camera"], "frame": f["index"],
                               "condition": conds[(k, f["camera"], f["index"])],
                               "status": res.status, "reason": res.reason or "", "survey_image": res.survey_image,
                               "intrinsics": (res.extras.get("intrinsics") or {}).get("model")}
        if res.ok:
            centre = align[:3, :3] @ np.asarray(res.camera_centre, np.float64) + align[:3, 3]
            rot = align[:3, :3] / np.cbrt(np.linalg.det(align[:3, :3])) @ np.asarray(res.camera_rotation, np.float64)
            pe = pose_errors(centre, rot, f["cam_from_world"])
            rec.update(centre_err_m=pe["centre_err_m"], rot_err_deg=pe["rotation_err_deg"],
                       centre=[float(v) for v in res.camera_centre],
                       rotation=np.asarray(res.camera_rotation, np.float64).tolist())
        per_frame.append(rec)
        if progress:
            sys.stderr.write(f"\r\x1b[2Kbench conditions: {i + 1}/{len(frames)} {rec['camera']} {rec['frame']} "
                             f"{rec['condition']}: {res.status}")
            sys.stderr.flush()
        if checkpoint is not None:
            checkpoint(document())
    if progress:
        sys.stderr.write("\n")
    return document()


def camera_histories(meta: dict[str, Any], cfg: Any, site_from_bundle: np.ndarray) -> dict[str, Any]:
    """camera -> a :class:`~edgeagent.registration.camera_history.CameraHistory` for each camera of a site's
    ``sim.json`` (``meta``): its ``mount``, and for a crane its mast axis in the bundle's frame (the config's
    ``cameras.mast_xy``: where a site engineer's survey of the crane puts it; carried through the survey
    similarity, as the demo writes its config). The mount is the operator's knowledge, not the ground truth
    of a pose."""
    from edgeagent.bench.georef import site_point_in_bundle
    from edgeagent.registration.camera_history import CameraHistory

    out = {}
    for cam in meta["cameras"]:
        mount = cam.get("mount", "fixed")
        mast: tuple[float, ...] = ()
        if mount == "crane" and cam.get("mast_xy"):
            back = site_point_in_bundle([*cam["mast_xy"], float(cam.get("height_m", 0.0))], site_from_bundle)
            mast = (float(back[0]), float(back[1]))
        out[cam["name"]] = CameraHistory(mount, cfg.registration.history_frames, mast)
    return out


def survey_alignment(bundle: Any, sim_dir: Path) -> tuple[np.ndarray, dict[str, Any]]:
    """The similarity (4x4) from the bundle's frame onto the simulator's site frame, fitted (Umeyama) on the
    survey cameras' centres against the simulator's (``survey/gt/centres.csv``), and its figures. A bundle
    georeferenced by GPS sits metres off the site frame (its ENU origin is the fixes' centroid; the fixes
    are metres noisy); the scores then measure registration against the survey, not the survey's own
    georeference (that is ``bench survey``'s). Bench scoring only: nothing reaches a method."""
    import csv

    truth = {}
    with (sim_dir / "survey" / "gt" / "centres.csv").open() as fh:
        for row in csv.DictReader(fh):
            truth[row["name"]] = [float(row["x"]), float(row["y"]), float(row["z"])]
    return align_to_truth(bundle, truth)


def align_to_truth(bundle: Any, truth: dict[str, Any]) -> tuple[np.ndarray, dict[str, Any]]:
    """The similarity (4x4, Umeyama) from the bundle's frame onto the frame of ``truth`` (survey image name ->
    its true camera centre), fitted on the bundle's cameras named there, and its figures (``cameras``,
    ``scale``, ``rotation_deg``, ``shift_m``, residual median and max)."""
    from edgeagent.errors import BadInputError
    from edgeagent.geometry import rotation_angle_deg, umeyama

    names = [n for n in bundle.image_names if n in truth]
    if len(names) < 3:
        raise BadInputError(f"the bundle's survey has {len(names)} camera(s) with a known true centre: 3 or more are "
                            "needed to put its frame onto the truth's")
    src = []
    for n in names:
        cfw = np.asarray(bundle.camera(n).cam_from_world, np.float64)
        src.append(-cfw[:3, :3].T @ cfw[:3, 3])
    src_a, dst = np.asarray(src), np.asarray([truth[n] for n in names], np.float64)
    m = umeyama(src_a, dst, with_scale=True)
    res = np.linalg.norm(src_a @ m[:3, :3].T + m[:3, 3] - dst, axis=1)
    scale = float(np.cbrt(np.linalg.det(m[:3, :3])))
    r = m[:3, :3] / scale
    return m, {"cameras": len(names), "scale": scale, "rotation_deg": rotation_angle_deg(r, np.eye(3)),
               "shift_m": float(np.linalg.norm(m[:3, 3])), "residual_median_m": float(np.median(res)),
               "residual_max_m": float(res.max())}


def _calibrations(site: Any, calibration: Any) -> dict[str, dict[str, Any]]:
    """Each camera's self-calibration at the end, beside the simulator's lens (read here, for scoring only)."""
    truth = {c["name"]: c for c in site.meta["cameras"]}
    out = {}
    for name, st in calibration.states().items():
        intr = st.get("intrinsics") or {}
        cam = truth.get(name, {})
        dist = cam.get("distortion") or {}
        row = {"state": st["state"], "refits": st["refits"], "reason": st["reason"],
               "focal_px": intr.get("focal_px"), "k1": intr.get("k1"), "k2": intr.get("k2"), "rmse_px": intr.get("rmse_px"),
               "generation": intr.get("generation"), "principal_point": intr.get("principal_point"),
               "cx": intr.get("cx"), "cy": intr.get("cy"), "cx_sd_px": intr.get("cx_sd_px"), "cy_sd_px": intr.get("cy_sd_px"),
               "k1_true": dist.get("k1", 0.0), "k2_true": dist.get("k2", 0.0),
               "focal_true_px": (cam.get("params") or [None])[0]}
        if row["k1"] is not None:
            row["k1_err"] = row["k1"] - row["k1_true"]
        out[name] = row
    return out


def format_table(doc: dict[str, Any]) -> str:
    head = f"{'condition':<11} {'frames':>6} {'ok':>4} {'5cm/0.5':>8} {'25cm/2':>7} {'50cm/5':>7} {'wrong':>6} {'centre':>8} {'rot':>7}  rejected"
    al = doc.get("survey_alignment") or {}
    lines = [f"bench conditions: {doc['method']}, survey images by {doc['survey_choice']}, lens {doc['lens']}, "
             f"self-calibration {doc.get('self_calibration_frames', 0) or 'off'} frames, contrast {doc.get('contrast', 'none')}, "
             f"keyframes {doc.get('keyframes', 0) or 'off'}"
             + (f" ({doc['keyframes_kept']} kept, {doc['keyframes_mb']:.1f} MB)" if doc.get("keyframes") else ""),
             f"survey frame onto the site frame by its {al.get('cameras')} cameras: shift {al.get('shift_m', 0):.2f} m, "
             f"rotation {al.get('rotation_deg', 0):.3f} deg, scale {al.get('scale', 1):.5f}, residual median "
             f"{al.get('residual_median_m', 0):.3f} m", head]
    for name, r in doc["conditions"].items():
        ce = "-" if r["centre_err_median_m"] is None else f"{r['centre_err_median_m']:.3f}"
        re = "-" if r["rot_err_median_deg"] is None else f"{r['rot_err_median_deg']:.3f}"
        rej = ", ".join(f"{k} {v}" for k, v in r["rejected"].items())
        lines.append(f"{name:<11} {r['frames']:>6} {r['ok']:>4} {r['within_5cm_0.5deg']:>8} {r['within_25cm_2deg']:>7} "
                     f"{r['within_50cm_5deg']:>7} {r['wrong_ok']:>6} {ce:>8} {re:>7}  {rej}")
    for name, c in doc.get("calibration", {}).items():
        fit = "" if c["k1"] is None else (f": focal {c['focal_px']:.1f} px (true {c['focal_true_px']:.1f}), k1 {c['k1']:.4f} "
                                          f"(true {c['k1_true']:.4f}), k2 {c['k2']:.4f} (true {c['k2_true']:.4f}), "
                                          f"fit {c['rmse_px']:.2f} px, generation {c['generation']}, principal point "
                                          f"{c.get('principal_point') or 'centre'}"
                                          + ("" if c.get("cx_sd_px") is None else
                                             f" (a free fit's sd {c['cx_sd_px']:.2f} / {c['cy_sd_px']:.2f} px)"))
        lines.append(f"self-calibration {name}: {c['state']}{fit}" + (f" ({c['reason']})" if c["reason"] else ""))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from edgeagent.errors import BadInputError

    sim_dirs, reference = [Path(d) for d in args.sim], Path(args.reference)
    for sim_dir in sim_dirs:
        if not (sim_dir / "sim.json").exists():
            raise BadInputError(f"{sim_dir}: not a simulated site (no sim.json)")
    if not (reference / "reference.json").exists():
        raise BadInputError(f"{reference}: not a reference bundle (no reference.json)")

    def checkpoint(doc: dict[str, Any]) -> None:
        if args.json:
            Path(args.json).write_text(json.dumps(doc, indent=1, default=json_default) + "\n")

    if args.self_calibration_frames == 1 or args.self_calibration_frames < 0:
        raise BadInputError(f"--self-calibration-frames {args.self_calibration_frames}: expected 0 (off) or at least 2")
    doc = run_bench(sim_dirs, reference, args.method, args.frames, args.seed, checkpoint=checkpoint,
                    self_calibration_frames=args.self_calibration_frames, contrast=args.contrast,
                    keyframes=args.keyframes, principal_point=args.principal_point)
    print(format_table(doc))
    checkpoint(doc)
    return 0
