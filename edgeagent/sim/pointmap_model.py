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
4. Confidence ``1 + exp(x)`` (DUSt3R's ``conf_mode=exp``), computed first, from what a network can see
   and nothing else (:class:`Cues`: depth-edge proximity, grazing angle, distance, local image texture,
   distance to the image border), plus noise from its own random stream: :func:`confidence_from_cues`
   never receives an injected error. Pixels where nothing was hit (sky) get finite far points along their
   ray and confidence 1.0.
5. Errors, per view: a smooth low-frequency warp (relative depth scaling plus lateral bend), per-pixel
   depth-proportional noise; gross outliers of three kinds: flying pixels (depth blended across a depth
   edge), random ones (likelier where the cues say the image is hard, at the rate a confidence-calibrated
   network would have there) and, in the survey view, repeated elements (a column given the place of its
   neighbour one bay over); a per-view error of the implied focal length (lateral coordinates scaled
   against depth: no Sim3 absorbs it); for the survey view also a small rigid error of its pose relative
   to the frame (the network's relative-pose error). Then one unknown global scale for both views
   (DUSt3R's output is normalised, not metric). Gross outliers that look easy keep a high confidence.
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

__all__ = [
    "SimulatedPointmap", "SimTruth", "Cues", "ERROR_MODEL", "PROFILES", "OUTLIER_KINDS", "frame_thumbnail",
    "visible_cues", "confidence_from_cues",
]

#: Error-model profiles. Every number and where it comes from is in docs/sim.md ("Why these values");
#: none was fitted to a benchmark figure. ``site`` is the default (a network that works well on this kind
#: of site); ``zero-shot`` follows DUSt3R's published zero-shot multi-view depth errors (Wang et al.,
#: CVPR 2024: 512 model, about 3-5 % mean relative error on ETH3D / T&T / DTU / ScanNet).
PROFILES: dict[str, dict[str, float]] = {
    "site": {
        "noise_rel": 0.005,  # per-pixel Gaussian, std as a fraction of depth (along the ray; lateral half)
        "warp_rel": 0.004,  # smooth warp, RMS relative depth scaling over the image (lateral bend half)
        "warp_cells": 3.0,  # the warp's control grid is warp_cells x warp_cells over the image
        "outlier_frac": 0.03,  # random gross outliers: fraction of valid pixels, likelier where the image is hard
        "outlier_min_rel": 0.15,  # a random outlier's depth is scaled by 1 +- U(min, max) (max < 1)
        "outlier_max_rel": 0.8,
        "edge_jump_rel": 0.05,  # a depth edge: neighbouring network pixels' depths differ by more than this
        "gross_rel": 0.03,  # a flying pixel moved by at least this fraction of its depth is a gross outlier
        "flying_frac": 0.5,  # fraction of edge pixels whose depth is blended between the two sides
        "repeat_frac": 0.1,  # survey view: fraction of visible repeated elements (columns) put one bay over
        "focal_rel": 0.02,  # per view and pair: the pointmap's implied focal is f * (1 + N(0, focal_rel))
        "pose_rot_deg": 0.3,  # survey view: RMS rotation error of its pose relative to the frame (deg)
        "pose_trans_rel": 0.003,  # survey view: translation error as a fraction of the mean frame depth
        "scale_log_sigma": 0.3,  # global scale: exp(N(0, s)) around 1 / mean distance (DUSt3R normalisation)
        "conf_max": 30.0,  # confidence of an easy pixel (1 + exp(x) with x = log(conf_max - 1))
        "conf_slope": 1.0,  # multiplies the whole visible-difficulty term (0: confidence ignores the image)
        "conf_w_edge": 2.5,  # difficulty weights of the visible cues (each cue in [0, 1], distance >= 0)
        "conf_w_grazing": 2.0,
        "conf_w_texture": 1.5,
        "conf_w_border": 1.0,
        "conf_w_distance": 1.0,
        "conf_noise": 0.5,  # std of the noise on x (what the cues do not explain)
    },
    "zero-shot": {
        "noise_rel": 0.025,
        "warp_rel": 0.02,
        "warp_cells": 3.0,
        "outlier_frac": 0.05,
        "outlier_min_rel": 0.15,
        "outlier_max_rel": 0.8,
        "edge_jump_rel": 0.05,
        "gross_rel": 0.03,
        "flying_frac": 1.0,
        "repeat_frac": 0.25,
        "focal_rel": 0.05,
        "pose_rot_deg": 2.0,
        "pose_trans_rel": 0.02,
        "scale_log_sigma": 0.3,
        "conf_max": 30.0,
        "conf_slope": 1.0,
        "conf_w_edge": 2.5,
        "conf_w_grazing": 2.0,
        "conf_w_texture": 1.5,
        "conf_w_border": 1.0,
        "conf_w_distance": 1.0,
        "conf_noise": 0.5,
    },
}

#: Codes of ``SimTruth.outlier_kind_*``: which mechanism made a gross outlier (0: none); 4-7 only in the
#: ``patchy`` profile (:func:`_patch_failures`).
OUTLIER_KINDS = {1: "random", 2: "flying", 3: "repetition", 4: "object", 5: "sky_bleed", 6: "thin", 7: "reflective"}

#: What sim.json records about the model (the default profile; the model reads its own parameters). The
#: profiles of the site generator's own era only, so that adding a profile leaves ``sim generate``'s output
#: as it was.
ERROR_MODEL: dict[str, Any] = {"name": "simulated", "default_profile": "site", "profiles": dict(PROFILES)}

#: ``patchy``: the ``site`` profile with failures that come in patches, as a network's do (docs/sim.md
#: "Correlated failures: the patchy profile"), and a confidence whose edge cue comes from the image's own
#: gradients (never from the true depth edges) plus a saturation cue. Each patch mechanism draws from its
#: own random stream, so the site profile's output is unchanged.
PROFILES["patchy"] = {
    **PROFILES["site"],
    "patch_object_frac": 0.05,  # fraction of object-sized segments (0.01-5 % of the view) put at a wrong depth
    "patch_object_min_rel": 0.1,  # ... their depth scaled by 1 +- U(min, max), the whole segment alike
    "patch_object_max_rel": 0.4,
    "sky_bleed_px": 3.0,  # a band this wide (network px) of surface along the sky is pulled towards the far plane
    "sky_bleed_rel": 1.0,  # ... its depth scaled by 1 + U(0.5, 1) x this
    "thin_max_px": 3.0,  # structures at most this wide (network px) in front of a background ...
    "thin_frac": 0.5,  # ... are smeared into it (take the background's depth) with this probability each
    "wet_frac": 0.04,  # fraction of upward-facing surface under reflective (wet) blobs
    "wet_rel": 0.3,  # ... depth of the mirrored scene: scaled by 1 + U(0.3, 1) x this (the virtual image lies behind)
    "conf_image_edges": 1.0,  # 1: the confidence's edge cue from image gradients (Canny), not depth edges
    "conf_w_saturation": 1.0,  # difficulty weight of near-white (saturated, specular-looking) pixels
}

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
    ``outlier_kind_*``: (H, W) uint8, the mechanism of each gross outlier (:data:`OUTLIER_KINDS`, 0: none).
    ``focal_scale_*``: the network's implied focal over the true one for that view (lateral coordinates
    are divided by it). ``difficulty_*``: the visible difficulty the confidence was computed from.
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
    outlier_kind_frame: np.ndarray | None = None
    outlier_kind_survey: np.ndarray | None = None
    focal_scale_frame: float = 1.0
    focal_scale_survey: float = 1.0
    difficulty_frame: np.ndarray | None = None
    difficulty_survey: np.ndarray | None = None


@dataclass(frozen=True)
class Cues:
    """What a network can see at each pixel of one view, each (H, W) float, computed from the image and
    the scene's geometry only (never from an injected error): the inputs of :func:`confidence_from_cues`.

    ``edge``: exp(-distance to the nearest depth edge / 1.5 px); ``grazing``: 1 - |cos| of the angle between
    the surface normal and the ray; ``texture``: lack of local image gradient (1: flat, 0: at or above the
    image's median gradient energy); ``border``: exp(-distance to the image border / 8 px); ``distance``:
    max(0, ln(depth / median depth)).
    """

    edge: np.ndarray
    grazing: np.ndarray
    texture: np.ndarray
    border: np.ndarray
    distance: np.ndarray
    #: Near-white pixels (all channels >= 245, smoothed over 2 px): glare, a specular-looking surface.
    saturation: np.ndarray | None = None

    def difficulty(self, p: dict) -> np.ndarray:
        """Weighted sum of the cues (the conf_w_* parameters)."""
        d = (p["conf_w_edge"] * self.edge + p["conf_w_grazing"] * self.grazing + p["conf_w_texture"] * self.texture
             + p["conf_w_border"] * self.border + p["conf_w_distance"] * self.distance)
        if p.get("conf_w_saturation", 0.0) and self.saturation is not None:
            d = d + p["conf_w_saturation"] * self.saturation
        return d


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

        self._columns = _repeated_elements(self.meta)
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
        net_f, fmap = resize_and_crop(frame_rgb, self.size, net_hw)
        net_s, smap = resize_and_crop(survey_rgb, self.size, net_hw)
        H, W = net_hw
        p = self.params
        sidx = self._survey_index.get(survey_name, self._survey_index.get(Path(survey_name).name, 0))
        key = [self.seed, self._cam_index[cam], fidx, sidx]
        # Two independent streams: the confidence's noise never depends on the error parameters.
        rng = np.random.default_rng(key)
        rng_conf = np.random.default_rng([*key, 1])

        # Ground truth at the network pixels, each view in its own camera (metres).
        xf, vf, Kf = _backproject(fview, fmap, frame_rgb.shape)
        xs, vs, Ks = _backproject(sview, smap, survey_rgb.shape)
        df = np.where(vf, xf[..., 2], np.nan)

        # 1. Confidence: from what the network sees (images, scene geometry), before any error exists.
        image_edges = bool(p.get("conf_image_edges", 0.0))
        cues_f = visible_cues(net_f, xf, vf, p["edge_jump_rel"], image_edges)
        cues_s = visible_cues(net_s, xs, vs, p["edge_jump_rel"], image_edges)
        conf_f = confidence_from_cues(cues_f, vf, p, rng_conf)
        conf_s = confidence_from_cues(cues_s, vs, p, rng_conf)

        # 2. Errors in each view's own camera, proportional to its own depth; survey view also repetition.
        ef, kf, focal_f = _corrupt(xf, vf, cues_f, p, rng, (H, W))
        world_s = (xs - sview.t) @ sview.R  # survey view's GT points in the site frame
        es, ks, focal_s = _corrupt(xs, vs, cues_s, p, rng, (H, W), repeat=(world_s, sview.R, self._columns))
        if p.get("patch_object_frac") is not None:
            # Failures in patches (the patchy profile), each view from its own streams.
            ef = _patch_failures(ef, xf, vf, kf, fview.R, p, [*key, 2])
            es = _patch_failures(es, xs, vs, ks, sview.R, p, [*key, 3])

        # Survey view into the frame camera: T_f * T_s^-1, plus the relative-pose error.
        r_fs = fview.R @ sview.R.T
        t_fs = fview.t - r_fs @ sview.t
        mean_depth = float(np.nanmean(df)) if np.any(vf) else 10.0
        dr = _small_rotation(rng, p["pose_rot_deg"])
        dt = rng.standard_normal(3) * p["pose_trans_rel"] * mean_depth / np.sqrt(3)
        gt_s_in_f = xs @ r_fs.T + t_fs
        pred_s_in_f = es @ (dr @ r_fs).T + (dr @ t_fs + dt)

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
            valid_frame=vf, valid_survey=vs, outlier_frame=kf > 0, outlier_survey=ks > 0,
            frame_cam_from_world=np.hstack([fview.R, fview.t[:, None]]),
            survey_cam_from_world=np.hstack([sview.R, sview.t[:, None]]),
            frame_K=Kf.K, survey_K=Ks.K, frame_camera=Kf, survey_camera=Ks,
            outlier_kind_frame=kf, outlier_kind_survey=ks, focal_scale_frame=focal_f, focal_scale_survey=focal_s,
            difficulty_frame=cues_f.difficulty(p), difficulty_survey=cues_s.difficulty(p),
        )  # fmt: skip
        out = PairPointmaps(
            pts_frame=(ef * scale).astype(np.float32),
            pts_survey=(pred_s_in_f * scale).astype(np.float32),
            conf_frame=conf_f,
            conf_survey=conf_s,
            frame_map=fmap,
            survey_map=smap,
            source="simulated",
            frame_net_rgb=net_f,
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


def _depth_edges(z: np.ndarray, valid: np.ndarray, jump_rel: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixels at a depth discontinuity (a 3x3 neighbour's depth off by more than ``jump_rel``), with the
    nearest and farthest valid depth in their 3x3 neighbourhood. Sky borders count as edges."""
    big = np.float32(1e30)
    zf = np.where(valid, z, np.nan).astype(np.float32)
    kernel = np.ones((3, 3), np.uint8)
    zmin = cv2.erode(np.where(valid, zf, big), kernel, borderType=cv2.BORDER_REPLICATE)
    zmax = cv2.dilate(np.where(valid, zf, -big), kernel, borderType=cv2.BORDER_REPLICATE)
    jump = valid & (zmax > zmin * (1.0 + jump_rel))
    sky_border = valid & (cv2.erode(valid.astype(np.uint8), kernel, borderType=cv2.BORDER_REPLICATE) == 0)
    return jump | sky_border, zmin.astype(np.float64), zmax.astype(np.float64)


def visible_cues(net_rgb: np.ndarray, x: np.ndarray, valid: np.ndarray, edge_jump_rel: float,
                 image_edges: bool = False) -> Cues:
    """The :class:`Cues` of one view from its network image (H, W, 3 uint8) and its scene geometry
    (GT points (H, W, 3) in its camera, hit mask): what is in front of the network, nothing injected.

    ``image_edges``: the edge cue from the image's own edges (Canny on the grey network image, thresholds
    50 / 150, OpenCV's usual pair) instead of the true depth edges: a network sees image edges, which
    coincide with depth edges only in part (texture edges without depth, depth edges without contrast)."""
    h, w = valid.shape
    z = np.where(valid, x[..., 2], 1.0)
    if image_edges:
        grey8 = cv2.cvtColor(np.ascontiguousarray(net_rgb), cv2.COLOR_RGB2GRAY)
        edges = cv2.Canny(grey8, 50, 150) > 0
    else:
        edges, _, _ = _depth_edges(z, valid, edge_jump_rel)
    dist_edge = cv2.distanceTransform((~edges).astype(np.uint8), cv2.DIST_L2, 3)
    edge = np.exp(-dist_edge / 1.5)
    # Surface normal from the GT pointmap's one-sided differences, on each axis the side whose depth
    # changes less (so a pixel at a depth edge gets its own surface's normal); angle to the viewing ray.
    xv = np.where(valid[..., None], x, 0.0)
    n = np.cross(_one_sided(xv, z, 1), _one_sided(xv, z, 0))
    cos = np.abs(np.sum(n * xv, -1)) / np.maximum(np.linalg.norm(n, axis=-1) * np.linalg.norm(xv, axis=-1), 1e-12)
    grazing = np.where(valid, 1.0 - np.clip(cos, 0.0, 1.0), 1.0)
    # Image texture: smoothed gradient energy of the grey network image, relative to its median.
    grey = cv2.cvtColor(np.ascontiguousarray(net_rgb), cv2.COLOR_RGB2GRAY).astype(np.float32)
    g = np.hypot(cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3))
    g = cv2.GaussianBlur(g, (0, 0), 3.0).astype(np.float64)
    med = float(np.median(g[valid])) if np.any(valid) else float(np.median(g))
    texture = np.clip(1.0 - g / max(med, 1e-6), 0.0, 1.0)
    vv, uu = np.mgrid[0:h, 0:w]
    border = np.exp(-np.minimum(np.minimum(uu, w - 1 - uu), np.minimum(vv, h - 1 - vv)) / 8.0)
    zmed = float(np.median(z[valid])) if np.any(valid) else 1.0
    distance = np.clip(np.log(np.maximum(z, 1e-6) / zmed), 0.0, None) * valid
    white = (np.asarray(net_rgb) >= 245).all(-1).astype(np.float32)
    saturation = np.clip(cv2.GaussianBlur(white, (0, 0), 2.0), 0.0, 1.0).astype(np.float64)
    return Cues(edge=edge, grazing=grazing, texture=texture, border=border.astype(np.float64), distance=distance,
                saturation=saturation)


def _one_sided(x: np.ndarray, z: np.ndarray, axis: int) -> np.ndarray:
    """Per-pixel difference of ``x`` along ``axis``: forward or backward, whichever changes ``z`` less."""
    fwd = np.diff(x, axis=axis, append=np.take(x, [-1], axis=axis))
    bwd = np.diff(x, axis=axis, prepend=np.take(x, [0], axis=axis))
    dzf = np.abs(np.diff(z, axis=axis, append=np.take(z, [-1], axis=axis)))
    dzb = np.abs(np.diff(z, axis=axis, prepend=np.take(z, [0], axis=axis)))
    # At the image's last row/column the forward difference is zero: take the backward one there.
    dzf = np.where(np.linalg.norm(fwd, axis=-1) == 0, np.inf, dzf)
    return np.where((dzf <= dzb)[..., None], fwd, bwd)


def confidence_from_cues(cues: Cues, valid: np.ndarray, p: dict, rng: np.random.Generator) -> np.ndarray:
    """DUSt3R-style ``1 + exp(x)``, ``x = log(conf_max - 1) - conf_slope * difficulty + N(0, conf_noise)``.

    Its inputs are the visible cues, the hit mask, the conf_* parameters and its own noise stream: it
    cannot see the injected error, so a confidently wrong pixel (a repeated element one bay over, a
    flying pixel in a well-textured spot) keeps a high confidence.
    """
    x = np.log(p["conf_max"] - 1.0) - p["conf_slope"] * cues.difficulty(p) + rng.normal(0.0, p["conf_noise"], valid.shape)
    x = np.clip(x, np.log(0.01), 20.0)
    conf = 1.0 + np.exp(x)
    return np.where(valid, conf, 1.0).astype(np.float32)


def _corrupt(
    x: np.ndarray, valid: np.ndarray, cues: Cues, p: dict, rng: np.random.Generator, hw: tuple[int, int],
    repeat: tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Warp, noise, flying pixels, random outliers, (survey view) repeated-element mix-ups and the implied
    focal error, applied to GT points of one view (its own camera).

    Returns (points, outlier kind per pixel (0 none, see OUTLIER_KINDS), implied focal / true focal).
    ``repeat``: (GT site-frame points, the view's cam_from_world rotation, :func:`_repeated_elements`).
    """
    d = x[..., 2]
    warp = _smooth_field(rng, hw, p["warp_cells"]) * p["warp_rel"]
    bend_x = _smooth_field(rng, hw, p["warp_cells"]) * p["warp_rel"] * 0.5
    bend_y = _smooth_field(rng, hw, p["warp_cells"]) * p["warp_rel"] * 0.5
    along = rng.standard_normal(hw) * p["noise_rel"]
    lat = rng.standard_normal((*hw, 2)) * p["noise_rel"] * 0.5
    y = x * (1.0 + warp + along)[..., None]
    y[..., 0] += (bend_x + lat[..., 0]) * d
    y[..., 1] += (bend_y + lat[..., 1]) * d
    kind = np.zeros(hw, np.uint8)

    # Flying pixels: at a depth edge the regressed depth is a blend of the two sides (along the ray).
    z = np.where(valid, d, 1.0)
    edges, zmin, zmax = _depth_edges(z, valid, p["edge_jump_rel"])
    edges &= (zmax > zmin * (1.0 + p["edge_jump_rel"]))  # a sky border alone has no far side to blend with
    fly = edges & (rng.random(hw) < p["flying_frac"])
    other = np.where(z - zmin < zmax - z, zmax, zmin)  # the far side for a near pixel, the near for a far one
    alpha = rng.random(hw)
    ratio = np.where(fly, 1.0 + alpha * (other / z - 1.0), 1.0)
    y *= ratio[..., None]
    kind[fly & (np.abs(ratio - 1.0) >= p["gross_rel"])] = 2

    # Random gross outliers where the image looks hard: a network trained with DUSt3R's confidence loss
    # (C * err - alpha * log C, optimum C = alpha / err) has an expected error ~ 1 / confidence, so the
    # outlier rate follows exp(difficulty), the same visible difficulty the confidence falls with. The
    # draw itself is independent of the confidence's noise: calibrated on average, not an oracle.
    w = np.exp(cues.difficulty(p)) * valid
    prob = np.clip(w * (p["outlier_frac"] * valid.sum() / max(float(w.sum()), 1.0)), 0, 1)
    out = (rng.random(hw) < prob) & valid & (kind == 0)
    factor = 1.0 + rng.uniform(p["outlier_min_rel"], p["outlier_max_rel"], hw) * rng.choice([-1.0, 1.0], hw)
    y[out] *= factor[out][:, None]
    kind[out] = 1

    # Repeated elements (survey view): a column matched to its neighbour one bay over takes that one's place.
    if repeat is not None:
        world, r_cw, (lo, hi, bays) = repeat
        draw = rng.random(len(lo))
        dirs = rng.integers(0, 2 * len(bays), len(lo))
        for k in np.flatnonzero(draw < p["repeat_frac"]):
            inside = valid & np.all((world >= lo[k] - 0.02) & (world <= hi[k] + 0.02), axis=-1)
            if not inside.any():
                continue
            bay = bays[dirs[k] // 2] * (1.0 if dirs[k] % 2 == 0 else -1.0)
            y[inside] += r_cw @ bay
            kind[inside] = 3

    # The network's implied focal: lateral coordinates shrink by 1 / (1 + e) against depth.
    focal = 1.0 + float(rng.normal(0.0, p["focal_rel"]))
    y[..., 0] /= focal
    y[..., 1] /= focal
    kind[~valid] = 0
    return y, kind, focal


def _shifted(a: np.ndarray, d: int, axis: int, fill: float) -> np.ndarray:
    """``a`` moved by ``d`` pixels along ``axis`` (out[i] = a[i - d]), ``fill`` where nothing moved in."""
    out = np.full_like(a, fill)
    n = a.shape[axis]
    if abs(d) >= n:
        return out
    src = [slice(None)] * a.ndim
    dst = [slice(None)] * a.ndim
    src[axis] = slice(max(0, -d), n - max(0, d))
    dst[axis] = slice(max(0, d), n - max(0, -d))
    out[tuple(dst)] = a[tuple(src)]
    return out


def _patch_failures(y: np.ndarray, x: np.ndarray, valid: np.ndarray, kind: np.ndarray, r_cw: np.ndarray, p: dict,
                    key: list[int]) -> np.ndarray:
    """The patchy profile's correlated failures on one view's predicted points ``y`` (its camera, after
    :func:`_corrupt`), from its GT points ``x`` and hit mask; marks ``kind`` (4-7) where a pixel moved by
    at least ``gross_rel`` of its depth. ``r_cw``: the view's cam_from_world rotation (for "upward").

    Every change scales a pixel's point along its ray (depth), the same factor over a whole patch, so that
    a patch is consistent with itself (neighbours agree: a depth-consistency filter keeps it):

    - **object**: segments of the view (8-connected, bounded by depth edges and 30-degree creases of the
      surface normal: a box face, a stack, a vehicle side) of 0.01-5 % of the image (20-10 000 px at 512 x 384)
      taken with probability ``patch_object_frac``, depth x (1 +- U(min, max));
    - **sky_bleed**: surface within ``sky_bleed_px`` of the sky, depth x (1 + U(0.5, 1) x ``sky_bleed_rel``),
      one factor per band segment;
    - **thin**: structures at most ``thin_max_px`` wide with a farther surface on both sides, each taken
      with probability ``thin_frac``, given the background's depth;
    - **reflective**: smooth blobs covering ``wet_frac`` of the upward-facing surface, depth of the mirrored
      scene behind it, x (1 + U(0.3, 1) x ``wet_rel``) per blob.
    """
    h, w = valid.shape
    z = np.where(valid, x[..., 2], 0.0)
    ratio = np.ones((h, w))
    code = np.zeros((h, w), np.uint8)
    edges, _, _ = _depth_edges(np.where(valid, z, 1.0), valid, p["edge_jump_rel"])

    def segments(mask: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
        n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
        return n, lab, stats[:, cv2.CC_STAT_AREA]

    # Surface normals (GT points), for the segments' creases and for "upward".
    xv = np.where(valid[..., None], x, 0.0)
    nrm = np.cross(_one_sided(xv, z, 1), _one_sided(xv, z, 0))
    nrm /= np.maximum(np.linalg.norm(nrm, axis=-1, keepdims=True), 1e-12)
    crease = np.zeros((h, w), bool)
    for axis in (0, 1):
        crease |= np.abs(np.sum(nrm * _shifted(nrm, 1, axis, 0.0), -1)) < np.cos(np.radians(30.0))

    # Objects at a wrong depth: segments bounded by depth edges and creases (a box's faces, a stack, ...).
    rng = np.random.default_rng([*key, 1])
    n, lab, area = segments(valid & ~edges & ~crease)
    frac = area / float(h * w)
    pick = (frac >= 1e-4) & (frac <= 0.05) & (rng.random(n) < p["patch_object_frac"])
    pick[0] = False
    fac = 1.0 + rng.uniform(p["patch_object_min_rel"], p["patch_object_max_rel"], n) * rng.choice([-1.0, 1.0], n)
    sel = pick[lab]
    ratio[sel] = fac[lab[sel]]
    code[sel] = 4

    # Sky bleeding into the edges against it (roofs, the mast, a load against the sky).
    rng = np.random.default_rng([*key, 2])
    if (~valid).any() and p["sky_bleed_px"] > 0:
        d_sky = cv2.distanceTransform(valid.astype(np.uint8), cv2.DIST_L2, 3)
        band = valid & (d_sky <= p["sky_bleed_px"])
        n, lab, _ = segments(band)
        fac = 1.0 + rng.uniform(0.5, 1.0, n) * p["sky_bleed_rel"]
        ratio[band] = fac[lab[band]]
        code[band] = 5

    # Thin structures smeared into the background behind them.
    rng = np.random.default_rng([*key, 3])
    k = int(round(p["thin_max_px"]))
    if k > 0:
        jump = 1.0 + p["edge_jump_rel"]
        thin = np.zeros((h, w), bool)
        bg = np.zeros((h, w))
        for axis in (0, 1):
            far_a = np.max([_shifted(z, j, axis, 0.0) for j in range(1, k + 1)], axis=0)
            far_b = np.max([_shifted(z, -j, axis, 0.0) for j in range(1, k + 1)], axis=0)
            t = valid & (far_a > z * jump) & (far_b > z * jump)
            bg = np.where(t & ~thin, np.minimum(far_a, far_b), bg)
            thin |= t
        n, lab, _ = segments(thin)
        take = rng.random(n) < p["thin_frac"]
        take[0] = False
        sel = thin & take[lab]
        ratio[sel] = bg[sel] / np.maximum(z[sel], 1e-9)
        code[sel] = 6

    # Reflective (wet) surfaces: upward-facing blobs show the mirrored scene, farther than the surface.
    rng = np.random.default_rng([*key, 4])
    if p["wet_frac"] > 0:
        up = valid & (np.abs(nrm @ np.asarray(r_cw, np.float64)[:, 2]) > 0.9)  # world z of the normal
        if up.any():
            field = _smooth_field(rng, (h, w), 12.0)
            cut = np.quantile(field[up], 1.0 - p["wet_frac"])
            wet = up & (field > cut)
            n, lab, _ = segments(wet)
            fac = 1.0 + rng.uniform(0.3, 1.0, n) * p["wet_rel"]
            ratio[wet] = fac[lab[wet]]
            code[wet] = 7

    y = y * ratio[..., None]
    moved = valid & (code > 0) & (np.abs(ratio - 1.0) >= p["gross_rel"])
    kind[moved] = code[moved]
    return y


def _repeated_elements(meta: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The column grid seen by the survey: column boxes present at the survey's stage (lo, hi: (n, 3), site
    frame) and the grid's two bay vectors (2, 3). Empty when the site has no columns."""
    from edgeagent.sim.scene import build_site

    stage = int((meta.get("survey") or {}).get("stage", 0))
    boxes = [b for b in build_site(int(meta.get("seed", 0))).boxes
             if b.label.startswith(("column_", "column2_")) and not b.label.startswith("column_formwork")
             and b.present(stage)]  # fmt: skip
    if not boxes:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3))
    lo = np.array([b.lo for b in boxes], np.float64)
    hi = np.array([b.hi for b in boxes], np.float64)
    c = (lo + hi) / 2
    bays = []
    for axis in (0, 1):
        steps = np.diff(np.unique(np.round(c[:, axis], 3)))
        v = np.zeros(3)
        v[axis] = float(np.median(steps)) if steps.size else 0.0
        bays.append(v)
    return lo, hi, np.array(bays)


def _small_rotation(rng: np.random.Generator, rms_deg: float) -> np.ndarray:
    from edgeagent.geometry import rotation_from_axis_angle

    axis = rng.standard_normal(3)
    angle = np.radians(rms_deg) * abs(rng.standard_normal())
    return rotation_from_axis_angle(axis, angle)
