"""edgeagent bench registration: 2DFM-RANSAC vs FPFH-RANSAC, FGR, ICP and pnp on the synthetic site (the paper's Table 1).

For each crane-camera frame of a simulated site: the survey images are retrieved (or chosen by ground-truth
overlap when the bundle has no global descriptors), the simulated pointmap model gives the (frame, survey
image) pointmaps, and every method registers the frame. Each registered cloud is compared with the
ground-truth cloud of the frame's construction stage inside the area of interest: mean, std, median and
RMSE of the point-to-nearest-GT distance (paper eqs. 11-15, plain distances), and the camera-centre and
rotation error of the recovered pose against the GT pose. Figures are medians over frames. The baselines
get the pointmap at the correct (ground-truth) scale; 2DFM-RANSAC and pnp get none. Each baseline runs
twice: against the survey's sparse SfM cloud (the paper's setting) and against a dense target, the GT
cloud on a 5 cm voxel grid (``<name>-dense``: the easy case, showing the baselines work when the target is
dense). The simulated pointmap's error profile (``--profile``), network size (``--size``) and single
parameters (``--set KEY=VALUE``) are options; the fraction of its gross outliers that pass the confidence
threshold is reported beside the methods.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from edgeagent.bench.conditions import WRONG_DEG, WRONG_M
from edgeagent.bench.georef import GEOREFS, aoi_in_bundle, bundle_to_site
from edgeagent.bench.methods import METHODS, RENAMED, ground_truth_flag
from edgeagent.jsonio import json_default

HELP = "2DFM-RANSAC vs FPFH-RANSAC, FGR, ICP and pnp on the synthetic site (the paper's Table 1)"

#: Table 1 rows in the paper's order, with (label, needs initial alignment).
ROWS = [
    ("fpfh-ransac", "FPFH-RANSAC", False),
    ("fgr", "FPFH-FGR", False),
    ("icp-p2l-0.05", "ICP-point to plane (0.05)", True),
    ("icp-p2l-0.25", "ICP-point to plane (0.25)", True),
    ("icp-p2p-0.05", "ICP-point to point (0.05)", True),
    ("icp-p2p-0.25", "ICP-point to point (0.25)", True),
    ("2dfm-ransac-sim3", "2DFM-RANSAC, Sim3 alone (ours)", False),
    ("2dfm-ransac", "2DFM-RANSAC on pnp's pose", False),
    ("pnp", "pnp (weights-free, sparse)", False),
]
#: Extra rows: 2DFM-RANSAC's pose with the cloud unfiltered (confidence only), the floor filtered.
EXTRA_ROWS = [
    ("2dfm-ransac-sim3-unfiltered", "2DFM-RANSAC, Sim3 alone, unfiltered", False),
    ("gt-pose-filtered", "(GT pose, cloud filter)", True),
]
#: Baselines also run against the dense target (the GT cloud on DENSE_VOXEL_M), reported as ``<name>-dense``.
DENSE_SUFFIX = "-dense"
DENSE_VOXEL_M = 0.05
DENSE_ROWS = [(f"{key}{DENSE_SUFFIX}", f"{label} / dense GT", init) for key, label, init in ROWS[:6]]
#: The paper's Table 1 (time s, mean, std, median, RMSE m), for side-by-side printing.
PAPER = {
    "fpfh-ransac": (25.929, 1.568, 1.037, 1.400, 1.915),
    "fgr": (26.457, 3.052, 2.008, 2.863, 3.663),
    "icp-p2l-0.05": (4.163, 0.837, 0.408, 0.849, 0.933),
    "icp-p2l-0.25": (4.198, 0.313, 0.257, 0.251, 0.408),
    "icp-p2p-0.05": (4.192, 0.844, 0.409, 0.857, 0.940),
    "icp-p2p-0.25": (4.182, 0.361, 0.282, 0.298, 0.460),
    "2dfm-ransac-sim3": (2.474, 0.268, 0.230, 0.220, 0.358),
}
#: Repetitions of the (cheap, deterministic) 2DFM-RANSAC run per frame for its timing.
DFM_REPEATS = 3
#: Registered points (per method and frame) whose distance to the GT cloud is measured.
EVAL_POINTS = 20_000
STAT_KEYS = ("time_s", "mean_m", "std_m", "median_m", "rmse_m")
POSE_KEYS = ("centre_err_m", "rot_err_deg")
NOTE_DENSE = (f"<baseline>{DENSE_SUFFIX}: the same baseline against a dense target, the GT cloud subsampled to a "
              f"{DENSE_VOXEL_M:g} m voxel grid, instead of the survey's sparse SfM cloud")
NOTE_SCALE = ("baselines get the frame's pointmap at the ground-truth metric scale (an advantage the paper's "
              "baselines did not have), through the same cloud filter as 2DFM-RANSAC's; 2DFM-RANSAC and pnp recover "
              "scale and pose themselves")


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", choices=["tiny", "small", "paper"], default="small",
                   help="simulator preset generated (and cached) when --sim is not given")
    p.add_argument("--sim", metavar="DIR", help="an existing simulated site (edgeagent sim generate)")
    p.add_argument("--reference", metavar="REF", help="its reference bundle (default: built from the sim by SfM and "
                   "cached, georeferenced as --georef says; 'gt': an oracle bundle with tie points from GT depth, fast "
                   "but optimistic)")
    p.add_argument("--georef", choices=GEOREFS, default="gps",
                   help="how the bundle built here is georeferenced: 'gps', the survey's simulated consumer GPS (the "
                        "default, the headline figures'), or 'centres', the simulator's exact camera centres; a "
                        "bundle not georeferenced exactly is scored through the survey cameras' similarity onto the "
                        "simulator's frame (bench/georef.py)")
    p.add_argument("--frames", type=int, default=12, metavar="N", help="crane-camera frames, spread over the cameras")
    p.add_argument("--methods", default="all", help="comma list of methods (default: all Table 1 rows and pnp)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cache", metavar="DIR", help="where generated sites and bundles are kept "
                   "(default: $XDG_CACHE_HOME/edgeagent/bench or ~/.cache/edgeagent/bench)")
    p.add_argument("--profile", choices=["site", "zero-shot", "patchy"], default="site",
                   help="simulated pointmap error profile (docs/sim.md; default site)")
    p.add_argument("--size", default="512x384", metavar="WxH",
                   help="network input size, W and H multiples of 16 (default 512x384)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="set_params",
                   help="override one error-model parameter of the profile, e.g. conf_slope=0 (repeatable)")
    p.add_argument("--reg", action="append", default=[], metavar="KEY=VALUE", dest="reg_params",
                   help="override one [registration] key of the methods, e.g. ransac_threshold_rel=0.04 (repeatable)")
    p.add_argument("--targets", choices=["sparse", "dense", "both"], default="both",
                   help="the baselines' target: the survey's sparse SfM cloud, the dense GT cloud, or both (default)")
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")


def parse_size(text: str) -> tuple[int, int]:
    """``"WxH"`` -> (W, H), both positive multiples of 16 (BadInputError otherwise)."""
    from edgeagent.errors import BadInputError

    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise BadInputError(f"--size {text!r}: expected WxH, e.g. 512x384") from None
    if w <= 0 or h <= 0 or w % 16 or h % 16:
        raise BadInputError(f"--size {text!r}: W and H must be positive multiples of 16")
    return w, h


def parse_overrides(items: list[str], profile: str) -> dict[str, float]:
    """``["KEY=VALUE", ...]`` -> {key: float}, keys of the profile's error model (BadInputError naming the bad one)."""
    from edgeagent.errors import BadInputError
    from edgeagent.sim.pointmap_model import PROFILES

    out: dict[str, float] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise BadInputError(f"--set {item!r}: expected KEY=VALUE")
        if key not in PROFILES[profile]:
            raise BadInputError(f"--set {item!r}: unknown error-model parameter {key!r} "
                                f"(known: {', '.join(PROFILES[profile])})")
        try:
            v = float(value)
        except ValueError:
            raise BadInputError(f"--set {item!r}: value {value!r} of {key} is not a number") from None
        if not np.isfinite(v):
            raise BadInputError(f"--set {item!r}: value of {key} must be finite")
        out[key] = v
    return out


