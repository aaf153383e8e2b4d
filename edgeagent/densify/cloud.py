"""One registered frame -> a dense, coloured, scored cloud in the site frame (sources, range, sweep)."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from edgeagent.config import RegistrationConfig
from edgeagent.densify.planesweep import DepthMap, SweepParams, View, plane_sweep
from edgeagent.densify.views import SourceChoice, depth_range, height_range, select_sources

__all__ = ["DenseParams", "DenseCloud", "densify_view", "backproject", "sweep_heights"]


@dataclass(frozen=True)
class DenseParams:
    """``[registration] densify_*`` settings: frame resolution (long side, px), sources, the sweep."""

    long_side: int = 640
    max_sources: int = 4
    min_overlap: float = 0.25
    min_angle_deg: float = 1.5
    max_angle_deg: float = 40.0
    #: Live views taken first among the sources (``select_sources``' ``min_live``); None: as many as the
    #: sweep needs agreeing sources (``sweep.min_sources``), so new geometry seen by that many live views can
    #: get a depth.
    min_live: int | None = None
    sweep: SweepParams = field(default_factory=SweepParams)
    #: The confidence (fusion weight, 0-1) of a point from the sweep's edge band (``DepthMap.edge``): the
    #: rim pixels the edge rule keeps, among them what fattening the colour could not tell from a rim. The
    #: site model counts such a point as this fraction of one, and a voxel only such points reach once a second
    #: camera reaches it too (docs/sitemodel.md "Evidence of a rim"); others are 1.
    edge_weight: float = 0.25

    @classmethod
    def from_config(cls, reg: RegistrationConfig) -> DenseParams:
        """The ``[registration] densify_*`` keys."""
        return cls(long_side=reg.densify_long_side, max_sources=reg.densify_sources,
                   sweep=SweepParams(n_planes=reg.densify_planes, horizontal_planes=reg.densify_horizontal_planes,
                                     window=reg.densify_window, min_ncc=reg.densify_min_ncc,
                                     edge_band_px=reg.densify_edge_band_px, edge_rule=reg.densify_edge_rule),
                   edge_weight=reg.densify_edge_weight)


@dataclass(frozen=True)
class DenseCloud:
    """``xyz`` (N, 3) float32 site frame, ``rgb`` (N, 3) uint8, ``score`` (N,) float32 (aggregated NCC),
    ``weight`` (N,) float32 the point's confidence for fusion (``DenseParams.edge_weight`` in the edge band,
    1 elsewhere); empty with ``reason`` when the frame could not be densified; ``depth`` the depth map (or
    None)."""

    xyz: np.ndarray
    rgb: np.ndarray
    score: np.ndarray
    sources: tuple[SourceChoice, ...] = ()
    depth: DepthMap | None = None
    reason: str = ""
    time_s: float = 0.0
    weight: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))

    @property
    def n(self) -> int:
        return len(self.xyz)


def backproject(view: View, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Site-frame points (N, 3) float64 of the finite pixels of ``depth`` (z-depth, m), and their (v, u)."""
    v, u = np.nonzero(np.isfinite(depth))
    d = depth[v, u].astype(np.float64)
    k = view.K
    cam = np.stack([(u - k[0, 2]) / k[0, 0] * d, (v - k[1, 2]) / k[1, 1] * d, d], axis=1)
    return (cam - view.t) @ view.R, np.stack([v, u], axis=1)


def _empty(reason: str, t0: float, sources=(), depth=None) -> DenseCloud:
    return DenseCloud(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8), np.zeros(0, np.float32),
                      tuple(sources), depth, reason, time.perf_counter() - t0)


#: The horizontal planes reaching up to the highest surface keep their step, up to this many times
#: ``SweepParams.horizontal_planes`` (a tall structure in view, a crane's tower, coarsens the step instead).
MAX_HORIZONTAL_PLANES_FACTOR = 2.0


def sweep_heights(ref: View, scene_pts: np.ndarray, sweep: SweepParams) -> tuple[tuple[float, float] | None, SweepParams]:
    """The horizontal planes' height range for ``ref`` and the sweep parameters for it.

    ``sweep.horizontal_planes`` spans the heights of the middle 98 % of the survey points in view
    (:func:`~edgeagent.densify.views.height_range`); the range is extended up to the highest surface in view
    (``up_to_top``: a roof, which the 99th percentile leaves out) with planes at the same step, at most
    :data:`MAX_HORIZONTAL_PLANES_FACTOR` times as many."""
    base = height_range(ref, scene_pts)
    full = height_range(ref, scene_pts, up_to_top=True)
    if base is None or full is None or sweep.horizontal_planes < 2 or full[1] <= base[1]:
        return base, sweep
    step = (base[1] - base[0]) / (sweep.horizontal_planes - 1)
    n = int(np.ceil((full[1] - full[0]) / step - 1e-9)) + 1 if step > 0 else sweep.horizontal_planes
    n = min(n, int(MAX_HORIZONTAL_PLANES_FACTOR * sweep.horizontal_planes))
    return full, replace(sweep, horizontal_planes=n)


def densify_view(ref: View, ref_rgb: np.ndarray, candidates: Sequence[View], scene_pts: np.ndarray,
                 params: DenseParams = DenseParams()) -> DenseCloud:
    """Dense cloud of ``ref`` (a registered frame at stereo resolution, with ``ref_rgb`` its colours)
    from the best ``candidates`` (other live frames, survey views); ``scene_pts`` (M, 3): the survey's
    points, which give the depth range and the overlap of each candidate."""
    t0 = time.perf_counter()
    rng = depth_range(ref, scene_pts)
    if rng is None:
        return _empty("fewer than 20 survey points in the frame's view", t0)
    sources = select_sources(ref, candidates, scene_pts, max_sources=params.max_sources,
                             min_overlap=params.min_overlap, min_angle_deg=params.min_angle_deg,
                             max_angle_deg=params.max_angle_deg,
                             min_live=params.sweep.min_sources if params.min_live is None else params.min_live)
    if len(sources) < params.sweep.min_sources:
        return _empty(f"{len(sources)} source view(s) with overlap and baseline (need {params.sweep.min_sources})", t0, sources)
    heights, sweep = sweep_heights(ref, scene_pts, params.sweep)
    dm = plane_sweep(ref, [s.view for s in sources], rng[0], rng[1], sweep, heights=heights, colour=ref_rgb)
    xyz, vu = backproject(ref, dm.depth)
    if not len(xyz):
        return _empty("no photo-consistent depth", t0, sources, dm)
    rgb = ref_rgb[vu[:, 0], vu[:, 1]]
    weight = np.ones(len(xyz), np.float32)
    if dm.edge is not None:
        weight[dm.edge[vu[:, 0], vu[:, 1]]] = params.edge_weight
    return DenseCloud(xyz.astype(np.float32), np.ascontiguousarray(rgb, np.uint8), dm.score[vu[:, 0], vu[:, 1]],
                      tuple(sources), dm, "", time.perf_counter() - t0, weight)
