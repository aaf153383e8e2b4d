"""edgeagent bench changes: the live site model fed with the crane frames of both construction stages, its
changes between the stages scored against the ground truth at the model's voxel size.

The frames of stage 0 are fused first (all cameras, in frame order), then those of stage 1; the changes are
taken against the model as it was between the two (``since``). Each frame's cloud comes from one or more
*sources*, each feeding a model of its own:

- ``gt-pose``: the simulated pointmap of the frame (confident pixels, the cloud filter of the daemon), at the
  ground-truth scale and placed with the ground-truth pose: the pointmap's error only;
- ``2dfm-ransac``: the daemon's own registration of that pointmap with its default ``registration.pose_refine
  = "pnp"``: pnp runs on the frame and its result is the ``pose_prior`` of :func:`register_pair`, so the
  pointmap's cloud is placed on pnp's pose where the two agree and on the Sim3 where pnp declines (both counted);
  its accepted cloud and camera centre; rejected frames feed nothing;
- ``2dfm-ransac-sim3``: the same pointmap registered by the Sim3 alone (``pose_refine = "none"``, no pnp);
- ``pnp``: the weights-free path as the daemon runs a camera's frame,
  :class:`~edgeagent.daemon.frame_path.FramePath` with ``method = "pnp"`` (the survey images cached per camera
  while its view holds and ranked by pnp's own matches, the camera's self-calibration, its keyframes, its
  recent accepted poses for the mount's checks): its sparse SIFT tie-point cloud; the pnp run that
  ``2dfm-ransac`` and ``pnp+densify`` stand on (the pointmap pair is made with the camera's first survey image);
- ``pnp+densify``: pnp's result made dense as the daemon does (``registration.densify = "mvs"``,
  :class:`~edgeagent.densify.live.Densifier`, which keeps the frames it densified as stereo sources for the
  later ones); a frame that cannot be densified keeps pnp's sparse cloud, as in the daemon.

Each frame's survey images come from the daemon's retriever (:func:`~edgeagent.bench.registration.survey_retriever`);
only a bundle without global descriptors falls back to the GT overlap, and the JSON's ``survey_choice`` says which.

Ground truth: the voxels of the GT clouds of both stages (``gt/cloud_S.ply``). A GT added voxel is one of
stage 1 not of stage 0 that a stage-1 frame sees (GT depth); a GT removed voxel is one of stage 0 not of
stage 1 that a stage-0 frame saw and a stage-1 frame's GT ray crosses. Precision counts a reported voxel as
right when a GT changed voxel is within one voxel of it (26-neighbourhood), recall a GT voxel as found when a
reported one is within one voxel; the strict (same voxel) figures are reported beside them.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from edgeagent.bench.georef import Georef, aoi_in_bundle, bundle_to_site
from edgeagent.bench.methods import METHODS, ground_truth_flag
from edgeagent.jsonio import json_default

HELP = "site model: changes between the simulator's two stages vs the ground truth (precision, recall, update time)"

SOURCES = ("gt-pose", "2dfm-ransac", "2dfm-ransac-sim3", "pnp", "pnp+densify")
#: What each source is (its label's one meaning across benches, edgeagent/bench/methods.py).
SOURCE_LABELS = {s: METHODS[s].meaning for s in SOURCES}
#: Sources that use the simulator's ground truth (pose or scale): flagged ``uses_ground_truth`` in the JSON,
#: never the headline.
GT_SOURCES = tuple(s for s in SOURCES if ground_truth_flag(s))
#: The headline of ``--json``, first run wins: the daemon's own default path (pnp made dense), then its
#: 2dfm-ransac path; a ground-truth source only when nothing else ran.
HEADLINE_ORDER = ("pnp+densify", "2dfm-ransac", "pnp", "2dfm-ransac-sim3", "gt-pose")


def headline_source(sources: list[str]) -> str:
    """The source whose figures head ``bench changes --json``: the first of :data:`HEADLINE_ORDER` that ran."""
    return next(s for s in HEADLINE_ORDER if s in sources)


#: GT depth pixels used per frame (every GT_STRIDE-th row and column).
GT_STRIDE = 4


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sim", metavar="SIM", required=True, help="a simulated site with two stages (sim generate --preset small)")
    p.add_argument("--reference", metavar="REF", required=True, help="its reference bundle")
    p.add_argument("--sources", default="gt-pose,2dfm-ransac", help=f"comma list of {', '.join(SOURCES)} (default gt-pose,2dfm-ransac)")
    p.add_argument("--voxel", type=float, default=0.25, metavar="M", help="the model's voxel size (m, default 0.25)")
    p.add_argument("--frames", type=int, default=0, metavar="N", help="at most N frames per stage, spread over the cameras (0: all)")
    p.add_argument("--profile", choices=["site", "zero-shot", "patchy"], default="site", help="simulated pointmap error profile")
    p.add_argument("--size", default="512x384", metavar="WxH", help="network input size (default 512x384)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--min-frames", type=int, default=3, metavar="N", help="change evidence: frames (default 3)")
    p.add_argument("--persist-s", type=float, default=0.0, metavar="S",
                   help="the site model's time constant of permanence (sitemodel.min_persist_s; default 0 here: the "
                        "simulator's frames are 0.5 s apart, docs/sitemodel.md \"Moving and parked things\")")
    p.add_argument("--min-share", type=float, default=None, metavar="F",
                   help="the occupied share below which an added voxel is transient (sitemodel.min_occupied_share; "
                        "default its default, 0.5; 0: off). The figures without it are reported beside")
    p.add_argument("--keep-out", type=int, default=1, metavar="N",
                   help="change evidence: voxels kept off unchanged geometry (default 1)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="model_params",
                   help="override one SiteModelParams field, e.g. l_miss=-0.7 (repeatable)")
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")


def parse_model_params(items: list[str]) -> dict[str, float]:
    """``["KEY=VALUE", ...]`` -> {SiteModelParams field: float} (BadInputError naming a bad one)."""
    import dataclasses

    from edgeagent.errors import BadInputError
    from edgeagent.sitemodel import SiteModelParams

    types = {f.name: f.type for f in dataclasses.fields(SiteModelParams)}
    known = set(types) - {"voxel_m"}
    out: dict[str, float] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key.strip() not in known:
            raise BadInputError(f"--set {item!r}: expected KEY=VALUE with KEY one of {', '.join(sorted(known))}")
        try:
            out[key.strip()] = int(value) if types[key.strip()] in (int, "int") else float(value)
        except ValueError:
            raise BadInputError(f"--set {item!r}: {value!r} is not a number") from None
    return out


# ------------------------------------------------------------------------------------------- scoring


def grow_keys(grid: Any, keys: np.ndarray, r: int) -> np.ndarray:
    """Flat voxel keys grown by ``r`` voxels (26-neighbourhood for r = 1), clipped to the grid."""
    q = grid.unflat(keys)
    rr = np.arange(-r, r + 1)
    offs = np.stack(np.meshgrid(rr, rr, rr, indexing="ij"), -1).reshape(-1, 3)
    q = (q[:, None, :] + offs[None]).reshape(-1, 3)
    q = q[np.all((q >= 0) & (q < np.asarray(grid.shape)), axis=1)]
    return np.unique(grid.flat(q))


def score(grid: Any, found: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """Precision and recall of ``found`` vs ``truth`` (flat voxel keys): within one voxel, and strict. A
    figure with nothing to count (precision with nothing found, recall with no truth) is None, with the
    reason under ``precision_undefined`` / ``recall_undefined``, never 0 or NaN."""
    found, truth = np.unique(found), np.unique(truth)
    near_truth = grow_keys(grid, truth, 1) if len(truth) else truth
    near_found = grow_keys(grid, found, 1) if len(found) else found

    def frac(a: np.ndarray, b: np.ndarray) -> float | None:
        return float(np.isin(a, b).mean()) if len(a) else None

    out: dict[str, Any] = {"precision": frac(found, near_truth), "recall": frac(truth, near_found),
                           "precision_strict": frac(found, truth), "recall_strict": frac(truth, found),
                           "found": int(len(found)), "truth": int(len(truth))}
    if not len(found):
        out["precision_undefined"] = "nothing reported (no voxel to be right or wrong)"
    if not len(truth):
        out["recall_undefined"] = "no GT changed voxel visible to the frames"
    return out


def false_breakdown(grid: Any, found: np.ndarray, truth: np.ndarray, s0: np.ndarray, s1: np.ndarray,
                    near_truth: np.ndarray | None = None) -> dict[str, int]:
    """Where the reported voxels that are *not* within one voxel of a GT changed voxel lie (flat keys; ``s0``,
    ``s1``: the GT surface voxels of the two stages): ``unchanged`` within one voxel of a surface of both stages
    (the band around geometry that stayed: a thickened or carved surface), ``stage0`` / ``stage1`` within one
    voxel of a surface of one stage only, ``air`` farther from every GT surface (depth noise in the open).
    Scoring only: nothing here reaches the model."""
    found = np.unique(found)
    if near_truth is None:
        near_truth = grow_keys(grid, np.unique(truth), 1) if len(truth) else truth
    wrong = found[~np.isin(found, near_truth)]
    both = np.intersect1d(s0, s1)
    near_both = np.isin(wrong, grow_keys(grid, both, 1)) if len(both) else np.zeros(len(wrong), bool)
    near0 = np.isin(wrong, grow_keys(grid, s0, 1)) if len(s0) else np.zeros(len(wrong), bool)
    near1 = np.isin(wrong, grow_keys(grid, s1, 1)) if len(s1) else np.zeros(len(wrong), bool)
    return {"wrong": int(len(wrong)), "unchanged": int(near_both.sum()),
            "stage0": int((~near_both & near0 & ~near1).sum()), "stage1": int((~near_both & near1 & ~near0).sum()),
            "both_stages_apart": int((~near_both & near0 & near1).sum()), "air": int((~near0 & ~near1).sum())}


def region_volumes(grid: Any, regions: list[Any], truth: np.ndarray) -> list[dict[str, Any]]:
    """Each reported region against the GT changed voxels inside its bounding box grown by one voxel: the
    region's volume, the GT's (same column measure), and the relative error."""
    from edgeagent.sitemodel.changes import column_volume

    out = []
    centres = grid.centres(truth) if len(truth) else np.zeros((0, 3))
    for r in regions:
        lo = np.asarray(r.bbox_min) - grid.voxel_m
        hi = np.asarray(r.bbox_max) + grid.voxel_m
        inside = np.all((centres >= lo) & (centres <= hi), axis=1)
        gt_v = column_volume(grid.unflat(truth[inside]), grid.voxel_m) if inside.any() else 0.0
        out.append({"kind": r.kind, "volume_m3": r.volume_m3, "gt_volume_m3": gt_v, "voxels": r.voxels,
                    "volume_err_rel": abs(r.volume_m3 - gt_v) / gt_v if gt_v > 0 else None,
                    "bbox_min": list(r.bbox_min), "bbox_max": list(r.bbox_max), "cameras": list(r.cameras)})
    return out


# ------------------------------------------------------------------------------------------- the run


def _gt_voxels(grid: Any, path: Path) -> np.ndarray:
    import open3d as o3d

    pts = np.asarray(o3d.io.read_point_cloud(str(path)).points)
    q, inside = grid.ijk(pts)
    return np.unique(grid.flat(q[inside]))


def _gt_view(frame: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """GT surface points (N,3) site frame of a frame's depth map (every GT_STRIDE-th pixel) and its camera centre."""
    depth = np.load(frame["depth"])
    h, w = depth.shape
    ys, xs = np.mgrid[0:h:GT_STRIDE, 0:w:GT_STRIDE]
    z = depth[ys, xs]
    ok = np.isfinite(z) & (z > 0)
    pc = frame["intrinsics"].backproject(xs[ok] + 0.5, ys[ok] + 0.5, z[ok])
    cfw = frame["cam_from_world"]
    centre = -cfw[:, :3].T @ cfw[:, 3]
    return (pc - cfw[:, 3]) @ cfw[:, :3], centre