def parse_reg_overrides(items: list[str]) -> dict[str, Any]:
    """``["KEY=VALUE", ...]`` -> {key: value} of RegistrationConfig keys, typed as their defaults, validated."""
    import dataclasses

    from edgeagent.config import Config, RegistrationConfig, _check_values
    from edgeagent.errors import BadInputError

    fields = {f.name: getattr(RegistrationConfig(), f.name) for f in dataclasses.fields(RegistrationConfig)}
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or key not in fields:
            raise BadInputError(f"--reg {item!r}: expected KEY=VALUE with a [registration] key")
        default = fields[key]
        try:
            out[key] = (value.lower() in ("1", "true")) if isinstance(default, bool) else type(default)(value)
        except ValueError:
            raise BadInputError(f"--reg {item!r}: bad value for {key}") from None
    problems: list[str] = []
    _check_values(Config(registration=RegistrationConfig(**out)), problems)
    if problems:
        raise BadInputError(f"--reg: {'; '.join(problems)}")
    return out


def _cache_dir(arg: str | None) -> Path:
    if arg:
        return Path(arg)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "edgeagent" / "bench"


#: Off a terminal, a bench's progress is a whole line at most this often (s): a log gets no \r-joined lines.
PROGRESS_LINE_S = 10.0
_last_line = [-float("inf")]


def _progress(msg: str) -> None:
    """One progress message: redrawn in place on a terminal, a whole line every PROGRESS_LINE_S off one."""
    if sys.stderr.isatty():
        sys.stderr.write(f"\r\x1b[2K{msg}")
    else:
        now = time.monotonic()
        if now - _last_line[0] < PROGRESS_LINE_S:
            return
        _last_line[0] = now
        sys.stderr.write(f"{msg}\n")
    sys.stderr.flush()


def ensure_sim(preset: str, seed: int, cache: Path) -> Path:
    """The cached simulated site of ``preset``/``seed``, generated when missing (``sim.json`` marks done)."""
    out = cache / f"sim-{preset}-{seed}"
    if not (out / "sim.json").exists():
        from edgeagent.sim.generate import generate

        sys.stderr.write(f"generating the {preset} simulated site in {out} ...\n")
        generate(out, preset=preset, seed=seed, progress=True)
    return out


def ensure_reference(sim_dir: Path, cache: Path | None = None, georef: str = "centres") -> Path:
    """A reference bundle of the sim's survey, built once and cached: georeferenced from the survey images'
    simulated consumer GPS (``georef = "gps"``, EXIF, as ``survey build --gps``) or from the simulator's
    exact camera centres (``"centres"``, ``--georef survey/gt/centres.csv``: the exact case)."""
    from edgeagent.errors import BadInputError

    if georef not in GEOREFS:
        raise BadInputError(f"--georef {georef!r}: expected one of {', '.join(GEOREFS)}")
    out = (cache or sim_dir.parent) / (f"{sim_dir.name}-ref" if georef == "centres" else f"{sim_dir.name}-ref-{georef}")
    if not (out / "reference.json").exists():
        from edgeagent.survey.build import BuildOptions, build_survey

        if georef == "gps":
            sys.stderr.write(f"building the reference bundle {out} (pycolmap SfM, --gps: the survey's simulated GPS) ...\n")
            opts = BuildOptions(gps=True, overwrite=True)
        else:
            sys.stderr.write(f"building the reference bundle {out} (pycolmap SfM, --georef GT centres) ...\n")
            opts = BuildOptions(georef=str(sim_dir / "survey" / "gt" / "centres.csv"), overwrite=True)
        build_survey(sim_dir / "survey" / "images", out, opts)
    if not (out / "descriptors.npy").exists():
        try:
            from edgeagent.survey.build import describe_bundle

            if describe_bundle(out, "vlad") != "vlad":
                raise RuntimeError("describe failed")
        except Exception as exc:  # noqa: BLE001 - retrieval is optional here: GT overlap picks instead
            sys.stderr.write(f"no global descriptors ({exc}); survey images chosen by ground-truth overlap\n")
    return out


