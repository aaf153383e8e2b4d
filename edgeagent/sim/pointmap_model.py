"""The simulated pointmap model: ground-truth geometry of the synthetic site through a documented error model.

It stands in for a DUSt3R-class network on (frame, survey image) pairs *of a simulated site only*, for the
benchmark and the demo. It is never presented as a network: its name and every output's ``source`` are
``"simulated"``. The error model and the reasoning behind each parameter are in docs/sim.md.

How a pair is made:

1. The frame is identified from its pixels (the daemon feeds decoded RTSP frames, so no exact hash): a
   64x36 grey thumbnail is compared with those of every ground-truth frame of every camera; the nearest
   wins, and SimError is raised when nothing is close. The survey image is identified by ``survey_name``.
2. Both images are mapped to the network resolution exactly as the ONNX path does
   (:func:`edgeagent.pointmap.preprocess.resize_and_crop`: long side 512, both views at the frame's H, W,
   cover-and-centre-crop), so the :class:`ImageMapping` of each view is the ONNX one.
3. Each network pixel is back-projected through its view's ground-truth camera and depth map and expressed
   in the frame camera's coordinates (x right, y down, z forward, metres).
4. Errors, per view: a smooth low-frequency warp (relative depth scaling plus lateral bend), per-pixel
   depth-proportional noise, a few percent gross outliers (more likely at depth edges); for the survey
   view also a small rigid error of its pose relative to the frame (the network's relative-pose error).
   Then one unknown global scale for both views (DUSt3R's output is normalised, not metric).
5. Confidence ``1 + exp(x)`` (DUSt3R's ``conf_mode=exp``), ``x`` falling with the injected error (plus
   noise). Pixels where nothing was hit (sky) get finite far points along their ray and confidence 1.0.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from edgeagent.errors import SimError
from edgeagent.pointmap.base import ImageMapping, PairPointmaps
from edgeagent.sim.render import Intrinsics

__all__ = ["SimulatedPointmap", "SimTruth", "ERROR_MODEL", "PROFILES", "frame_thumbnail"]

#: Error-model profiles (see docs/sim.md for the reasoning). ``site`` is the default: per-point errors
#: of ~0.6 % of depth (0.2-0.4 m at the crane cameras' 30-60 m ranges, the order of the paper's 0.358 m
#: registration RMSE);
#: ``zero-shot`` follows DUSt3R's published zero-shot multi-view depth errors (Wang et al., CVPR 2024,
#: Table 3: 512 model, about 3-5 % mean relative error on ETH3D / T&T / DTU / ScanNet).
PROFILES: dict[str, dict[str, float]] = {
    "site": {
        "noise_rel": 0.005,  # per-pixel Gaussian, std as a fraction of depth (along the ray; lateral half)
        "warp_rel": 0.004,  # smooth warp, RMS relative depth scaling over the image (lateral bend half)
        "warp_cells": 3.0,  # the warp's control grid is warp_cells x warp_cells over the image
        "outlier_frac": 0.03,  # fraction of valid pixels that are gross outliers
        "outlier_min_rel": 0.15,  # an outlier's depth is scaled by 1 +- U(min, max) (max < 1)
        "outlier_max_rel": 0.8,
        "pose_rot_deg": 0.3,  # survey view: RMS rotation error of its pose relative to the frame (deg)
        "pose_trans_rel": 0.003,  # survey view: translation error as a fraction of the mean frame depth
        "scale_log_sigma": 0.3,  # global scale: exp(N(0, s)) around 1 / mean distance (DUSt3R normalisation)
        "conf_max": 30.0,  # confidence of an error-free pixel (1 + exp(x) with x = log(conf_max - 1))
        "conf_slope": 1.0,  # x falls by conf_slope per unit of (error / expected error)
        "conf_noise": 0.3,  # std of the noise on x
    },
    "zero-shot": {
        "noise_rel": 0.025,
        "warp_rel": 0.02,
        "warp_cells": 3.0,
        "outlier_frac": 0.05,
        "outlier_min_rel": 0.15,
        "outlier_max_rel": 0.8,
        "pose_rot_deg": 2.0,
        "pose_trans_rel": 0.02,
        "scale_log_sigma": 0.3,
        "conf_max": 30.0,
        "conf_slope": 1.0,
        "conf_noise": 0.3,
    },
}

#: What sim.json records about the model (the default profile; the model reads its own parameters).
ERROR_MODEL: dict[str, Any] = {"name": "simulated", "default_profile": "site", "profiles": PROFILES}

_THUMB = (64, 36)
#: RMS difference (in units of the thumbnail's own contrast) above which a frame matches nothing.
MATCH_THRESHOLD = 0.35


def frame_thumbnail(rgb: np.ndarray) -> np.ndarray:
    """Contrast-normalised 64x36 grey thumbnail of an RGB uint8 image, flattened (float32)."""
    grey = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
    t = cv2.resize(grey, _THUMB, interpolation=cv2.INTER_AREA).astype(np.float32).ravel()
    t -= t.mean()
    return t / max(float(t.std()), 1e-3)


@dataclass(frozen=True)
class SimTruth:
    """Ground truth behind one simulated pair (for benchmarks and tests; metres, frame camera coordinates).

    ``scale``: output units per metre (``pts_frame ~ scale * gt_frame``). ``gt_*``: (H, W, 3) float32,
    NaN where nothing was hit; ``valid_*``: hit masks; ``outlier_*``: injected gross outliers.
    ``frame_cam_from_world`` / ``survey_cam_from_world``: (3, 4) site frame -> camera; ``frame_K`` /
    ``survey_K``: ground-truth calibration matrices at the sizes the images were given in, and
    ``frame_camera`` / ``survey_camera`` the full intrinsics there (with the radial distortion, if any).
    """

    camera: str
    frame_index: int
    match_distance: float
    survey_name: str
    scale: float
    gt_frame: np.ndarray
    gt_survey: np.ndarray
    valid_frame: np.ndarray
    valid_survey: np.ndarray
    outlier_frame: np.ndarray
    outlier_survey: np.ndarray
    frame_cam_from_world: np.ndarray
    survey_cam_from_world: np.ndarray
    frame_K: np.ndarray
    survey_K: np.ndarray
    frame_camera: Intrinsics
    survey_camera: Intrinsics


@dataclass(frozen=True)
class _View:
    cam: Intrinsics  # at the ground-truth image size
    R: np.ndarray
    t: np.ndarray
    depth_path: Path


class SimulatedPointmap:
    """Pointmap source for a simulated site (``name = "simulated"``); see the module docstring.

    ``sim_dir``: a folder written by ``edgeagent sim generate``. ``profile``: ``site`` (default) or
    ``zero-shot``; ``overrides`` replace single parameters. ``seed`` makes the errors deterministic:
    the same (seed, frame, survey image) always gives the same output. ``size``: network long side (512);
    ``net_hw``: a static (H, W) like an exported ONNX model's, default the frame's upstream size.
    """

    name = "simulated"

    def __init__(
        self,
        sim_dir: Path | str,
        *,
        profile: str = "site",
        seed: int = 0,
        size: int = 512,
        net_hw: tuple[int, int] | None = None,
        **overrides: float,
    ):
        from edgeagent.sim.colmap_text import read_model

        self.sim_dir = Path(sim_dir)
        meta_path = self.sim_dir / "sim.json"
        try:
            self.meta = json.loads(meta_path.read_text())
        except (OSError, ValueError) as e:
            raise SimError(f"{meta_path}: cannot read the simulated site's sim.json: {e}") from e
        if profile not in PROFILES:
            raise SimError(f"simulated pointmap: unknown profile {profile!r}; expected one of {', '.join(PROFILES)}")
        unknown = sorted(set(overrides) - set(PROFILES[profile]))
        if unknown:
            raise SimError(f"simulated pointmap: unknown error-model parameter(s) {', '.join(unknown)}")
        self.profile = profile
        self.params = {**PROFILES[profile], **{k: float(v) for k, v in overrides.items()}}
        self.seed = int(seed)
        self.size = int(size)
        self.net_hw = net_hw

        cams, images = read_model(self.sim_dir / "survey" / "gt")
        self._survey: dict[str, _View] = {}
        self._survey_index: dict[str, int] = {}
        for k, im in enumerate(images):
            c = cams[im.camera_id]
            depth = self.sim_dir / "survey" / "gt" / "depth" / f"{Path(im.name).stem}.npy"
            view = _View(c, im.pose.R, im.pose.t, depth)
            self._survey[im.name] = view
            self._survey[Path(im.name).stem] = view
            self._survey_index[im.name] = self._survey_index[Path(im.name).stem] = k

        self._frames: list[tuple[str, int, _View]] = []
        thumbs = []
        cached = _load_thumbs(self.sim_dir / "gt" / "frame_thumbs.npz")
        for cam in self.meta["cameras"]:
            gt = self.sim_dir / cam["gt_dir"]
            ccams, cimages = read_model(gt)
            by_name = {im.name: im for im in cimages}
            for fr in cam["frames"]:
                fname = Path(fr["file"]).name
                im = by_name.get(fname)
                if im is None:
                    raise SimError(f"{gt / 'images.txt'}: no ground truth for frame {fname}")
                view = _View(ccams[im.camera_id], im.pose.R, im.pose.t, gt / "depth" / f"{Path(fname).stem}.npy")
                self._frames.append((cam["name"], int(fr["index"]), view))
                key = f"{cam['name']}/{fname}"
                if key in cached:
                    thumbs.append(cached[key])
                    continue
                path = self.sim_dir / cam["frames_dir"] / fname
                bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
                if bgr is None:
                    raise SimError(f"{path}: cannot read ground-truth frame")
                thumbs.append(frame_thumbnail(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)))
        if not self._frames:
            raise SimError(f"{meta_path}: the simulated site has no camera frames")
        self._thumbs = np.stack(thumbs)
        self._cam_index = {c["name"]: i for i, c in enumerate(self.meta["cameras"])}

    # -- identification -------------------------------------------------------------------------------

    def identify(self, frame_rgb: np.ndarray) -> tuple[str, int, float]:
        """``(camera name, frame index, distance)`` of the ground-truth frame nearest to ``frame_rgb``.

        Raises SimError when the nearest is farther than ``MATCH_THRESHOLD`` (not a frame of this site).
        """
        t = frame_thumbnail(frame_rgb)
        d = np.sqrt(np.mean((self._thumbs - t) ** 2, axis=1))
        k = int(np.argmin(d))
        cam, idx, _ = self._frames[k]
        if d[k] > MATCH_THRESHOLD:
            raise SimError(
                f"simulated pointmap: the frame matches no ground-truth frame of {self.sim_dir} "
                f"(nearest {cam} frame {idx} at distance {d[k]:.3f} > {MATCH_THRESHOLD})"
            )
        return cam, idx, float(d[k])

    # -- inference ------------------------------------------------------------------------------------

    def infer(self, frame_rgb: np.ndarray, survey_rgb: np.ndarray, *, survey_name: str | None = None) -> PairPointmaps:
        """Simulated pointmaps of (frame, survey image ``survey_name``); see :class:`PointmapSource`."""
        return self.infer_with_truth(frame_rgb, survey_rgb, survey_name=survey_name)[0]

    def infer_with_truth(
        self, frame_rgb: np.ndarray, survey_rgb: np.ndarray, *, survey_name: str | None = None
    ) -> tuple[PairPointmaps, SimTruth]:
        """Like :meth:`infer`, also returning the :class:`SimTruth` behind the output."""
        from edgeagent.pointmap.preprocess import resize_and_crop, upstream_shape

        if survey_name is None:
            raise SimError("simulated pointmap: survey_name is required (the survey image's file name)")
        sview = self._survey.get(survey_name) or self._survey.get(Path(survey_name).name)
        if sview is None:
            raise SimError(f"simulated pointmap: no survey image {survey_name!r} in {self.sim_dir / 'survey' / 'gt'}")
        cam, fidx, dist = self.identify(frame_rgb)
        fview = next(v for c, i, v in self._frames if c == cam and i == fidx)

        net_hw = self.net_hw or upstream_shape(frame_rgb.shape[1], frame_rgb.shape[0], self.size)
        _, fmap = resize_and_crop(frame_rgb, self.size, net_hw)
        _, smap = resize_and_crop(survey_rgb, self.size, net_hw)
        H, W = net_hw
        p = self.params
        sidx = self._survey_index.get(survey_name, self._survey_index.get(Path(survey_name).name, 0))
        rng = np.random.default_rng([self.seed, self._cam_index[cam], fidx, sidx])

        # Ground truth at the network pixels, each view in its own camera (metres).
        xf, vf, Kf = _backproject(fview, fmap, frame_rgb.shape)
        xs, vs, Ks = _backproject(sview, smap, survey_rgb.shape)
        df = np.where(vf, xf[..., 2], np.nan)
        ds = np.where(vs, xs[..., 2], np.nan)

        # Errors in each view's own camera, proportional to its own depth.
        ef, of = _corrupt(xf, vf, p, rng, (H, W))
        es, os_ = _corrupt(xs, vs, p, rng, (H, W))

        # Survey view into the frame camera: T_f * T_s^-1, plus the relative-pose error.
        r_fs = fview.R @ sview.R.T
        t_fs = fview.t - r_fs @ sview.t
        mean_depth = float(np.nanmean(df)) if np.any(vf) else 10.0
        dr = _small_rotation(rng, p["pose_rot_deg"])
        dt = rng.standard_normal(3) * p["pose_trans_rel"] * mean_depth / np.sqrt(3)
        gt_s_in_f = xs @ r_fs.T + t_fs
        pred_s_in_f = es @ (dr @ r_fs).T + (dr @ t_fs + dt)

        # Per-pixel error (metres) relative to the expected error, for the confidence.
        expected = np.hypot(p["noise_rel"], p["warp_rel"])
        err_f = np.linalg.norm(ef - xf, axis=-1) / np.where(vf, df, 1.0)
        err_s = np.linalg.norm(pred_s_in_f - gt_s_in_f, axis=-1) / np.where(vs, ds, 1.0)
        conf_f = _confidence(err_f, vf, expected, p, rng)
        conf_s = _confidence(err_s, vs, expected, p, rng)

        # Sky: finite far points along each pixel's ray, confidence exactly 1.
        far = 3.0 * float(np.nanmax(np.concatenate([df[vf], np.linalg.norm(gt_s_in_f[vs], axis=-1)]))) if (
            np.any(vf) or np.any(vs)) else 1000.0  # fmt: skip
        ef = np.where(vf[..., None], ef, _rays(fmap, Kf, far))
        sky_s = _rays(smap, Ks, far) @ (dr @ r_fs).T + (dr @ t_fs + dt)
        pred_s_in_f = np.where(vs[..., None], pred_s_in_f, sky_s)

        # One unknown global scale, DUSt3R-style normalisation by the mean distance of valid points.
        dists = np.concatenate([np.linalg.norm(xf[vf], axis=-1), np.linalg.norm(gt_s_in_f[vs], axis=-1)])
        base = 1.0 / float(np.mean(dists)) if dists.size else 1.0
        scale = base * float(np.exp(rng.normal(0.0, p["scale_log_sigma"])))

        nanv = np.float32(np.nan)
        truth = SimTruth(
            camera=cam, frame_index=fidx, match_distance=dist, survey_name=survey_name, scale=scale,
            gt_frame=np.where(vf[..., None], xf, nanv).astype(np.float32),
            gt_survey=np.where(vs[..., None], gt_s_in_f, nanv).astype(np.float32),
            valid_frame=vf, valid_survey=vs, outlier_frame=of, outlier_survey=os_,
            frame_cam_from_world=np.hstack([fview.R, fview.t[:, None]]),
            survey_cam_from_world=np.hstack([sview.R, sview.t[:, None]]),
            frame_K=Kf.K, survey_K=Ks.K, frame_camera=Kf, survey_camera=Ks,
        )  # fmt: skip
        out = PairPointmaps(
            pts_frame=(ef * scale).astype(np.float32),
            pts_survey=(pred_s_in_f * scale).astype(np.float32),
            conf_frame=conf_f,
            conf_survey=conf_s,
            frame_map=fmap,
            survey_map=smap,
            source="simulated",
        )
        return out, truth


def _load_thumbs(path: Path) -> dict[str, np.ndarray]:
    """Thumbnails written by generate (``gt/frame_thumbs.npz``: keys, thumbs); {} if absent."""
    if not path.exists():
        return {}
    try:
        with np.load(path) as z:
            return dict(zip(z["keys"].tolist(), z["thumbs"], strict=True))
    except (OSError, ValueError, KeyError) as e:
        raise SimError(f"{path}: cannot read frame thumbnails: {e}") from e


def _net_pixels_original(m: ImageMapping) -> np.ndarray:
    """Original-image pixel coordinates (ImageMapping convention) of every network pixel, (H, W, 2)."""
    u, v = np.meshgrid(np.arange(m.net_w, dtype=np.float64), np.arange(m.net_h, dtype=np.float64))
    return m.to_original(np.stack([u.ravel(), v.ravel()], 1)).reshape(m.net_h, m.net_w, 2)


def _backproject(
    view: _View, m: ImageMapping, shape: tuple[int, ...]
) -> tuple[np.ndarray, np.ndarray, Intrinsics]:
    """GT points (H, W, 3) in the view's camera (metres), hit mask (H, W), and the intrinsics at the given
    size: each network pixel's true (undistorted) ray at the GT z-depth."""
    try:
        depth = np.load(view.depth_path)
    except (OSError, ValueError) as e:
        raise SimError(f"{view.depth_path}: cannot read ground-truth depth: {e}") from e
    w0, h0 = view.cam.width, view.cam.height
    cam = view.cam.scaled(shape[1], shape[0])
    xy = _net_pixels_original(m)
    # The given image may be smaller than the GT one: look the depth up at the GT resolution.
    gx = (xy[..., 0] + 0.5) * (w0 / shape[1]) - 0.5
    gy = (xy[..., 1] + 0.5) * (h0 / shape[0]) - 0.5
    ix = np.clip(np.rint(gx).astype(np.int64), 0, w0 - 1)
    iy = np.clip(np.rint(gy).astype(np.int64), 0, h0 - 1)
    d = depth[iy, ix].astype(np.float64)
    return cam.backproject(xy[..., 0] + 0.5, xy[..., 1] + 0.5, d), d > 0, cam