def gt_shown_empty(grid: Any, centre: np.ndarray, gt_xyz: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """Which of ``queries`` (M,3) a frame's exact GT view (its surface points ``gt_xyz`` from ``centre``) shows
    empty: its depth along their line of sight lies beyond them by a voxel (the projective test,
    :func:`edgeagent.sitemodel.grid.seen_through`, on the GT depth; cells twice the points' spacing, at most two
    voxels at the view's median range). Scoring only: every query in view is answered, where GT rays to a
    sample of the pixels cross only the voxels they happen to pass."""
    from edgeagent.sitemodel.grid import seen_through

    if not len(queries) or not len(gt_xyz):
        return np.zeros(len(queries), bool)
    return seen_through(centre, gt_xyz, queries, spacings=2.0, max_cell_m=2.0 * grid.voxel_m, margin_m=grid.voxel_m)


def _actor_points(frame: dict[str, Any], by_actor: bool = False) -> np.ndarray | dict[int, np.ndarray]:
    """GT points (N,3) site frame of the moving and parked things a busy site's frame shows (its actor mask,
    ``gt/actors/NNNNNN.png``, every GT_STRIDE-th pixel); none for a plain site. ``by_actor``: a dict actor id
    -> its points instead. Scoring only."""
    import cv2

    mask_path = Path(frame["depth"]).parent.parent / "actors" / (Path(frame["depth"]).stem + ".png")
    if not mask_path.exists():
        return {} if by_actor else np.zeros((0, 3))
    label = cv2.imread(str(mask_path), cv2.IMREAD_UNCHANGED)
    depth = np.load(frame["depth"])
    ys, xs = np.mgrid[0:depth.shape[0]:GT_STRIDE, 0:depth.shape[1]:GT_STRIDE]
    z = depth[ys, xs]
    ok = np.isfinite(z) & (z > 0) & (label[ys, xs] > 0)
    pc = frame["intrinsics"].backproject(xs[ok] + 0.5, ys[ok] + 0.5, z[ok])
    cfw = frame["cam_from_world"]
    pts = (pc - cfw[:, 3]) @ cfw[:, :3]
    if not by_actor:
        return pts
    ids = label[ys, xs][ok]
    return {int(a): pts[ids == a] for a in np.unique(ids)}


def transient_regions(grid: Any, regions: list[Any], actor_keys: np.ndarray | dict[int, np.ndarray],
                      changed_keys: np.ndarray, stays_s: dict[int, float] | None = None,
                      tau_s: float | None = None) -> list[dict[str, Any]]:
    """The reported regions that lie where only a moving or briefly parked thing was: their bounding box (grown
    by one voxel) holds a voxel an actor occupied in some frame and no GT changed voxel (flat keys). With
    ``actor_keys`` per actor id, ``stays_s`` (id -> the longest time it stood at one place,
    :func:`edgeagent.sim.actors.stay_s`) and ``tau_s`` (the site model's documented time constant), a region
    where an actor that stayed ``tau_s`` or longer was is left out: to the model it is as permanent as a stack
    set down (docs/sitemodel.md "Moving and parked things"); see :func:`stayed_regions`. Scoring only."""
    return _actor_regions(grid, regions, actor_keys, changed_keys, stays_s, tau_s)[0]


def stayed_regions(grid: Any, regions: list[Any], actor_keys: dict[int, np.ndarray], changed_keys: np.ndarray,
                   stays_s: dict[int, float], tau_s: float) -> list[dict[str, Any]]:
    """The reported regions over no GT change where an actor that stood at one place for ``tau_s`` or longer
    was (the parked van, the excavator): what the time constant lets through by design. Scoring only."""
    return _actor_regions(grid, regions, actor_keys, changed_keys, stays_s, tau_s)[1]


def _actor_regions(grid, regions, actor_keys, changed_keys, stays_s, tau_s):
    per = actor_keys if isinstance(actor_keys, dict) else {0: np.asarray(actor_keys)}
    per = {a: k for a, k in per.items() if len(k)}
    brief, stayed = [], []
    if not per:
        return brief, stayed
    centres = {a: grid.centres(k) for a, k in per.items()}
    c = grid.centres(changed_keys) if len(changed_keys) else np.zeros((0, 3))
    for r in regions:
        lo = np.asarray(r.bbox_min) - grid.voxel_m
        hi = np.asarray(r.bbox_max) + grid.voxel_m
        if np.all((c >= lo) & (c <= hi), axis=1).any():
            continue
        inside = [a for a, xyz in centres.items() if np.all((xyz >= lo) & (xyz <= hi), axis=1).any()]
        if not inside:
            continue
        long = stays_s is not None and tau_s is not None and any(stays_s.get(a, 0.0) >= tau_s for a in inside)
        (stayed if long else brief).append({**r.to_json(), "actors": sorted(int(a) for a in inside)})
    return brief, stayed


def _rule_variant(model: Any, since: float, params: Any, grid: Any, gt_added: np.ndarray, actors: dict[int, np.ndarray],
                  changed: np.ndarray, stays: dict[int, float], tau: float) -> dict[str, Any]:
    """The same model's changes under other rule parameters: added precision / recall / voxels found, regions,
    transient, stayed and held-back regions. Scoring only."""
    from edgeagent.sitemodel import extract_changes

    ch = extract_changes(model, since=since, params=params)
    sc = score(grid, grid.flat(grid.ijk(ch.added_xyz)[0]), gt_added)
    return {"added": {k: sc[k] for k in ("precision", "recall", "found")}, "regions": len(ch.regions),
            "transient_regions": len(transient_regions(grid, ch.regions, actors, changed, stays, tau)),
            "stayed_regions": len(stayed_regions(grid, ch.regions, actors, changed, stays, tau)),
            "held_back_regions": len(ch.transient)}


class FedCloud(NamedTuple):
    """One source's cloud of a frame, as the daemon fuses it (site frame, m)."""

    xyz: np.ndarray
    centre: np.ndarray
    weight: np.ndarray | None
    sight: np.ndarray | None


class FrameSources:
    """Each source's cloud for one crane frame of the simulated site: what the bench fuses.

    Built once per run: the reference bundle, the daemon's config (``registration`` defaults, ``site.aoi``),
    the survey picker (retrieval), the simulated pointmap (when a pointmap source runs) and the densifier
    (``pnp+densify``: it remembers each densified frame as a source for the later ones, so feed the frames in
    time order). ``counts[source]`` tallies what happened to each frame (fed, rejected, pnp's pose adopted or
    declined, densified or kept sparse).
    """

    def __init__(self, sim_dir: Path, site: Any, bundle: Any, sources: list[str], profile: str = "site",
                 size: tuple[int, int] = (512, 384), seed: int = 0, georef: Georef | None = None):
        import dataclasses

        from edgeagent.bench.registration import SURVEY_BY_GT_OVERLAP, SURVEY_BY_RETRIEVAL, survey_retriever
        from edgeagent.config import Config, RegistrationConfig, SiteConfig
        from edgeagent.sim.pointmap_model import SimulatedPointmap

        self.site, self.bundle, self.sources = site, bundle, list(sources)
        # The methods run in the bundle's frame (the AOI carried into it); their clouds are carried back into the
        # simulator's frame, where the models and the GT live (bench/georef.py; identity for an exact bundle).
        self.georef = georef or Georef(np.eye(4), {"identity": True, "fit": "none (exact georeference)"})
        aoi = aoi_in_bundle(site.aoi, self.georef)
        # The daemon's registration defaults; pose_refine named here as the "2dfm-ransac" source's label says.
        self.cfg = Config(site=SiteConfig(aoi=aoi),
                          registration=RegistrationConfig(method="2dfm-ransac", seed=seed, pose_refine="pnp"))
        reg = self.cfg.registration
        self.cfg_sim3 = dataclasses.replace(self.cfg, registration=dataclasses.replace(reg, pose_refine="none"))
        need_pair = any(s in sources for s in ("gt-pose", "2dfm-ransac", "2dfm-ransac-sim3"))
        self.pm = (SimulatedPointmap(sim_dir, profile=profile, seed=seed, size=max(size), net_hw=(size[1], size[0]))
                   if need_pair else None)
        self.densifier = None
        if "pnp+densify" in sources:
            from edgeagent.densify.cloud import DenseParams
            from edgeagent.densify.live import Densifier

            self.densifier = Densifier(bundle, DenseParams.from_config(reg), keep_per_camera=reg.densify_keep_per_camera,
                                       max_age_s=reg.densify_max_age_s, voxel_m=reg.voxel_m, max_points=reg.max_points,
                                       aoi=tuple(aoi), sight_max_points=reg.sight_max_points)
        # pnp as the daemon runs a camera's frame (daemon.frame_path.FramePath with method = "pnp"): the survey
        # images cached per camera while its view holds (CameraViews) and ranked by pnp's own matches, the
        # camera's self-calibration, its keyframes, its recent accepted poses (the mount's checks; its mast as
        # a site's config gives it); shared by the sources that stand on pnp's pose.
        from edgeagent.bench.conditions import camera_histories
        from edgeagent.daemon.frame_path import FramePath
        from edgeagent.registration.self_calibration import SelfCalibration
        from edgeagent.retrieval.camera_views import CameraViews

        retriever = survey_retriever(bundle, self.cfg)
        self.survey_choice = SURVEY_BY_RETRIEVAL if retriever is not None else SURVEY_BY_GT_OVERLAP
        r = self.cfg.retrieval
        self.views = (None if retriever is None else
                      CameraViews(retriever, reretrieve_below=r.reretrieve_below, view_change_below=r.view_change_below))
        self.cfg_pnp = dataclasses.replace(self.cfg, registration=dataclasses.replace(reg, method="pnp"))
        self.calibration = SelfCalibration.from_config(reg)
        self.path = FramePath(self.cfg_pnp, bundle, self.views, densifier=self.densifier, calibration=self.calibration,
                              histories=camera_histories(site.meta, self.cfg, self.georef.site_from_bundle))
        self.counts: dict[str, dict[str, int]] = {s: {} for s in sources}
        #: Per source, why its frames were refused: the reasons without their numbers, counted by camera.
        self.rejected: dict[str, dict[str, int]] = {s: {} for s in sources}
        self.densify_s: list[float] = []
        self.dense_points: list[int] = []
        #: Per source, the points of each fed cloud and of its sight points (what the store keeps of a frame).
        self.fed_points: dict[str, list[tuple[int, int]]] = {s: [] for s in sources}

    def _count(self, source: str, what: str) -> None:
        self.counts[source][what] = self.counts[source].get(what, 0) + 1

    def _refuse(self, source: str, frame: dict[str, Any], res: Any) -> None:
        """Count a frame that feeds nothing, and why (camera: the reason without its numbers)."""
        from edgeagent.bench.conditions import reason_kind

        self._count(source, "rejected")
        why = f"{frame['camera']}: " + (reason_kind(res.reason) if res.reason else "no cloud")
        self.rejected[source][why] = self.rejected[source].get(why, 0) + 1

    def clouds(self, frame: dict[str, Any], when: float) -> dict[str, FedCloud]:
        """source -> :class:`FedCloud` (cloud (N,3) site frame m, camera centre (3,) site frame m, the points'
        fusion weights (N,) or None for all 1, the sight points beyond the AOI (M,3) or None, as the daemon
        fuses them) for ``frame`` (a
        :class:`~edgeagent.bench.registration.Site` frame) at ``when`` (UNIX s); a source whose registration
        is not ok is left out (and counted ``rejected``)."""
        from edgeagent.bench.registration import _filter_mask, gt_overlap_survey, gt_scale
        from edgeagent.cloudops import crop_aoi, sight_points, voxel_downsample
        from edgeagent.errors import RetrievalError
        from edgeagent.geometry import apply_transform
        from edgeagent.oneshot import read_rgb
        from edgeagent.registration import refused_frame, register_pair

        reg = self.cfg.registration
        rgb = read_rgb(frame["file"])
        cam = frame["camera"]
        gt_names = None if self.views is not None else gt_overlap_survey(self.bundle, frame)
        pnp = None
        if any(s in self.sources for s in ("2dfm-ransac", "pnp", "pnp+densify")):
            # The daemon's frame path (a retrieval failure comes back as the frame's refusal, as there).
            outcome = self.path.register(cam, rgb, when, survey_names=gt_names, densify=False)
            pnp, names = outcome.result, outcome.survey_names
            if not names:
                for s in self.sources:
                    self._refuse(s, frame, pnp)
                return {}
        else:
            try:
                names = gt_names if gt_names is not None else self.views.pick(cam, rgb).names
            except RetrievalError as exc:  # as the daemon's frame path: the frame gate's reason, else the retrieval's
                names = []
                why = f"retrieval failed: {exc}"
            else:
                why = "retrieval failed: no survey image"
            if not names:
                refused = refused_frame(rgb, self.cfg, why)
                for s in self.sources:
                    self._refuse(s, frame, refused)
                return {}
        pair, first = None, names[0]
        if self.pm is not None:
            # The pointmap pair's survey image: the camera's first view as its cache holds it (the retrieval's
            # first on a freshly retrieved frame; after it, the one pnp matched best there).
            pair, _ = self.pm.infer_with_truth(rgb, self.bundle.network_image(first), survey_name=first)
        out: dict[str, FedCloud] = {}
        for s in self.sources:
            if s == "gt-pose":
                # Scoring-side floor: GT scale and GT pose, never a method's input.
                sc = gt_scale(pair, np.load(frame["depth"]), reg.conf_threshold)
                m = (pair.conf_frame > reg.conf_threshold) & np.isfinite(pair.pts_frame).all(-1) & _filter_mask(pair, reg)
                cam_xyz, _ = voxel_downsample(pair.pts_frame[m].astype(np.float64) * sc,
                                              np.zeros((int(m.sum()), 3), np.uint8), reg.voxel_m)
                cfw = frame["cam_from_world"]
                wfc = np.eye(4)
                wfc[:3, :3] = cfw[:, :3].T
                wfc[:3, 3] = -cfw[:, :3].T @ cfw[:, 3]
                xyz = apply_transform(wfc, cam_xyz.astype(np.float64))
                inside = crop_aoi(xyz, self.site.aoi)
                sight = sight_points(xyz, ~inside, reg.voxel_m, reg.sight_max_points) if self.site.aoi else None
                out[s] = FedCloud(xyz[inside], wfc[:3, 3], None, sight)
                self.fed_points[s].append((int(inside.sum()), 0 if sight is None else len(sight)))
                self._count(s, "fed")
                continue
            if s == "2dfm-ransac":
                res = register_pair(pair, rgb, self.bundle, first, self.cfg, pose_prior=pnp)
                if res.ok:
                    refine = res.extras.get("pose_refine") or {}
                    self._count(s, "pnp_pose_adopted" if refine.get("source") == "pnp" else "pnp_pose_declined")
            elif s == "2dfm-ransac-sim3":
                res = register_pair(pair, rgb, self.bundle, first, self.cfg_sim3)
            elif s == "pnp":
                res = pnp
            else:  # pnp+densify: the daemon's Agent.process_tick path (a densify failure keeps the sparse cloud)
                res = pnp
                if res.ok:
                    res = self.path.densify(cam, rgb, pnp, when)
                    note = res.extras.get("densify") or {}
                    self.densify_s.append(float(note.get("time_s", 0.0)))
                    if note.get("points", 0) > 0:
                        self._count(s, "densified")
                        self.dense_points.append(int(note["points"]))
                    else:
                        self._count(s, "kept_sparse")
            if not res.ok or res.camera_centre is None or len(res.cloud_xyz) == 0:
                self._refuse(s, frame, res)
                continue
            self._count(s, "fed")
            sight = None if res.sight_xyz is None or not len(res.sight_xyz) else self.georef.points(res.sight_xyz)
            self.fed_points[s].append((len(res.cloud_xyz), 0 if sight is None else len(sight)))
            out[s] = FedCloud(self.georef.points(res.cloud_xyz), self.georef.points(res.camera_centre)[0],
                              res.cloud_weight, sight)
        return out


#: The bench's epoch (UNIX s) for the simulator's clock: any fixed time; the model reads only differences.
T0 = 1_000_000.0
#: From one construction stage's day to the next's (s): the bench's frame times put each stage this much
#: after the one before, then the simulator's clock within the stage.
STAGE_GAP_S = 100_000.0


class StageFusion:
    """The sim's frames fused stage by stage into one SiteModel per source, as ``bench changes`` does (shared by
    ``bench progress``): the site, its reference bundle georeferenced onto the simulator's frame, the
    :class:`FrameSources` feed and the models. :meth:`stage_frames` the frames of a stage (at most
    ``max_frames``, spread over the cameras), :meth:`when` a frame's time stamp, :meth:`fuse` one frame into
    every source's model (the fuse times kept in ``update_s``)."""

    def __init__(self, sim_dir: Path, reference: Path, sources: list[str], voxel_m: float = 0.25,
                 profile: str = "site", size: tuple[int, int] = (512, 384), seed: int = 0,
                 model_params: dict[str, float] | None = None, min_stages: int = 1):
        from edgeagent.bench.registration import Site, _reference_georef
        from edgeagent.sitemodel import SiteModel, SiteModelParams
        from edgeagent.survey.bundle import ReferenceBundle

        self.site = site = Site(sim_dir)
        self.stages = sorted({f["stage"] for f in site.frames})
        if len(self.stages) < min_stages:
            from edgeagent.errors import BadInputError

            raise BadInputError(f"{sim_dir}: one construction stage only ({self.stages}); generate --preset small")
        self.bundle = ReferenceBundle.load(reference)
        self.geo = _reference_georef(reference)
        self.georef = bundle_to_site(self.bundle, sim_dir, exact=bool(self.geo["uses_ground_truth"]))
        self.feed = FrameSources(sim_dir, site, self.bundle, sources, profile=profile, size=size, seed=seed,
                                 georef=self.georef)
        self.params = SiteModelParams(voxel_m=voxel_m, **(model_params or {}))
        self.models = {s: SiteModel.create(site.aoi, self.params) for s in sources}
        self.grid = self.models[sources[0]].grid
        self.update_s: dict[str, list[float]] = {s: [] for s in sources}
        self.n_done = 0

    def stage_frames(self, stage: int, max_frames: int = 0) -> list[dict[str, Any]]:
        frames = sorted([f for f in self.site.frames if f["stage"] == stage], key=lambda f: (f["index"], f["camera"]))
        if max_frames and len(frames) > max_frames:
            frames = [frames[i] for i in np.unique(np.linspace(0, len(frames) - 1, max_frames).round().astype(int))]
        return frames

    def when(self, stage: int, frame: dict[str, Any]) -> float:
        """``frame``'s time stamp (UNIX s): each stage a day of its own, :data:`STAGE_GAP_S` after the one
        before (the work between them takes days: past ``densify_max_age_s``, so a stage-0 frame is never a
        stereo source for a stage-1 one), and within it the simulator's clock (the frame's ``time_s``:
        ``index x interval_s``, so a site generated with ``--interval`` spans hours of each day, as its moving
        and parked things do)."""
        return T0 + STAGE_GAP_S * self.stages.index(stage) + frame["time_s"]

    def between(self, stage: int) -> float:
        """A time after every frame of ``stage`` and before every frame of the next (midway between the two)."""
        last = max(self.when(f["stage"], f) for f in self.site.frames if f["stage"] == stage)
        later = [self.when(f["stage"], f) for f in self.site.frames if f["stage"] > stage]
        nxt = min(later) if later else last + STAGE_GAP_S
        return 0.5 * (last + nxt)

    def actor_stays(self) -> dict[int, float]:
        """Actor id -> the longest it stood at one place in any stage's day (s; ``inf``: never left), from a
        ``--busy`` site's ``sim.json`` (ground truth, scoring only); {} for a plain site."""
        import math

        from edgeagent.sim.actors import stay_s

        busy = self.site.meta.get("busy") or {}
        out: dict[int, float] = {}
        for per in (busy.get("stays_s") or {}).values():
            for a, v in per.items():
                out[int(a)] = max(out.get(int(a), 0.0), math.inf if v is None else float(v))
        for a in busy.get("actors", []):  # a site generated before the stays were recorded
            out.setdefault(int(a["id"]), stay_s(a))
        return out

    def fuse(self, frame: dict[str, Any], when: float) -> None:
        """Each source's cloud of ``frame`` fused into its model (counted in ``n_done``, the fuse's seed)."""
        self.n_done += 1
        for s, fed in self.feed.clouds(frame, when).items():
            rep = self.models[s].fuse(fed.xyz, fed.centre, when, frame["camera"], fed.weight, seed=self.n_done,
                                      sight=fed.sight)
            self.update_s[s].append(rep.seconds)


def run_bench(sim_dir: Path, reference: Path, sources: list[str], voxel_m: float = 0.25, max_frames: int = 0,
              profile: str = "site", size: tuple[int, int] = (512, 384), seed: int = 0,
              progress: bool = True, model_params: dict[str, float] | None = None,
              change_params: Any = None, keep: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run the benchmark; return the JSON document (one entry per source under ``sources``). ``keep``, a dict,
    receives the fused models (``models``, by source), the grid and the GT voxel sets, for a closer look."""
    import dataclasses

    from edgeagent.bench.registration import _progress
    from edgeagent.sitemodel import ChangeParams, extract_changes
    from edgeagent.sitemodel.grid import free_voxels, hit_voxels

    load0 = os.getloadavg()
    fusion = StageFusion(sim_dir, reference, sources, voxel_m=voxel_m, profile=profile, size=size, seed=seed,
                         model_params=model_params, min_stages=2)
    site, stages, feed, models, grid = fusion.site, fusion.stages, fusion.feed, fusion.models, fusion.grid
    geo, georef, params, update_s = fusion.geo, fusion.georef, fusion.params, fusion.update_s

    # GT visibility: voxels the frames see (hits) and cross (GT rays), per stage; and which of stage 0's voxels
    # that stage 1 no longer holds a stage-1 frame shows empty (its exact depth beyond them by a voxel: the
    # projective test on the GT depth, every voxel in view answered, where the 16th of the rays misses most).
    s0 = _gt_voxels(grid, sim_dir / "gt" / f"cloud_{stages[0]}.ply")
    s1 = _gt_voxels(grid, sim_dir / "gt" / f"cloud_{stages[1]}.ply")
    gone_gt = np.setdiff1d(s0, s1)
    gone_gt_xyz = grid.centres(gone_gt)
    gone_seen_through = np.zeros(len(gone_gt), bool)
    seen = {s: [] for s in stages}
    crossed = {s: [] for s in stages}
    t_between = None
    actor_keys: dict[int, list[np.ndarray]] = {}
    t_run = time.perf_counter()
    for stage in stages[:2]:
        for f in fusion.stage_frames(stage, max_frames):
            if progress:
                _progress(f"bench changes: stage {stage}, frame {fusion.n_done + 1} ({f['camera']} {f['index']}), "
                          f"{time.perf_counter() - t_run:.0f} s")
            when = fusion.when(stage, f)
            gt_xyz, gt_centre = _gt_view(f)
            for a, pts in _actor_points(f, by_actor=True).items():
                actor_keys.setdefault(a, []).append(hit_voxels(grid, pts)[0])
            keys, _ = hit_voxels(grid, gt_xyz)
            seen[stage].append(keys)
            # GT rays below the highest GT surface only (nothing above it can have been removed): a 16th of them.
            crossed[stage].append(free_voxels(grid, gt_centre, gt_xyz[::16], margin_m=voxel_m,
                                              z_top=float(gt_xyz[:, 2].max()) + voxel_m))
            if stage == stages[1]:
                gone_seen_through |= gt_shown_empty(grid, gt_centre, gt_xyz, gone_gt_xyz)
            fusion.fuse(f, when)
        if t_between is None:
            t_between = fusion.between(stage)
    n_done = fusion.n_done
    if progress:
        sys.stderr.write("\n")
    v0 = np.unique(np.concatenate(seen[stages[0]]))
    v1 = np.unique(np.concatenate(seen[stages[1]]))
    x1_rays = np.unique(np.concatenate(crossed[stages[1]]))
    x1 = np.union1d(x1_rays, gone_gt[gone_seen_through])
    gt_added = np.intersect1d(np.setdiff1d(s1, s0), v1)
    gone_seen = np.intersect1d(gone_gt, v0)
    gt_removed = np.intersect1d(gone_seen, x1)
    n_removed_rays = len(np.intersect1d(gone_seen, x1_rays))  # the GT before the projective test
    actors = {a: np.unique(np.concatenate(k)) for a, k in actor_keys.items()}
    all_actors = np.unique(np.concatenate(list(actors.values()))) if actors else np.zeros(0, np.int64)
    # How long each moving or parked thing stood at one place (GT), against the documented time constant.
    from edgeagent.config import SiteModelConfig

    tau = SiteModelConfig().min_persist_s  # the documented default (the daemon's), whatever --persist-s the run used
    stays = fusion.actor_stays()
    gt_changed = np.union1d(gt_added, gt_removed)
    if keep is not None:
        keep.update(models=models, grid=grid, s0=s0, s1=s1, gt_added=gt_added, gt_removed=gt_removed,
                    t_between=t_between)
    out: dict[str, Any] = {}
    for s in sources:
        model = models[s]
        ch = extract_changes(model, since=t_between, params=change_params)
        a_keys = grid.flat(grid.ijk(ch.added_xyz)[0])
        r_keys = grid.flat(grid.ijk(ch.removed_xyz)[0])
        regions = region_volumes(grid, [r for r in ch.regions if r.kind == "added"], gt_added) + \
            region_volumes(grid, [r for r in ch.regions if r.kind == "removed"], gt_removed)
        errs = [r["volume_err_rel"] for r in regions if r["volume_err_rel"] is not None]
        u = np.asarray(update_s[s]) if update_s[s] else np.zeros(1)
        sc_a, sc_r = score(grid, a_keys, gt_added), score(grid, r_keys, gt_removed)
        sc_a["false"] = false_breakdown(grid, a_keys, gt_added, s0, s1)
        sc_r["false"] = false_breakdown(grid, r_keys, gt_removed, s0, s1)
        out[s] = {"voxel_m": voxel_m, "added": sc_a, "removed": sc_r,
                  "regions": regions, "region_volume_err_rel_median": float(np.median(errs)) if errs else None,
                  "update_s": float(np.median(u)), "update_s_p95": float(np.percentile(u, 95)),
                  "update_s_max": float(u.max()), "clouds_fused": feed.counts[s].get("fed", 0),
                  "frames_rejected": feed.counts[s].get("rejected", 0), "frame_counts": dict(feed.counts[s]),
                  "rejected_reasons": dict(sorted(feed.rejected[s].items(), key=lambda kv: -kv[1])),
                  "model_voxels": len(model), "model_memory_bytes": model.nbytes,
                  "model_saved_bytes": len(model.to_bytes()[1]), "source": s, "label": SOURCE_LABELS[s],
                  "uses_ground_truth": s in GT_SOURCES,
                  "transient_regions": transient_regions(grid, ch.regions, actors, gt_changed, stays, tau),
                  "stayed_regions": stayed_regions(grid, ch.regions, actors, gt_changed, stays, tau),
                  "held_back_regions": [r.to_json() for r in ch.transient]}
        fed = np.asarray(feed.fed_points.get(s) or [(0, 0)], np.int64)
        out[s]["cloud_points_median"] = int(np.median(fed[:, 0]))
        out[s]["sight_points_median"] = int(np.median(fed[:, 1]))
        # The same model without the occupied-share rule (min_occupied_share = 0): what the rule changes, on
        # the same frames and clouds.
        cp = change_params or ChangeParams()
        truth = (grid, gt_added, actors, gt_changed, stays, tau)
        if cp.min_occupied_share > 0:
            out[s]["without_share_rule"] = _rule_variant(model, t_between, dataclasses.replace(cp, min_occupied_share=0.0),
                                                         *truth)
        if cp.min_persist_s > 0:  # ... and without the time constant (min_persist_s = 0): what tau changes
            out[s]["without_persistence"] = _rule_variant(model, t_between, dataclasses.replace(cp, min_persist_s=0.0),
                                                          *truth)
        if s == "pnp+densify":
            out[s]["densify"] = {"time_s_median": float(np.median(feed.densify_s)) if feed.densify_s else None,
                                 "points_median": int(np.median(feed.dense_points)) if feed.dense_points else 0}
    return {"sim": str(sim_dir), "reference": str(reference), "preset": site.meta.get("preset"), "profile": profile,
            "size": f"{size[0]}x{size[1]}", "frames": n_done, "frames_per_stage": max_frames or None,
            "survey_choice": feed.survey_choice, "grid": grid.to_json(),
            "reference_georef": geo, "scored_through": georef.info,
            "model_params": dataclasses.asdict(params),
            "gt": {"added_voxels": int(len(gt_added)), "removed_voxels": int(len(gt_removed)),
                   "removed_voxels_rays_only": int(n_removed_rays),
                   "actor_voxels": int(len(all_actors)), "time_constant_s": tau,
                   "actor_stays_s": {str(a): (v if np.isfinite(v) else None) for a, v in sorted(stays.items())}},
            "change_params": dataclasses.asdict(change_params) if change_params is not None else None,
            "sources": out, "cpus": os.cpu_count(), "load_avg": list(load0), "load_avg_end": list(os.getloadavg())}


def format_report(doc: dict[str, Any]) -> str:
    lines = [f"bench changes: {doc['preset']} preset, {doc['frames']} frames over two stages, pointmap profile "
             f"{doc['profile']} at {doc['size']}, voxel {doc['grid']['voxel_m']:g} m; GT: {doc['gt']['added_voxels']} "
             f"added, {doc['gt']['removed_voxels']} removed voxels (visible)"]
    lines.append(f"{'source':12s} {'add P':>6s} {'add R':>6s} {'rem P':>6s} {'rem R':>6s}  (strict: add P/R, rem P/R)  "
                 f"{'regions':>7s} {'vol err':>7s} {'update s':>8s} {'p95':>6s} {'memory MB':>9s} clouds")
    def f(v: float | None, w: int = 6) -> str:
        return f"{'-':>{w}s}" if v is None else f"{v:{w}.3f}"

    for s, r in doc["sources"].items():
        a, m = r["added"], r["removed"]
        ve = r["region_volume_err_rel_median"]
        vtxt = "-" if ve is None else f"{ve:.2f}"
        lines.append(f"{s:12s} {f(a['precision'])} {f(a['recall'])} {f(m['precision'])} {f(m['recall'])}  "
                     f"({f(a['precision_strict'], 0)}/{f(a['recall_strict'], 0)}, "
                     f"{f(m['precision_strict'], 0)}/{f(m['recall_strict'], 0)})"
                     f"  {len(r['regions']):7d} {vtxt:>7s} {r['update_s']:8.3f} "
                     f"{r['update_s_p95']:6.3f} {r['model_memory_bytes'] / 1e6:9.1f} {r['clouds_fused']}"
                     f" (+{r['frames_rejected']} rejected)")
    for s, r in doc["sources"].items():
        for kind in ("added", "removed"):
            why = r[kind].get("precision_undefined")
            if why:
                lines.append(f"{s}: {kind} precision undefined: {why}")
    for s, r in doc["sources"].items():
        counts = ", ".join(f"{k} {v}" for k, v in sorted(r.get("frame_counts", {}).items()))
        lines.append(f"{s}: {r.get('label', '')}; frames: {counts}")
        if r.get("rejected_reasons"):
            lines.append(f"{s}: refused: " + ", ".join(f"{k} {v}" for k, v in r["rejected_reasons"].items()))
        if r.get("transient_regions") is not None and doc["gt"].get("actor_voxels"):
            tau = doc["gt"].get("time_constant_s")
            lines.append(f"{s}: {len(r['transient_regions'])} region(s) reported where only a moving thing or one "
                         f"parked under {tau:g} s was; {len(r.get('stayed_regions', []))} where one stood longer; "
                         f"{len(r.get('held_back_regions', []))} held back by the persistence rule")
        w = r.get("without_share_rule")
        if w:
            lines.append(f"{s}: without the occupied-share rule: add P {f(w['added']['precision'], 0)}, R "
                         f"{f(w['added']['recall'], 0)}, {w['transient_regions']} region(s) where only a moving or "
                         f"parked thing was, {w['held_back_regions']} held back")
        w = r.get("without_persistence")
        if w:
            lines.append(f"{s}: without the time constant: add P {f(w['added']['precision'], 0)}, R "
                         f"{f(w['added']['recall'], 0)}, {w['transient_regions']} region(s) where only a moving thing "
                         f"or one parked under it was, {w['stayed_regions']} where one stood longer")
        if r.get("sight_points_median"):
            lines.append(f"{s}: {r['cloud_points_median']} cloud points and {r['sight_points_median']} sight points "
                         f"(beyond the AOI: depth for the free-space test) median per frame")
        d = r.get("densify")
        if d and d["time_s_median"] is not None:
            lines.append(f"{s}: densify {d['time_s_median']:.1f} s median per frame, {d['points_median']} points median")
    via = doc.get("scored_through") or {}
    if via and not via.get("identity"):
        lines.append(f"reference georeferenced by {(doc.get('reference_georef') or {}).get('method')}: the methods ran in "
                     f"its frame, their clouds carried into the simulator's by the survey cameras' similarity (shift "
                     f"{via['shift_m']:.2f} m, rotation {via['rotation_deg']:.3f} deg, residual median "
                     f"{via['residual_median_m']:.4f} m)")
    per_stage = f", at most {doc['frames_per_stage']} frames per stage" if doc.get("frames_per_stage") else ""
    lines.append(f"survey images chosen by {doc['survey_choice']}{per_stage}")
    lines.append(f"machine: {doc['cpus']} CPUs, load average {doc['load_avg'][0]:.1f} at the start, "
                 f"{doc['load_avg_end'][0]:.1f} at the end")
    return "\n".join(lines)


def stage_bench_args(args: argparse.Namespace) -> tuple[list[str], Path]:
    """The ``--sources`` list and ``--sim`` folder of a bench that fuses a sim's stages (``bench changes``,
    ``bench progress``), checked: BadInputError naming the bad source, voxel size or folder."""
    from edgeagent.errors import BadInputError

    sources = [s.strip() for s in args.sources.split(",") if s.strip()]
    bad = [s for s in sources if s not in SOURCES]
    if bad or not sources:
        raise BadInputError(f"--sources: unknown {', '.join(bad) or '(none)'} (known: {', '.join(SOURCES)})")
    if not (np.isfinite(args.voxel) and args.voxel > 0):
        raise BadInputError(f"--voxel {args.voxel}: must be a finite size > 0 (m)")
    sim_dir = Path(args.sim)
    if not (sim_dir / "sim.json").exists():
        raise BadInputError(f"{sim_dir}: not a simulated site (no sim.json)")
    return sources, sim_dir


def run(args: argparse.Namespace) -> int:
    from edgeagent.bench.registration import parse_size
    from edgeagent.errors import BadInputError
    from edgeagent.sitemodel import ChangeParams

    sources, sim_dir = stage_bench_args(args)
    share = {}
    if args.min_share is not None:
        if not (0.0 <= args.min_share <= 1.0):
            raise BadInputError(f"--min-share {args.min_share}: must be a share in [0, 1]")
        share = {"min_occupied_share": args.min_share}
    t0 = time.perf_counter()
    doc = run_bench(sim_dir, Path(args.reference), sources, voxel_m=args.voxel, max_frames=args.frames,
                    profile=args.profile, size=parse_size(args.size), seed=args.seed,
                    model_params=parse_model_params(args.model_params),
                    change_params=ChangeParams(min_frames=args.min_frames, keep_out=args.keep_out,
                                               min_persist_s=args.persist_s, **share))
    doc["wall_s"] = time.perf_counter() - t0
    print(format_report(doc))
    if args.json:
        head = headline_source(sources)
        flat = {"voxel_m": args.voxel, **{k: doc["sources"][head][k] for k in (
            "added", "removed", "regions", "transient_regions", "update_s", "source", "uses_ground_truth")}}
        Path(args.json).write_text(json.dumps({**flat, "all": doc}, indent=1, default=json_default) + "\n")
        sys.stderr.write(f"wrote {args.json}\n")
    return 0