def build_gt_reference(sim_dir: Path, out: Path, max_keypoints: int = 8000) -> Path:
    """An *oracle* reference bundle of the sim's survey: GT poses, SIFT keypoints, tie points from GT depth.

    Used only when the survey stage cannot build one (``--reference gt``): its tie points carry no SfM
    error, so figures made with it are optimistic and the bench output says so.
    """
    import cv2
    import pycolmap

    from edgeagent.sim.colmap_text import colmap_camera, read_model
    from edgeagent.survey.bundle import write_bundle

    gt_dir = sim_dir / "survey" / "gt"
    img_dir = sim_dir / "survey" / "images"
    cams, images = read_model(gt_dir)
    rec = pycolmap.Reconstruction()
    for cid, k in cams.items():
        model, params = colmap_camera(k)
        rec.add_camera_with_trivial_rig(pycolmap.Camera(model=model, width=k.width, height=k.height,
                                                        params=params, camera_id=cid))
    sift = cv2.SIFT_create(nfeatures=max_keypoints)
    features: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for im in images:
        k = cams[im.camera_id]
        bgr = cv2.imread(str(img_dir / im.name), cv2.IMREAD_GRAYSCALE)
        kps, desc = sift.detectAndCompute(bgr, None)
        xy = np.array([kp.pt for kp in kps], np.float64).reshape(-1, 2)
        depth = np.load(gt_dir / "depth" / (Path(im.name).stem + ".npy"))
        z = depth[np.clip(np.rint(xy[:, 1]).astype(int), 0, k.height - 1), np.clip(np.rint(xy[:, 0]).astype(int), 0, k.width - 1)]
        image = pycolmap.Image(name=im.name, keypoints=xy + 0.5, camera_id=im.camera_id, image_id=im.image_id)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(im.pose.matrix))
        pc = k.backproject(xy[:, 0] + 0.5, xy[:, 1] + 0.5, z)  # OpenCV keypoints: (0, 0) = top-left centre
        pw = (pc - im.pose.t) @ im.pose.R
        for idx in np.flatnonzero(np.isfinite(z) & (z > 0)):
            rec.add_point3D(pw[idx], pycolmap.Track([pycolmap.TrackElement(im.image_id, int(idx))]),
                            np.array([128, 128, 128], np.uint8))
        features[im.name] = (xy.astype(np.float32), np.clip(np.rint(desc), 0, 255).astype(np.uint8))
    manifest = {"source": {"kind": "sim-gt-oracle", "sim": str(sim_dir)},
                "georeference": {"method": "ground truth (oracle)", "residuals": {"median_m": 0.0, "max_m": 0.0}},
                "features": {"extractor": "opencv-sift", "normalization": "L2"}}  # fmt: skip
    return write_bundle(out, rec, features, img_dir, manifest, overwrite=True)


# ----------------------------------------------------------------------------------------- per frame


class Site:
    """Ground truth of a simulated site: frames, their GT poses and depths, GT clouds per stage."""

    def __init__(self, sim_dir: Path):
        from edgeagent.sim.colmap_text import read_model

        self.dir = Path(sim_dir)
        self.meta = json.loads((self.dir / "sim.json").read_text())
        self.aoi = tuple(float(v) for v in self.meta["site"]["aoi"])
        self.frames: list[dict[str, Any]] = []
        for cam in self.meta["cameras"]:
            cams, images = read_model(self.dir / cam["gt_dir"])
            poses = {im.name: im.pose.matrix for im in images}
            intrinsics = {im.name: cams[im.camera_id] for im in images}
            for f in cam["frames"]:
                name = Path(f["file"]).name
                self.frames.append({
                    "camera": cam["name"], "index": f["index"], "file": self.dir / cam["frames_dir"] / name,
                    "depth": self.dir / cam["gt_dir"] / "depth" / (Path(name).stem + ".npy"),
                    "stage": int(f["stage"]), "time_s": float(f["time_s"]), "cam_from_world": poses[name], "params": cam["params"],
                    "intrinsics": intrinsics[name],
                })  # fmt: skip
        self._gt: dict[Any, Any] = {}

    def gt_cloud(self, stage: int):
        from edgeagent.registration.metrics import GroundTruthCloud
        from edgeagent.sim.cloud import read_ply

        if stage not in self._gt:
            pts, _, _ = read_ply(self.dir / "gt" / f"cloud_{stage}.ply")
            self._gt[stage] = GroundTruthCloud(pts, self.aoi)
        return self._gt[stage]

    def dense_target(self, stage: int) -> np.ndarray:
        """The GT cloud of ``stage`` inside the AOI on a DENSE_VOXEL_M grid (the baselines' dense target)."""
        from edgeagent.cloudops import voxel_downsample

        key = ("dense", stage)
        if key not in self._gt:
            xyz = self.gt_cloud(stage).xyz
            self._gt[key], _ = voxel_downsample(xyz, np.zeros((len(xyz), 3), np.uint8), DENSE_VOXEL_M)
        return np.asarray(self._gt[key], np.float64)

    def pick(self, n: int) -> list[dict[str, Any]]:
        """``n`` frames spread evenly over all cameras' frames."""
        if n >= len(self.frames):
            return list(self.frames)
        idx = np.unique(np.linspace(0, len(self.frames) - 1, n).round().astype(int))
        return [self.frames[i] for i in idx]


#: ``survey_choice`` of a bench whose survey images came from the daemon's retriever, and of one that fell
#: back to the simulator's ground truth (no global descriptors in the bundle, or retrieval failed to load).
SURVEY_BY_RETRIEVAL = "retrieval"
SURVEY_BY_GT_OVERLAP = "ground-truth overlap"