def _rays(m: ImageMapping, cam: Intrinsics, depth: float) -> np.ndarray:
    """Points (H, W, 3) at z-depth ``depth`` on every network pixel's ray (``cam`` at the given size)."""
    xy = _net_pixels_original(m)
    return cam.backproject(xy[..., 0] + 0.5, xy[..., 1] + 0.5, float(depth))


def _smooth_field(rng: np.random.Generator, hw: tuple[int, int], cells: float) -> np.ndarray:
    """Smooth random field over the image, unit RMS (bicubic from a coarse control grid)."""
    n = max(2, int(round(cells)) + 1)
    g = rng.standard_normal((n, n)).astype(np.float32)
    f = cv2.resize(g, (hw[1], hw[0]), interpolation=cv2.INTER_CUBIC).astype(np.float64)
    return f / max(float(np.sqrt(np.mean(f**2))), 1e-9)


def _corrupt(
    x: np.ndarray, valid: np.ndarray, p: dict, rng: np.random.Generator, hw: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Warp, noise and outliers applied to GT points of one view (its own camera). Returns (points, outliers)."""
    d = x[..., 2]
    warp = _smooth_field(rng, hw, p["warp_cells"]) * p["warp_rel"]
    bend_x = _smooth_field(rng, hw, p["warp_cells"]) * p["warp_rel"] * 0.5
    bend_y = _smooth_field(rng, hw, p["warp_cells"]) * p["warp_rel"] * 0.5
    along = rng.standard_normal(hw) * p["noise_rel"]
    lat = rng.standard_normal((*hw, 2)) * p["noise_rel"] * 0.5
    y = x * (1.0 + warp + along)[..., None]
    y[..., 0] += (bend_x + lat[..., 0]) * d
    y[..., 1] += (bend_y + lat[..., 1]) * d
    # Gross outliers, twice as likely at depth discontinuities (where networks blur fg and bg).
    logd = np.log(np.where(valid, d, 1.0)).astype(np.float32)
    edge = (np.abs(cv2.Laplacian(logd, cv2.CV_32F)) > 0.05) | ~valid
    edge = cv2.dilate(edge.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & valid
    w = np.where(edge, 2.0, 1.0) * valid
    prob = np.clip(w * (p["outlier_frac"] * valid.sum() / max(float(w.sum()), 1.0)), 0, 1)
    out = (rng.random(hw) < prob) & valid
    factor = 1.0 + rng.uniform(p["outlier_min_rel"], p["outlier_max_rel"], hw) * rng.choice([-1.0, 1.0], hw)
    y[out] *= factor[out][:, None]
    return y, out


def _small_rotation(rng: np.random.Generator, rms_deg: float) -> np.ndarray:
    from edgeagent.geometry import rotation_from_axis_angle

    axis = rng.standard_normal(3)
    angle = np.radians(rms_deg) * abs(rng.standard_normal())
    return rotation_from_axis_angle(axis, angle)


def _confidence(err: np.ndarray, valid: np.ndarray, expected: float, p: dict, rng: np.random.Generator) -> np.ndarray:
    """DUSt3R-style ``1 + exp(x)``; x falls with the error (in units of the expected error)."""
    x = np.log(p["conf_max"] - 1.0) - p["conf_slope"] * err / expected + rng.normal(0.0, p["conf_noise"], err.shape)
    x = np.clip(x, np.log(0.01), 20.0)
    conf = 1.0 + np.exp(x)
    return np.where(valid, conf, 1.0).astype(np.float32)