def survey_picker(bundle: Any, cfg: Any) -> tuple[Any, str]:
    """How a bench chooses each frame's survey images: ``(pick, survey_choice)``.

    ``pick(rgb, frame) -> [name, ...]`` (best first) queries the daemon's retriever (``cfg.retrieval``'s
    top-k and re-ranking) when the bundle has global descriptors; only without them does it fall back to
    :func:`gt_overlap_survey` (the simulator's GT choosing the method's input: the figures are then
    optimistic, and ``survey_choice`` says so).
    """
    retriever = survey_retriever(bundle, cfg)

    def pick(rgb: np.ndarray, frame: dict[str, Any]) -> list[str]:
        if retriever is not None:
            return [c.name for c in retriever.query(rgb)]
        return gt_overlap_survey(bundle, frame)

    return pick, (SURVEY_BY_RETRIEVAL if retriever is not None else SURVEY_BY_GT_OVERLAP)


def survey_retriever(bundle: Any, cfg: Any) -> Any:
    """The daemon's retriever over ``bundle`` (``cfg.retrieval``'s top-k and re-ranking), or None (said on
    stderr) when the bundle has no global descriptors or the retriever cannot be made: a bench then chooses
    the survey images by :func:`gt_overlap_survey` and says so."""
    if bundle.descriptors is None:
        sys.stderr.write("the bundle has no global descriptors; survey images chosen by ground-truth overlap\n")
        return None
    try:
        from edgeagent.retrieval.retriever import Retriever

        return Retriever(bundle, top_k=cfg.retrieval.top_k, rerank=cfg.retrieval.rerank)
    except Exception as exc:  # noqa: BLE001 - retrieval is optional here: GT overlap picks instead
        sys.stderr.write(f"retrieval unavailable ({exc}); survey images chosen by ground-truth overlap\n")
        return None


def gt_overlap_survey(bundle: Any, frame: dict[str, Any], k: int = 3) -> list[str]:
    """Survey images that see most of the frame's GT surface (fallback when there is no retrieval)."""
    depth = np.load(frame["depth"])
    cfw = frame["cam_from_world"]
    h, w = depth.shape
    ys, xs = np.mgrid[0:h:16, 0:w:16]
    z = depth[ys, xs]
    ok = np.isfinite(z) & (z > 0)
    xs, ys, z = xs[ok], ys[ok], z[ok]
    pc = frame["intrinsics"].backproject(xs + 0.5, ys + 0.5, z)  # COLMAP: (0.5, 0.5) = top-left pixel centre
    pw = (pc - cfw[:, 3]) @ cfw[:, :3]
    scores = []
    for name in bundle.image_names:
        cam = bundle.camera(name)
        xc = pw @ cam.cam_from_world[:, :3].T + cam.cam_from_world[:, 3]
        uv = xc[:, :2] / np.maximum(xc[:, 2:], 1e-9) @ np.diag([cam.K[0, 0], cam.K[1, 1]]) + cam.K[:2, 2]
        vis = (xc[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        scores.append(vis.mean())
    order = np.argsort(-np.asarray(scores), kind="stable")[:k]
    return [bundle.image_names[i] for i in order]


def gt_scale(pair: Any, depth: np.ndarray, conf_threshold: float) -> float:
    """Metres per pointmap unit: median of GT depth / pointmap depth over the confident frame pixels."""
    h, w = pair.pts_frame.shape[:2]
    vv, uu = np.mgrid[0:h:2, 0:w:2]
    uv = np.stack([uu.ravel(), vv.ravel()], 1).astype(np.float64)
    xy = np.rint(pair.frame_map.to_original(uv)).astype(np.int64)
    dh, dw = depth.shape
    inside = (xy[:, 0] >= 0) & (xy[:, 0] < dw) & (xy[:, 1] >= 0) & (xy[:, 1] < dh)
    uv, xy = uv[inside].astype(np.int64), xy[inside]
    z_gt = depth[xy[:, 1], xy[:, 0]]
    z_pm = pair.pts_frame[uv[:, 1], uv[:, 0], 2]
    ok = (pair.conf_frame[uv[:, 1], uv[:, 0]] > conf_threshold) & np.isfinite(z_gt) & (z_gt > 0) & (z_pm > 0)
    return float(np.median(z_gt[ok] / z_pm[ok]))


def bench_frame(
    frame: dict[str, Any], ctx: dict[str, Any], methods: list[str], progress: Any = None
) -> dict[str, dict[str, Any]]:
    """Every method on one frame -> method -> {time_s, mean_m, ..., status}."""
    from edgeagent.cloudops import crop_aoi, voxel_downsample
    from edgeagent.geometry import apply_transform
    from edgeagent.oneshot import read_rgb
    from edgeagent.registration import register_frame, register_pair
    from edgeagent.registration.baselines import BASELINES, run_baseline
    from edgeagent.registration.common import pointmap_cloud
    from edgeagent.registration.dfm_ransac import registered_pointmap
    from edgeagent.registration.metrics import cloud_errors, pose_errors

    bundle, cfg, source, site = ctx["bundle"], ctx["cfg"], ctx["source"], ctx["site"]
    # The methods run in the bundle's frame; their clouds and poses are scored in the simulator's (georef.py).
    geo = ctx["georef"]
    reg = cfg.registration
    rgb = read_rgb(frame["file"])
    gt = site.gt_cloud(frame["stage"])
    cfw = frame["cam_from_world"]
    wfc_gt = np.eye(4)
    wfc_gt[:3, :3] = cfw[:, :3].T
    wfc_gt[:3, 3] = -cfw[:, :3].T @ cfw[:, 3]
    names = ctx["pick"](rgb, frame)
    out: dict[str, dict[str, Any]] = {}

    rng = np.random.default_rng(reg.seed)

    def record(method: str, seconds: float, cloud: np.ndarray, status: str = "ok", reason: str = "", pose=None):
        row: dict[str, Any] = {"time_s": seconds, "status": status, "reason": reason}
        if progress:
            progress(f"{method} {seconds:.2f} s")
        if status == "ok":
            # A seeded subset estimates the distance statistics to well under a millimetre, at a
            # fraction of the nearest-neighbour queries.
            if len(cloud) > EVAL_POINTS:
                cloud = cloud[rng.choice(len(cloud), EVAL_POINTS, replace=False)]
            row.update(cloud_errors(gt.distances(cloud)))
            if pose is not None:
                pe = pose_errors(pose[0], pose[1], cfw)
                row.update(centre_err_m=pe["centre_err_m"], rot_err_deg=pe["rotation_err_deg"])
        out[method] = row

    need_pair = any(m in methods for m in ("2dfm-ransac-sim3", "2dfm-ransac", *BASELINES))
    pm: dict[str, Any] = {}
    if need_pair:
        pair, truth = source.infer_with_truth(rgb, bundle.network_image(names[0]), survey_name=names[0])
        pm = outlier_counts(pair, truth, reg.conf_threshold)
    pnp_res, pnp_wall, pnp_cpu = None, 0.0, 0.0
    if "pnp" in methods or "2dfm-ransac" in methods:
        t0, c0 = time.perf_counter(), time.process_time()
        pnp_res = register_frame(rgb, bundle, names, cfg, method="pnp")
        pnp_wall, pnp_cpu = time.perf_counter() - t0, time.process_time() - c0

    def run_dfm(key: str, refine: str, prior: Any, extra_wall: float, extra_cpu: float) -> Any:
        # Three runs (deterministic, same result): median wall time and median CPU time of the process;
        # on a shared, oversubscribed machine the CPU time is the fairer figure of the two.
        c = dataclasses.replace(cfg, registration=dataclasses.replace(reg, pose_refine=refine))
        walls, cpus = [], []
        for _ in range(DFM_REPEATS):
            t0, c0 = time.perf_counter(), time.process_time()
            res = register_pair(pair, rgb, bundle, names[0], c, pose_prior=prior)
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
        record(key, float(np.median(walls)) + extra_wall, geo.points(res.cloud_xyz), res.status, res.reason,
               geo.pose(res.camera_centre, res.camera_rotation) if res.ok else None)
        out[key].update(n_pairs=res.n_pairs, n_inliers=res.n_inliers, inlier_rmse_m=res.inlier_rmse_m,
                        scale_spread=res.scale_spread, timings_ms=res.timings_ms,
                        cpu_s=float(np.median(cpus)) + extra_cpu, n_points=len(res.cloud_xyz),
                        ransac_mode=res.extras.get("ransac_mode"),
                        pose_refine=res.extras.get("pose_refine"), sim3=res.extras.get("sim3"),
                        cloud_filter=res.extras.get("cloud_filter"))
        return res, float(np.median(walls))

    if "2dfm-ransac-sim3" in methods:
        res, wall = run_dfm("2dfm-ransac-sim3", "none", None, 0.0, 0.0)
        if res.ok:
            raw, _ = pointmap_cloud(registered_pointmap(pair, res), pair.conf_frame, reg.conf_threshold, None,
                                    pair.frame_map, res.world_from_camera, aoi=cfg.site.aoi, voxel_m=reg.voxel_m,
                                    max_points=reg.max_points, seed=reg.seed)
            record("2dfm-ransac-sim3-unfiltered", wall, geo.points(raw), pose=geo.pose(res.camera_centre, res.camera_rotation))
        else:
            record("2dfm-ransac-sim3-unfiltered", wall, np.zeros((0, 3)), res.status, res.reason)
        pm.update(filter_counts(pair, truth, reg))
    if "2dfm-ransac" in methods:
        run_dfm("2dfm-ransac", "pnp", pnp_res, pnp_wall, pnp_cpu)
    baselines = [m for m in methods if m in BASELINES]
    if baselines:
        # Source: the confident frame pointmap at the GT scale, camera coordinates, same voxel as 2dfm's cloud,
        # through the same cloud filter as 2DFM-RANSAC's (so that the rows compare registrations, not filters).
        s = gt_scale(pair, np.load(frame["depth"]), reg.conf_threshold)
        mask = (pair.conf_frame > reg.conf_threshold) & np.isfinite(pair.pts_frame).all(-1)
        if reg.cloud_filter == "depth":
            mask &= _filter_mask(pair, reg)
        src, _ = voxel_downsample(pair.pts_frame[mask].astype(np.float64) * s,
                                  np.zeros((int(mask.sum()), 3), np.uint8), reg.voxel_m)
        src = src.astype(np.float64)
        targets = []
        if ctx.get("targets", "both") in ("sparse", "both"):
            targets.append(("", ctx["target"]))
        if ctx.get("targets", "both") in ("dense", "both"):
            targets.append((DENSE_SUFFIX, site.dense_target(frame["stage"])))
        for m in baselines:
            for suffix, target in targets:
                key = m + suffix
                t, secs = run_baseline(m, src, target, wfc_gt, seed=reg.seed, target_views=ctx["survey_centres"])
                cloud = apply_transform(t, src)
                record(key, secs, cloud[crop_aoi(cloud, site.aoi)], pose=(t[:3, 3], t[:3, :3]))
    if need_pair:
        # The floor: the frame's confident pointmap at the GT scale placed with the GT pose (pointmap error
        # only), with and without the cloud filter (the filter sees only the pointmap, never the truth).
        s = gt_scale(pair, np.load(frame["depth"]), reg.conf_threshold)
        for key, keep in (("gt-pose", None), ("gt-pose-filtered", _filter_mask(pair, reg))):
            m = (pair.conf_frame > reg.conf_threshold) & np.isfinite(pair.pts_frame).all(-1)
            if keep is not None:
                m &= keep
            floor, _ = voxel_downsample(pair.pts_frame[m].astype(np.float64) * s,
                                        np.zeros((int(m.sum()), 3), np.uint8), reg.voxel_m)
            record(key, 0.0, apply_transform(wfc_gt, floor.astype(np.float64)), pose=(wfc_gt[:3, 3], wfc_gt[:3, :3]))
    if "pnp" in methods:
        res, dt, cpu = pnp_res, pnp_wall, pnp_cpu
        record("pnp", dt, geo.points(res.cloud_xyz), res.status, res.reason,
               geo.pose(res.camera_centre, res.camera_rotation) if res.ok else None)
        out["pnp"].update(n_pairs=res.n_pairs, n_inliers=res.n_inliers, focal_px=res.extras.get("focal_px"),
                          reproj_rmse_px=res.extras.get("reproj_rmse_px"), cpu_s=cpu, n_points=len(res.cloud_xyz),
                          frame_size=[int(rgb.shape[1]), int(rgb.shape[0])], timings_ms=res.timings_ms)
    for key, row in out.items():
        row["survey_image"] = names[0]
        row["uses_ground_truth"] = ground_truth_flag(key)
    if pm:
        out["_pointmap"] = pm
    return out


def _filter_mask(pair: Any, reg: Any) -> np.ndarray:
    from edgeagent.registration.common import depth_consistency_mask

    mask, _ = depth_consistency_mask(pair.pts_frame, pair.conf_frame > reg.conf_threshold, sigmas=reg.cloud_filter_sigmas)
    return mask


def filter_counts(pair: Any, truth: Any, reg: Any) -> dict[str, int]:
    """Scoring of the cloud filter on the frame view (truth used here only): confident true-surface pixels
    kept, confident gross outliers removed."""
    conf = (pair.conf_frame > reg.conf_threshold) & truth.valid_frame
    keep = _filter_mask(pair, reg)
    out = truth.outlier_kind_frame > 0
    return {"surface_conf": int((conf & ~out).sum()), "surface_kept": int((conf & ~out & keep).sum()),
            "outlier_conf": int((conf & out).sum()), "outlier_removed": int((conf & out & ~keep).sum())}


def outlier_counts(pair: Any, truth: Any, conf_threshold: float) -> dict[str, Any]:
    """Injected gross outliers of one pair (both views) and how many pass ``conf > conf_threshold``, by kind."""
    from edgeagent.sim.pointmap_model import OUTLIER_KINDS

    out: dict[str, Any] = {"gross": 0, "above": 0, "valid": 0, "valid_above": 0}
    for conf, kind, valid in ((pair.conf_frame, truth.outlier_kind_frame, truth.valid_frame),
                              (pair.conf_survey, truth.outlier_kind_survey, truth.valid_survey)):
        above = conf > conf_threshold
        out["valid"] += int(valid.sum())
        out["valid_above"] += int((above & valid).sum())
        for code, name in OUTLIER_KINDS.items():
            sel = kind == code
            n, a = int(sel.sum()), int((sel & above).sum())
            out["gross"] += n
            out["above"] += a
            out[f"{name}_gross"] = out.get(f"{name}_gross", 0) + n
            out[f"{name}_above"] = out.get(f"{name}_above", 0) + a
    return out


# ------------------------------------------------------------------------------------------- the run


def run_bench(
    sim_dir: Path, reference: Path, n_frames: int, methods: list[str], seed: int = 0, progress: bool = True,
    checkpoint: Any = None, profile: str = "site", size: tuple[int, int] = (512, 384),
    overrides: dict[str, float] | None = None, reg_overrides: dict[str, Any] | None = None, targets: str = "both",
) -> dict[str, Any]:
    """Run the benchmark; return the JSON document (``methods``: medians over frames).

    ``profile``, ``size`` (W, H) and ``overrides`` configure the simulated pointmap model.

    ``checkpoint(doc)``, when given, receives the document over the frames done so far after each frame
    (a long run on a slow machine then leaves usable figures however far it got).
    """
    from edgeagent.cloudops import crop_aoi
    from edgeagent.config import Config, RegistrationConfig, SiteConfig
    from edgeagent.sim.pointmap_model import SimulatedPointmap
    from edgeagent.survey.bundle import ReferenceBundle

    site = Site(sim_dir)
    bundle = ReferenceBundle.load(reference)
    # The daemon's frame is the bundle's: the AOI carried into it; scores carried back (bench/georef.py).
    georef = bundle_to_site(bundle, sim_dir, exact=bool(_reference_georef(reference)["uses_ground_truth"]))
    cfg = Config(site=SiteConfig(aoi=aoi_in_bundle(site.aoi, georef)), registration=RegistrationConfig(
        **{"method": "2dfm-ransac", "seed": seed, **(reg_overrides or {})}))
    pick, survey_choice = survey_picker(bundle, cfg)

    # The baselines (GT scale, GT start: comparisons, not the daemon) run in the simulator's frame.
    target = georef.points(bundle.points_xyz)
    target = target[crop_aoi(target, site.aoi)]
    source = SimulatedPointmap(sim_dir, profile=profile, seed=seed, size=max(size), net_hw=(size[1], size[0]),
                               **(overrides or {}))
    # The survey cameras' centres: where the target's normals are oriented (the source's: its camera).
    centres = georef.points(np.array([-bundle.camera(n).cam_from_world[:, :3].T @ bundle.camera(n).cam_from_world[:, 3]
                                      for n in bundle.image_names]))
    ctx = {"georef": georef, "bundle": bundle, "cfg": cfg, "source": source, "site": site, "pick": pick, "target": target,
           "survey_centres": centres, "targets": targets}
    pm_info = {"georef": georef.info, "registration_overrides": dict(reg_overrides or {}), "profile": profile, "size": f"{size[0]}x{size[1]}", "overrides": dict(overrides or {}),
               "params": dict(source.params), "conf_threshold": cfg.registration.conf_threshold}
    frames = site.pick(n_frames)
    load0 = os.getloadavg()
    per_frame = []
    for i, f in enumerate(frames):
        label = f"bench registration: frame {i + 1}/{len(frames)} ({f['camera']} {f['index']})"
        if progress:
            _progress(label)
        rows = bench_frame(f, ctx, methods, (lambda msg, label=label: _progress(f"{label}: {msg}")) if progress else None)
        pm = rows.pop("_pointmap", None)
        per_frame.append({"camera": f["camera"], "frame": f["index"], "stage": f["stage"], "methods": rows,
                          "pointmap": pm})
        if checkpoint is not None:
            checkpoint(_document(site, sim_dir, reference, len(frames), methods, per_frame, survey_choice, load0,
                                 pm_info))
    if progress:
        sys.stderr.write("\n")
    return _document(site, sim_dir, reference, len(frames), methods, per_frame, survey_choice, load0, pm_info)


def _document(site, sim_dir, reference, n_frames, methods, per_frame, survey_choice, load0, pm_info=None) -> dict[str, Any]:
    from edgeagent.registration.baselines import BASELINES
    from edgeagent.registration.metrics import summarise

    pm_info = dict(pm_info or {})
    georef_info = pm_info.pop("georef", None)
    summary: dict[str, Any] = {}
    dense = [m + DENSE_SUFFIX for m in methods if m in BASELINES]
    for m in [*methods, *dense, "2dfm-ransac-sim3-unfiltered", "gt-pose", "gt-pose-filtered"]:
        rows = [pf["methods"][m] for pf in per_frame if m in pf["methods"]]
        if not rows:
            continue
        ok = [r for r in rows if r["status"] == "ok"]
        keys = list(STAT_KEYS) + list(POSE_KEYS) + (["cpu_s", "n_points"] if m in ("pnp", "2dfm-ransac", "2dfm-ransac-sim3") else [])
        s = summarise(ok, keys)
        s["time_s"] = float(np.median([r["time_s"] for r in rows]))
        s["frames_ok"] = len(ok)
        s["frames"] = len(rows)
        # The issue-31 shares (bench conditions' bands): frames within 5 cm / 0.5 deg, and ok frames further off
        # than 0.5 m / 2 deg (a wrong pose stored as right).
        posed = [r for r in ok if "centre_err_m" in r]
        s["within_5cm_0.5deg"] = sum(r["centre_err_m"] <= 0.05 and r["rot_err_deg"] <= 0.5 for r in posed)
        s["wrong_ok"] = sum(r["centre_err_m"] > WRONG_M or r["rot_err_deg"] > WRONG_DEG for r in posed)
        # The GT-pose rows place the pointmap with the simulator's pose and scale (a floor); the baselines get
        # its scale (ICP a start near its pose): never a method's figure (bench/methods.py).
        s["uses_ground_truth"] = ground_truth_flag(m)
        summary[m] = s
    counts = [pf["pointmap"] for pf in per_frame if pf.get("pointmap")]
    pointmap: dict[str, Any] = {"outliers_above_threshold": float("nan"), **pm_info}
    if counts:
        tot = {k: sum(c[k] for c in counts) for k in counts[0]}
        pointmap["outliers_above_threshold"] = tot["above"] / max(tot["gross"], 1)
        pointmap["gross_outlier_fraction"] = tot["gross"] / max(tot["valid"], 1)
        pointmap["valid_above_threshold"] = tot["valid_above"] / max(tot["valid"], 1)
        # The patchy profile's kinds only where it made them (the site and zero-shot reports stay as they were).
        pointmap["by_kind"] = {k[:-6]: {"gross": tot[k], "above_threshold": tot[k[:-6] + "_above"] / max(tot[k], 1)}
                               for k in tot if k.endswith("_gross")
                               and (tot[k] > 0 or k[:-6] in ("random", "flying", "repetition"))}
        pointmap["pairs"] = len(counts)
        if "surface_conf" in tot:
            pointmap["filter"] = {"surface_kept": tot["surface_kept"] / max(tot["surface_conf"], 1),
                                  "outliers_removed": tot["outlier_removed"] / max(tot["outlier_conf"], 1)}
    return {
        "profile": pm_info.get("profile"),
        "registration_overrides": pm_info.pop("registration_overrides", {}),
        "size": pm_info.get("size"),
        "pointmap": pointmap,
        "preset": site.meta.get("preset"),
        "sim": str(sim_dir),
        "reference": str(reference),
        "frames": len(per_frame),
        "frames_planned": n_frames,
        "survey_choice": survey_choice,
        "reference_kind": _reference_kind(reference),
        "reference_georef": _reference_georef(reference),
        "scored_through": georef_info,
        "simulated_pointmaps": True,
        "notes": [NOTE_SCALE, NOTE_DENSE, "figures are medians over frames; time_s of 2dfm-ransac-sim3 covers matching + "
                  "registration + cloud (pointmap inference excluded), of pnp the whole method, of "
                  "2dfm-ransac both (pnp once, then the pair placed on its pose)"],
        "labels": {m: METHODS[m].meaning for m in summary},
        "methods": summary,
        "cpus": os.cpu_count(),
        "load_avg": list(load0),
        "load_avg_end": list(os.getloadavg()),
        "per_frame": per_frame,
    }


def _reference_georef(reference: Path) -> dict[str, Any]:
    """How the reference was georeferenced (``reference.json["georeference"]["method"]``: ``centres`` from the
    simulator's exact camera centres, ``gps`` from the survey's simulated consumer GPS, ...) and whether that
    used the simulator's ground truth (the exact centres, or a GT oracle bundle)."""
    try:
        doc = json.loads((Path(reference) / "reference.json").read_text())
    except (OSError, ValueError):
        return {"method": "unknown", "uses_ground_truth": None}
    geo = doc.get("georeference") if isinstance(doc.get("georeference"), dict) else {}
    method = str(geo.get("method") or "unknown")
    src = str(geo.get("source") or "")
    oracle = _reference_kind(reference).startswith("GT oracle")
    exact = method == "centres" and src.replace("\\", "/").endswith("survey/gt/centres.csv")
    return {"method": method, "source": src or None, "uses_ground_truth": bool(oracle or exact)}


def _reference_kind(reference: Path) -> str:
    try:
        src = json.loads((Path(reference) / "reference.json").read_text()).get("source") or {}
    except (OSError, ValueError):
        return "unknown"
    return "GT oracle (optimistic)" if isinstance(src, dict) and src.get("kind") == "sim-gt-oracle" else "SfM"


def format_table(doc: dict[str, Any]) -> str:
    """The paper's Table 1 layout, ours beside the paper's figures, plus pose errors and the pointmap's outliers."""
    head = (f"{'':34s} {'init':>4s} {'time/s':>8s} {'mean/m':>7s} {'std/m':>7s} {'median/m':>8s} {'RMSE/m':>7s} "
            f"{'centre/m':>8s} {'rot/deg':>7s}  {'frames':>6s}   paper: time  RMSE")
    lines = [f"Table 1 on the synthetic site ({doc['preset']} preset, {doc['frames']} frames, simulated pointmaps "
             f"profile {doc.get('profile') or 'site'} at {doc.get('size') or '?'}, "
             f"{doc.get('reference_kind', 'SfM')} reference, survey images by {doc['survey_choice']})", head]
    for key, label, init in [*ROWS, *DENSE_ROWS, *EXTRA_ROWS[:1], ("gt-pose", "(GT pose, pointmap error only)", True),
                             *EXTRA_ROWS[1:]]:
        s = doc["methods"].get(key)
        if s is None:
            continue
        vals = " ".join(f"{s.get(k, float('nan')):{w}.3f}" for k, w in zip(STAT_KEYS, (8, 7, 7, 8, 7), strict=True))
        pose = f"{s.get('centre_err_m', float('nan')):8.3f} {s.get('rot_err_deg', float('nan')):7.3f}"
        paper = PAPER.get(key)
        ptxt = f"   {paper[0]:10.3f} {paper[4]:5.3f}" if paper else ""
        lines.append(f"{label:34s} {'yes' if init else 'no':>4s} {vals} {pose}  {s['frames_ok']:>3d}/{s['frames']:<3d}{ptxt}")
    for key in ("pnp", "2dfm-ransac", "2dfm-ransac-sim3"):
        s = doc["methods"].get(key)
        if s and "centre_err_m" in s and "cpu_s" in s:
            lines.append(f"{key}: camera-centre error median {s['centre_err_m']:.3f} m, rotation error median "
                         f"{s['rot_err_deg']:.3f} deg; time median {s['time_s']:.3f} s wall, "
                         f"{s['cpu_s']:.3f} s CPU; {s['n_points']:.0f} points per cloud; "
                         f"{s.get('within_5cm_0.5deg', 0)}/{s['frames']} frames within 5 cm / 0.5 deg, "
                         f"{s.get('wrong_ok', 0)} stored ok further than {WRONG_M:g} m / {WRONG_DEG:g} deg")
    pm = doc.get("pointmap") or {}
    if pm.get("pairs"):
        kinds = ", ".join(f"{k} {v['gross']} ({v['above_threshold']:.0%} above)" for k, v in pm["by_kind"].items())
        over = ", ".join(f"{k}={v:g}" for k, v in (pm.get("overrides") or {}).items()) or "none"
        lines.append(f"pointmap: {pm['gross_outlier_fraction']:.1%} of valid pixels are gross outliers; "
                     f"{pm['outliers_above_threshold']:.1%} of them above conf_threshold {pm['conf_threshold']:g} "
                     f"({kinds}); {pm['valid_above_threshold']:.1%} of valid pixels above it; overrides: {over}")
        if pm.get("filter"):
            lines.append(f"cloud filter (frame view, scored with the truth): {pm['filter']['surface_kept']:.1%} of the "
                         f"confident true-surface pixels kept, {pm['filter']['outliers_removed']:.1%} of the confident "
                         f"gross outliers removed")
    geo, via = doc.get("reference_georef") or {}, doc.get("scored_through") or {}
    if via and not via.get("identity"):
        lines.append(f"reference georeferenced by {geo.get('method')}: scored through the survey cameras' similarity onto "
                     f"the simulator's frame (shift {via['shift_m']:.2f} m, rotation {via['rotation_deg']:.3f} deg, scale "
                     f"{via['scale']:.5f}, residual median {via['residual_median_m']:.4f} m); the methods ran in the "
                     "bundle's frame")
    elif geo:
        lines.append(f"reference georeferenced by {geo.get('method')} (exact: used as it is)")
    if doc.get("registration_overrides"):
        lines.append("registration overrides: " + ", ".join(f"{k}={v}" for k, v in doc["registration_overrides"].items()))
    if "load_avg" in doc:
        lines.append(f"machine: {doc.get('cpus')} CPUs, load average {doc['load_avg'][0]:.1f} at the start and "
                     f"{doc['load_avg_end'][0]:.1f} at the end (wall times on a shared machine)")
    lines.extend(f"note: {n}" for n in doc["notes"])
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from edgeagent.errors import BadInputError
    from edgeagent.registration.baselines import BASELINES

    all_methods = [*BASELINES, "2dfm-ransac-sim3", "2dfm-ransac", "pnp"]
    methods = all_methods if args.methods == "all" else [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = [m for m in methods if m not in all_methods]
    if unknown:
        moved = "".join(f"; {m} is now {RENAMED[m]}" for m in unknown if m in RENAMED)
        raise BadInputError(f"--methods: unknown {', '.join(unknown)} (known: {', '.join(all_methods)}){moved} "
                            "(one meaning per label across benches: edgeagent/bench/methods.py)")
    size = parse_size(args.size)
    overrides = parse_overrides(args.set_params, args.profile)
    reg_overrides = parse_reg_overrides(args.reg_params)
    cache = _cache_dir(args.cache)
    sim_dir = Path(args.sim) if args.sim else ensure_sim(args.preset, args.seed, cache)
    if not (sim_dir / "sim.json").exists():
        raise BadInputError(f"{sim_dir}: not a simulated site (no sim.json)")
    if args.reference == "gt":
        reference = cache / f"{sim_dir.name}-gtref"
        if not (reference / "reference.json").exists():
            build_gt_reference(sim_dir, reference)
    else:
        reference = Path(args.reference) if args.reference else ensure_reference(sim_dir, cache, args.georef)

    def checkpoint(doc: dict[str, Any]) -> None:
        if args.json:
            Path(args.json).write_text(json.dumps(doc, indent=1, default=json_default) + "\n")

    doc = run_bench(sim_dir, reference, args.frames, methods, seed=args.seed, checkpoint=checkpoint,
                    profile=args.profile, size=size, overrides=overrides, reg_overrides=reg_overrides,
                    targets=args.targets)
    print(format_table(doc))
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=1, default=json_default) + "\n")
        sys.stderr.write(f"wrote {args.json}\n")
    return 0

