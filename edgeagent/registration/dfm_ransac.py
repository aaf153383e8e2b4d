"""2DFM-RANSAC (paper §2.4): pointmap pixel matches + survey tie points -> Sim3 -> site-frame cloud.

Pure numpy/scipy. The steps:

1. pixel matches (frame network px, survey network px) from mutual nearest neighbours in 3D
   (``edgeagent.pointmap.matching``);
2. survey network px -> original survey px (:class:`~edgeagent.pointmap.base.ImageMapping`) -> nearest
   tie-point keypoint within ``r`` px -> site XYZ ``P``; frame network px -> frame pointmap -> local XYZ ``Q``;
3. scale ``s`` = median of ``|P_i - P_j| / |Q_i - Q_j|`` over random pairs;
4. RANSAC over a rigid motion on ``(s Q, P)`` with an adaptive iteration count, local optimisation (Sim3,
   Umeyama) whenever the best hypothesis improves, and a final Sim3 refinement on the inliers;
5. the frame's whole confident pointmap into the site frame, coloured from the frame, cropped to the
   area of interest and voxel-downsampled.

Frames: ``Q`` and the pointmaps are in the frame camera's coordinates (x right, y down, z forward) at the
network's unknown scale; ``P`` and every output are in the site frame (metres, z up).
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial import cKDTree

from edgeagent.geometry import sim3_parts, umeyama
from edgeagent.pointmap.base import ImageMapping, PairPointmaps
from edgeagent.registration.common import (
    Reject,
    StageTimer,
    check_thresholds,
    depth_consistency_mask,
    pointmap_cloud_and_sight,
)
from edgeagent.registration.pose_fusion import place_on_pnp_pairs, place_on_pose, ray_pointmap
from edgeagent.registration.result import RegistrationResult
from edgeagent.registration.self_calibration import Intrinsics

if TYPE_CHECKING:
    from edgeagent.config import RegistrationConfig
    from edgeagent.survey.bundle import ReferenceBundle

__all__ = [
    "METHOD",
    "TiePointIndex",
    "RansacFit",
    "tie_point_index",
    "survey_net_to_original",
    "lookup_tie_points",
    "frame_points_at",
    "estimate_scale",
    "ransac_sim3",
    "refine_sim3",
    "register_matches",
    "assess_fit",
    "registered_pointmap",
]

METHOD = "2dfm-ransac"

#: Random point pairs drawn for the scale median (paper §2.4.3, Fig. 7).
SCALE_PAIRS = 20_000
#: RANSAC hypotheses drawn and scored together (numpy batch).
BATCH = 64
#: Points used to score hypotheses; the best is then re-scored on all pairs.
SCORE_POINTS = 1000
#: Local-optimisation rounds (Sim3 refit on the inliers, re-score) each time the best improves.
LO_ROUNDS = 4


# ------------------------------------------------------------------------------------------ tie points


@dataclass(frozen=True)
class TiePointIndex:
    """The tie points of one survey image with a KD-tree over their keypoint pixels.

    ``xy`` are original survey-image pixels, ``xyz`` site-frame metres, row for row.
    """

    name: str
    xy: np.ndarray
    xyz: np.ndarray
    point3d_ids: np.ndarray
    tree: cKDTree | None = field(repr=False, default=None)

    @classmethod
    def build(cls, name: str, xy: np.ndarray, xyz: np.ndarray, point3d_ids: np.ndarray | None = None) -> TiePointIndex:
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        if len(xy) != len(xyz):
            raise ValueError(f"tie points of {name!r}: {len(xy)} keypoints but {len(xyz)} 3D points")
        ids = np.arange(len(xy), dtype=np.int64) if point3d_ids is None else np.asarray(point3d_ids, np.int64)
        tree = cKDTree(xy) if len(xy) else None
        return cls(name=name, xy=xy, xyz=xyz, point3d_ids=ids, tree=tree)

    def __len__(self) -> int:
        return len(self.xy)

    def lookup(self, xy_orig: np.ndarray, radius_px: float) -> tuple[np.ndarray, np.ndarray]:
        """Nearest tie point within ``radius_px`` of each original-image pixel: (row, -1 if none; distance px)."""
        xy_orig = np.asarray(xy_orig, dtype=np.float64).reshape(-1, 2)
        if self.tree is None or len(xy_orig) == 0:
            return np.full(len(xy_orig), -1, dtype=np.int64), np.full(len(xy_orig), np.inf)
        dist, idx = self.tree.query(xy_orig, k=1, distance_upper_bound=radius_px)
        idx = np.asarray(idx, dtype=np.int64)
        idx[~np.isfinite(dist)] = -1
        return idx, dist


# One KD-tree per (bundle, survey image), built on first use. Keyed weakly by the bundle so that a
# reloaded bundle never sees a stale tree.
_INDEX_CACHE: weakref.WeakKeyDictionary[ReferenceBundle, dict[str, TiePointIndex]] = weakref.WeakKeyDictionary()


def tie_point_index(bundle: ReferenceBundle, name: str) -> TiePointIndex:
    """The cached :class:`TiePointIndex` of survey image ``name`` of a ``ReferenceBundle``."""
    try:
        per_bundle = _INDEX_CACHE.setdefault(bundle, {})
    except TypeError:  # not weak-referenceable: no cache
        per_bundle = {}
    index = per_bundle.get(name)
    if index is None:
        tp = bundle.tie_points(name)
        index = TiePointIndex.build(name, tp.xy, tp.xyz, tp.point3d_ids)
        per_bundle[name] = index
    return index


def survey_net_to_original(uv_net: np.ndarray, mappings: Sequence[ImageMapping]) -> np.ndarray:
    """Network pixels -> original survey pixels through a chain of mappings, innermost (network) first.

    E.g. ``(pair.survey_map, bundle.network_mapping(name))`` when the survey image handed to the pointmap
    source was the bundle's stored, already resized copy.
    """
    xy = np.asarray(uv_net, dtype=np.float64)
    for m in mappings:
        xy = m.to_original(xy)
    return xy


def lookup_tie_points(
    uv_survey_net: np.ndarray, mappings: Sequence[ImageMapping], index: TiePointIndex, radius_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """Survey network pixels (N,2) -> (tie-point row (N,) int64, -1 = none within ``radius_px``; site XYZ (N,3)).

    ``radius_px`` is in original survey-image pixels. Rows without a tie point get NaN XYZ.
    """
    idx, xyz, _ = _lookup(uv_survey_net, mappings, index, radius_px)
    return idx, xyz


def _lookup(uv_survey_net, mappings, index, radius_px):
    xy = survey_net_to_original(uv_survey_net, mappings)
    idx, dist = index.lookup(xy, radius_px)
    xyz = np.full((len(idx), 3), np.nan)
    ok = idx >= 0
    xyz[ok] = index.xyz[idx[ok]]
    return idx, xyz, dist


def frame_points_at(pts_frame: np.ndarray, uv_frame: np.ndarray) -> np.ndarray:
    """Frame pointmap (H,W,3) sampled at network pixels (N,2) ``(u = column, v = row)``, nearest pixel."""
    h, w = pts_frame.shape[:2]
    uv = np.rint(np.asarray(uv_frame, dtype=np.float64)).astype(np.int64)
    u = np.clip(uv[:, 0], 0, w - 1)
    v = np.clip(uv[:, 1], 0, h - 1)
    return pts_frame[v, u].astype(np.float64)


# --------------------------------------------------------------------------------------------- scale


def estimate_scale(
    p_site: np.ndarray, q_local: np.ndarray, n_pairs: int = SCALE_PAIRS, seed: int = 0
) -> tuple[float, float, np.ndarray]:
    """Scale from local (pointmap) units to metres: median of distance ratios over random pairs.

    The paper's eq. 10 writes ``||p_i - p_j||^2 / ||q_i - q_j||^2``; squaring both norms would estimate s^2,
    not s, so that is a typo: plain (unsquared) distances are used here.

    Returns ``(scale, spread, ratios)`` where ``spread`` = IQR / median of the ratios (dimensionless) and
    ``ratios`` are the ratios used. Raises :class:`Reject` with too few usable pairs.
    """
    p = np.asarray(p_site, dtype=np.float64)
    q = np.asarray(q_local, dtype=np.float64)
    n = len(p)
    if n < 3:
        raise Reject(f"too few 3D-3D pairs for the scale ({n} < 3)")
    rng = np.random.default_rng(seed)
    m = min(n_pairs, n * (n - 1) // 2)
    i = rng.integers(0, n, size=m)
    j = rng.integers(0, n - 1, size=m)
    j = j + (j >= i)  # j != i
    dp = _row_norms(p[i] - p[j])
    dq = _row_norms(q[i] - q[j])
    # Pairs closer than a small fraction of the cloud's extent carry mostly noise in the ratio.
    extent_q = float(np.linalg.norm(q.max(0) - q.min(0)))
    keep = (dq > 1e-3 * extent_q) & (dp > 0) & np.isfinite(dp) & np.isfinite(dq)
    if keep.sum() < 10 or extent_q <= 0:
        raise Reject(f"too few usable point pairs for the scale ({int(keep.sum())} < 10)")
    ratios = dp[keep] / dq[keep]
    q25, med, q75 = np.percentile(ratios, [25, 50, 75])
    if not med > 0:
        raise Reject("scale median is not positive")
    return float(med), float((q75 - q25) / med), ratios


def _row_norms(d: np.ndarray) -> np.ndarray:
    """|row| of an (N, 3) array: the same additions as ``np.linalg.norm(d, axis=1)``, several times faster."""
    return np.sqrt((d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) + d[:, 2] * d[:, 2])


# -------------------------------------------------------------------------------------------- RANSAC


@dataclass(frozen=True)
class RansacFit:
    """A Sim3 ``transform`` (4x4) mapping local ``Q`` onto site ``P``, its inlier mask and figures."""

    transform: np.ndarray
    inliers: np.ndarray
    iterations: int
    rmse_m: float
    #: Which sampling found it: ``median-scale`` or the ``sim3-minimal`` fallback.
    mode: str = "median-scale"

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())


def _batch_kabsch(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rigid fits mapping a[k] (B,n,3) onto b[k]: rotations (B,3,3), translations (B,3)."""
    ca = a.mean(axis=1)
    cb = b.mean(axis=1)
    h = np.einsum("bni,bnj->bij", b - cb[:, None], a - ca[:, None])  # cov(dst, src)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(u @ vt))
    d[d == 0] = 1.0
    u[:, :, 2] *= d[:, None]
    r = u @ vt
    t = cb - np.einsum("bij,bj->bi", r, ca)
    return r, t


def _thr2(q_norm: np.ndarray, scale, threshold_m: float, threshold_rel: float) -> np.ndarray:
    """Squared per-pair inlier distance: max(threshold_m, threshold_rel * range)², range = scale * |Q| (m).

    ``q_norm`` (N,) is |Q| in pointmap units (the distance from the frame camera); ``scale`` a float or (B,1).
    A pointmap's error grows with depth, so a fixed metre threshold is too tight far away and too loose
    near; the relative part follows the depth. ``threshold_rel = 0`` gives the plain metre threshold.
    """
    if threshold_rel <= 0:
        return np.full(np.broadcast_shapes(np.shape(scale), q_norm.shape), threshold_m**2)
    return np.maximum(threshold_m, threshold_rel * np.asarray(scale) * q_norm) ** 2


def _msac(res2: np.ndarray, thr2: np.ndarray) -> np.ndarray:
    """MSAC cost (lower is better) of squared residuals (..., N) against per-pair squared thresholds."""
    return np.minimum(res2 / thr2, 1.0).sum(axis=-1)


def _residuals2(m: np.ndarray, q: np.ndarray, p: np.ndarray) -> np.ndarray:
    d = q @ m[:3, :3].T + m[:3, 3] - p
    return np.einsum("ni,ni->n", d, d)


def _scale_of(m: np.ndarray) -> float:
    return float(np.cbrt(abs(np.linalg.det(m[:3, :3]))))


def refine_sim3(
    q_local: np.ndarray,
    p_site: np.ndarray,
    transform: np.ndarray,
    threshold_m: float,
    rounds: int = LO_ROUNDS,
    threshold_rel: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Iterated Sim3 (Umeyama) refit on the inliers of ``transform``; returns (transform, inlier mask).

    Inliers: residual within ``max(threshold_m, threshold_rel * range)`` (see :func:`_thr2`, the range at
    the current scale). Stops when the inlier set no longer changes; keeps the input when a refit would
    lose inliers.
    """
    qn = np.linalg.norm(q_local, axis=1)
    best = transform
    inl = _residuals2(best, q_local, p_site) <= _thr2(qn, _scale_of(best), threshold_m, threshold_rel)
    for _ in range(rounds):
        if inl.sum() < 3:
            break
        try:
            cand = umeyama(q_local[inl], p_site[inl], with_scale=True)
        except ValueError:
            break
        cinl = _residuals2(cand, q_local, p_site) <= _thr2(qn, _scale_of(cand), threshold_m, threshold_rel)
        if cinl.sum() < inl.sum():
            break
        same = np.array_equal(cinl, inl)
        best, inl = cand, cinl
        if same:
            break
    return best, inl


def _degenerate(p: np.ndarray, min_side: float) -> np.ndarray:
    """(B,3,3) samples -> True where the triangle is too small or too thin to fix a rotation."""
    e1 = p[:, 1] - p[:, 0]
    e2 = p[:, 2] - p[:, 0]
    e3 = p[:, 2] - p[:, 1]
    area2 = np.linalg.norm(np.cross(e1, e2), axis=1)  # twice the area
    longest = np.max(np.stack([np.linalg.norm(e, axis=1) for e in (e1, e2, e3)], 1), axis=1)
    # area / longest^2 is a shape measure: 0 for collinear, ~0.43 for equilateral.
    return (longest < min_side) | (area2 < 0.02 * longest**2)


def _sample_scales(ps: np.ndarray, qs: np.ndarray) -> np.ndarray:
    """(B,3,3) site / local samples -> the scale of each sample's own Sim3 (ratio of RMS spreads)."""
    dp = ps - ps.mean(axis=1, keepdims=True)
    dq = qs - qs.mean(axis=1, keepdims=True)
    num = np.einsum("bni,bni->b", dp, dp)
    den = np.einsum("bni,bni->b", dq, dq)
    return np.sqrt(num / np.maximum(den, 1e-300))


def ransac_sim3(
    q_local: np.ndarray,
    p_site: np.ndarray,
    scale: float,
    *,
    threshold_m: float,
    max_iters: int,
    confidence: float,
    seed: int = 0,
    threshold_rel: float = 0.0,
    min_consensus: int = 3,
    modes: Sequence[str] = ("median-scale", "sim3-minimal"),
) -> RansacFit:
    """RANSAC over a Sim3 on ``(Q, P)``, with Sim3 local optimisation and a final refinement.

    ``q_local`` (N,3) pointmap units, ``p_site`` (N,3) metres, ``scale`` the median-of-ratios estimate,
    ``threshold_m`` / ``threshold_rel`` the per-pair inlier distance ``max(threshold_m, threshold_rel *
    range)`` in the site frame. Two sampling modes:

    * ``median-scale`` (first): rigid fits on ``(scale * Q, P)``; minimal samples whose side lengths
      disagree between ``scale * Q`` and ``P`` are skipped without a fit (the scale gate);
    * ``sim3-minimal`` (fallback, when the gate passed no sample or the best consensus is below
      ``min_consensus``): each sample's own Sim3 (its scale from the sample), gated only by the sample's
      inner consistency (its three side ratios agree). A median scale far off (most pairs outliers) then
      still finds the consensus.

    Samples whose site triangle is collinear or tiny are skipped in both. The iteration count adapts to the
    best inlier ratio (``log(1 - confidence) / log(1 - w^3)``), capped at ``max_iters`` per mode. Each new
    best gets a local optimisation (Umeyama refit on its inliers, iterated). Deterministic for a seed.
    Raises :class:`Reject` only when neither mode can form a hypothesis. ``modes`` restricts the modes
    tried (tests).
    """
    q = np.asarray(q_local, dtype=np.float64)
    p = np.asarray(p_site, dtype=np.float64)
    n = len(q)
    if n < 3:
        raise Reject(f"too few 3D-3D pairs for RANSAC ({n} < 3)")
    rng = np.random.default_rng(seed)
    score_idx = rng.choice(n, size=SCORE_POINTS, replace=False) if n > SCORE_POINTS else np.arange(n)
    q_s, p_s = q[score_idx], p[score_idx]
    qn_s = np.linalg.norm(q_s, axis=1)
    # A minimal sample must span more than the noise, but a coarse threshold must not outgrow the site.
    min_side = min(4.0 * threshold_m, 0.05 * float(np.linalg.norm(np.ptp(p, axis=0))))
    best: tuple[float, np.ndarray, str] | None = None  # (cost, transform, mode)
    iters = 0
    for mode in modes:
        found = _ransac_mode(mode, q, p, q_s, p_s, qn_s, scale, rng, threshold_m, threshold_rel, min_side,
                             max_iters, confidence)
        iters += found[2]
        if found[0] is not None and (best is None or found[1] < best[0]):
            best = (found[1], found[0], mode)
        if best is not None:
            thr2 = _thr2(qn_s, _scale_of(best[1]), threshold_m, threshold_rel)
            if int((_residuals2(best[1], q_s, p_s) <= thr2).sum() * n / len(q_s)) >= min_consensus:
                break
    if best is None:
        raise Reject("degenerate samples only (collinear, tiny or inconsistent triangles): no RANSAC hypothesis")
    final, inl = refine_sim3(q, p, best[1], threshold_m, rounds=10, threshold_rel=threshold_rel)
    if inl.sum() == 0:
        return RansacFit(final, inl, iters, float("inf"), best[2])
    rmse = float(np.sqrt(_residuals2(final, q[inl], p[inl]).mean()))
    return RansacFit(final, inl, iters, rmse, best[2])


def _ransac_mode(mode, q, p, q_s, p_s, qn_s, scale, rng, threshold_m, threshold_rel, min_side, max_iters,
                 confidence):
    """One sampling mode of :func:`ransac_sim3`: (best transform or None, its cost, hypotheses fitted)."""
    n = len(q)
    side_tol_abs = 2.0 * threshold_m
    side_tol_rel = 0.15 + 2.0 * threshold_rel
    best_cost, best_m, best_w = np.inf, None, 0.0
    needed = max_iters
    it = tries = 0
    while it < min(needed, max_iters) and tries < 20 * max_iters:
        idx = rng.integers(0, n, size=(BATCH, 3))
        tries += BATCH
        distinct = (idx[:, 0] != idx[:, 1]) & (idx[:, 0] != idx[:, 2]) & (idx[:, 1] != idx[:, 2])
        ps = p[idx]
        if mode == "median-scale":
            s_k = np.full(BATCH, scale)
        else:
            with np.errstate(invalid="ignore", divide="ignore"):
                s_k = _sample_scales(ps, q[idx])
        qs = s_k[:, None, None] * q[idx]
        ok = distinct & ~_degenerate(ps, min_side=min_side) & np.isfinite(s_k) & (s_k > 0)
        for a, b in ((0, 1), (0, 2), (1, 2)):
            dp = np.linalg.norm(ps[:, a] - ps[:, b], axis=1)
            dq = np.linalg.norm(qs[:, a] - qs[:, b], axis=1)
            ok &= np.abs(dp - dq) <= side_tol_abs + side_tol_rel * dp
        if not ok.any():
            continue
        take = np.flatnonzero(ok)[: max(1, min(BATCH, min(needed, max_iters) - it))]
        it += len(take)
        r, t = _batch_kabsch(qs[take], ps[take])
        sk = s_k[take]
        d = np.matmul(q_s[None] * sk[:, None, None], r.transpose(0, 2, 1))  # (B, n, 3)
        d += t[:, None, :]
        d -= p_s
        res2 = np.einsum("bni,bni->bn", d, d)
        thr2 = _thr2(qn_s, sk[:, None], threshold_m, threshold_rel)
        cost = _msac(res2, thr2)
        k = int(np.argmin(cost))
        if cost[k] < best_cost:
            m = np.eye(4)
            m[:3, :3] = r[k] * sk[k]
            m[:3, 3] = t[k]
            # Local optimisation: a Sim3 refit on the inliers also corrects the scale's error.
            m_lo, _ = refine_sim3(q_s, p_s, m, threshold_m, threshold_rel=threshold_rel)
            c = float(_msac(_residuals2(m_lo, q_s, p_s), _thr2(qn_s, _scale_of(m_lo), threshold_m, threshold_rel)))
            if c <= cost[k]:
                m = m_lo
            else:
                c = float(cost[k])
            if c < best_cost:
                best_cost, best_m = c, m
                w = float((_residuals2(m, q_s, p_s) <= _thr2(qn_s, _scale_of(m), threshold_m, threshold_rel)).mean())
                if w > best_w:
                    best_w = w
                    needed = _needed_iterations(w, confidence, max_iters)
    return best_m, best_cost, it


def _needed_iterations(w: float, confidence: float, cap: int) -> int:
    if w <= 0:
        return cap
    if w >= 1:
        return 1
    denom = math.log(max(1e-300, 1.0 - w**3))
    if denom == 0:
        return cap
    return int(min(cap, math.ceil(math.log(1.0 - confidence) / denom)))


# ------------------------------------------------------------------------------------------ the whole


#: The acceptance RMSE is taken over the pairs within this multiple of their RANSAC distance: a
#: misregistration shows there (the inlier RMSE alone is bounded by the threshold and cannot fail).
RMSE_BAND = 3.0


def assess_fit(q_local: np.ndarray, p_site: np.ndarray, transform: np.ndarray, reg: RegistrationConfig) -> dict[str, Any]:
    """The acceptance residual of a Sim3 on all 3D-3D pairs: ``{"rmse_m", "limit_m", "pairs"}``.

    ``rmse_m`` is the RMS residual (site metres) over every pair within ``RMSE_BAND`` x its RANSAC
    distance ``max(ransac_threshold_m, ransac_threshold_rel * range)`` (range = the pair's distance from
    the camera under ``transform``'s scale); ``limit_m`` = ``max(max_inlier_rmse_m, max_inlier_rmse_rel x
    the median range of those pairs)``; ``pairs`` how many were in the band. A correct fit has its inliers
    (small residuals) and few pairs in the band beyond; a wrong one has the band filled with residuals
    spread up to 3x the threshold. Uses nothing but the pairs and the config.
    """
    q = np.asarray(q_local, np.float64)
    p = np.asarray(p_site, np.float64)
    qn = np.linalg.norm(q, axis=1)
    s = _scale_of(transform)
    res2 = _residuals2(transform, q, p)
    band = res2 <= RMSE_BAND**2 * _thr2(qn, s, reg.ransac_threshold_m, reg.ransac_threshold_rel)
    if not band.any():
        return {"rmse_m": float("inf"), "limit_m": float(reg.max_inlier_rmse_m), "pairs": 0}
    rng_m = float(np.median(s * qn[band]))
    limit = max(reg.max_inlier_rmse_m, reg.max_inlier_rmse_rel * rng_m)
    return {"rmse_m": float(np.sqrt(res2[band].mean())), "limit_m": float(limit), "pairs": int(band.sum())}



def registered_pointmap(pair: PairPointmaps, res: RegistrationResult) -> np.ndarray:
    """The frame pointmap that ``res.world_from_camera`` maps into the site (H, W, 3).

    The pair's own pointmap, or, when pnp's pose was adopted (``extras["pose_refine"]`` holds its focal
    length), its depths along pnp's camera rays (:func:`~edgeagent.registration.pose_fusion.ray_pointmap`;
    results stored before the extras named pnp's principal point and distortion: at the image centre,
    without distortion, as they were placed then).
    """
    ref = res.extras.get("pose_refine") or {}
    if "focal_net_px" not in ref:
        return pair.pts_frame
    m = pair.frame_map
    if "principal_px" in ref:
        cx, cy = (float(c) for c in ref["principal_px"])
    else:
        cx, cy = (float(c) for c in m.to_original(np.array([ref["principal_net"]], np.float64))[0])
    camera = Intrinsics(m.orig_w, m.orig_h, float(ref["focal_net_px"]) / m.scale, cx, cy,
                        float(ref.get("k1", 0.0)), float(ref.get("k2", 0.0)))
    return ray_pointmap(pair.pts_frame, camera, m)


def register_matches(
    pair: PairPointmaps,
    uv_frame: np.ndarray,
    uv_survey: np.ndarray,
    index: TiePointIndex,
    reg: RegistrationConfig,
    *,
    survey_mappings: Sequence[ImageMapping] | None = None,
    frame_rgb: np.ndarray | None = None,
    aoi: Sequence[float] = (),
    survey_name: str | None = None,
    timings_ms: dict[str, float] | None = None,
    pose_prior: RegistrationResult | None = None,
) -> RegistrationResult:
    """Register one pointmap pair from its pixel matches (network pixels, ``(u, v)``) and tie points.

    ``reg`` is a :class:`~edgeagent.config.RegistrationConfig`. ``survey_mappings`` map survey network
    pixels back to the original survey image (default: ``(pair.survey_map,)``). Never raises for bad data:
    NaN/inf pointmaps, no matches, no tie points, too few pairs, degenerate samples and failed thresholds
    give ``status="rejected"`` with the reason and no cloud. ``pose_prior`` is pnp's result for the same
    frame, used when ``reg.pose_refine == "pnp"`` (:mod:`edgeagent.registration.pose_fusion`).
    """
    timings = dict(timings_ms or {})
    counts: dict[str, Any] = {"survey_image": survey_name, "simulated": pair.simulated}
    try:
        return _register(pair, uv_frame, uv_survey, index, reg, survey_mappings, frame_rgb, aoi, timings, counts,
                         pose_prior)
    except Reject as exc:
        return RegistrationResult(status="rejected", method=METHOD, reason=str(exc), timings_ms=timings, **_clean(counts))
    except (ValueError, np.linalg.LinAlgError, FloatingPointError) as exc:
        return RegistrationResult(
            status="rejected", method=METHOD, reason=f"numerical failure: {exc}", timings_ms=timings, **_clean(counts)
        )


def _clean(counts: dict[str, Any]) -> dict[str, Any]:
    keys = {"survey_image", "simulated", "n_matches", "n_pairs", "n_inliers", "inlier_ratio", "inlier_rmse_m",
            "scale", "scale_spread", "extras", "gate", "sim3_verdict"}
    return {k: v for k, v in counts.items() if k in keys}


def _register(pair, uv_frame, uv_survey, index, reg, survey_mappings, frame_rgb, aoi, timings, counts, pose_prior):
    lap = StageTimer(timings).lap
    if not pair.finite():
        raise Reject("pointmap holds NaN/inf values")
    uv_frame = np.asarray(uv_frame, dtype=np.float64).reshape(-1, 2)
    uv_survey = np.asarray(uv_survey, dtype=np.float64).reshape(-1, 2)
    counts["n_matches"] = len(uv_frame)
    if len(uv_frame) == 0:
        raise Reject("no pixel matches (empty confidence masks or no mutual nearest neighbours)")
    if len(index) == 0:
        raise Reject(f"survey image {index.name!r} has no tie points")
    mappings = tuple(survey_mappings) if survey_mappings is not None else (pair.survey_map,)
    tie_idx, p_site, dist = _lookup(uv_survey, mappings, index, reg.tie_radius_px)
    # One tie point may be the nearest to several matches: keep only the match closest to it, so that no
    # 3D point is counted twice by RANSAC and each gets its best pixel.
    rows = np.flatnonzero(tie_idx >= 0)
    rows = rows[np.lexsort((dist[rows], tie_idx[rows]))]
    _, first = np.unique(tie_idx[rows], return_index=True)
    rows = np.sort(rows[first])
    q_local = frame_points_at(pair.pts_frame, uv_frame[rows])
    p_site = p_site[rows]
    counts["n_pairs"] = len(rows)
    lap("tie_lookup")
    if len(rows) < max(3, reg.min_inliers):
        raise Reject(
            f"too few 3D-3D pairs: {len(rows)} of {len(uv_frame)} matches have a tie point within "
            f"{reg.tie_radius_px} px (registration.min_inliers = {reg.min_inliers})"
        )
    # The median of distance ratios over a random sample of pairs: robust while the inliers' ratios are
    # the most common, but with most pairs outliers it can be far off; RANSAC falls back to minimal Sim3
    # samples then, and the scale and its spread are re-estimated on the inliers below.
    scale0, spread_all, _ = estimate_scale(p_site, q_local, seed=reg.seed)
    counts["scale_spread"] = spread_all
    lap("scale")
    fit = ransac_sim3(
        q_local,
        p_site,
        scale0,
        threshold_m=reg.ransac_threshold_m,
        threshold_rel=reg.ransac_threshold_rel,
        max_iters=reg.ransac_max_iters,
        confidence=reg.ransac_confidence,
        seed=reg.seed,
        min_consensus=reg.min_inliers,
    )
    lap("ransac")
    s, r, t = sim3_parts(fit.transform)
    ratio = fit.n_inliers / len(rows)
    check = assess_fit(q_local, p_site, fit.transform, reg)
    spread = spread_all
    scale_inl = float("nan")
    if fit.n_inliers >= 3:
        try:
            scale_inl, spread, _ = estimate_scale(p_site[fit.inliers], q_local[fit.inliers], seed=reg.seed)
        except Reject:
            spread = float("inf")
    counts.update(
        n_inliers=fit.n_inliers, inlier_ratio=ratio, inlier_rmse_m=check["rmse_m"], scale=s, scale_spread=spread,
        extras={"scale_median": scale0, "scale_inliers": scale_inl, "scale_spread_all": spread_all,
                "ransac_iterations": fit.iterations, "ransac_mode": fit.mode,
                "rmse_limit_m": check["limit_m"], "rmse_pairs": check["pairs"],
                "ransac_inlier_rmse_m": fit.rmse_m},
    )
    sim3_reason = check_thresholds(fit.n_inliers, ratio, check["rmse_m"], spread, reg, rmse_limit_m=check["limit_m"])
    counts.update(gate="sim3", sim3_verdict=sim3_reason or "ok")
    transform, pts = fit.transform, pair.pts_frame
    placed = None
    if reg.pose_refine == "pnp":
        if pose_prior is None:
            placed = "pnp was not run"
        elif fit.n_inliers < reg.min_inliers:  # no Sim3 consensus: pnp's pose on its own pairs
            placed = place_on_pnp_pairs(pair.pts_frame, pair.conf_frame, pose_prior, pair.frame_map, reg,
                                        sim3=fit.transform)
        else:
            placed = place_on_pose(uv_frame[rows], q_local, p_site, fit.inliers, fit.transform, pose_prior,
                                   pair.frame_map, reg)
        lap("pose_fusion")
        if isinstance(placed, str):
            counts["extras"]["pose_refine"] = {"declined": placed}
            placed = None
    if placed is None:
        reason = sim3_reason
    else:
        # pnp's pose replaces the Sim3's (pnp's own acceptance has passed); the Sim3's figures stay in extras.
        counts["extras"]["sim3"] = {"n_inliers": fit.n_inliers, "inlier_ratio": ratio,
                                    "residual_rmse_m": check["rmse_m"], "rmse_limit_m": check["limit_m"],
                                    "scale": s, "scale_spread": spread, "camera_centre": t.tolist(),
                                    "would_reject": sim3_reason}
        counts["extras"]["pose_refine"] = placed.extras()
        counts.update(n_inliers=pose_prior.n_inliers, inlier_ratio=pose_prior.inlier_ratio,
                      inlier_rmse_m=pose_prior.inlier_rmse_m, scale=placed.depth_scale,
                      scale_spread=placed.depth_spread, gate="pnp")
        reason = ""
        if not placed.depth_spread <= reg.max_scale_spread:
            reason = (f"depth-ratio spread {placed.depth_spread:.3f} on pnp's pose > registration.max_scale_spread = "
                      f"{reg.max_scale_spread}")
        transform = placed.world_from_camera
        pts = ray_pointmap(pair.pts_frame, placed.camera, pair.frame_map)
        s, r, t = sim3_parts(transform)
    if reason:
        raise Reject(reason)
    keep = None
    if reg.cloud_filter == "depth":
        keep, info = depth_consistency_mask(pair.pts_frame, pair.conf_frame > reg.conf_threshold,
                                            sigmas=reg.cloud_filter_sigmas)
        counts["extras"]["cloud_filter"] = info
    xyz, rgb, sight = pointmap_cloud_and_sight(
        pts,
        pair.conf_frame,
        reg.conf_threshold,
        frame_rgb,
        pair.frame_map,
        transform,
        aoi=aoi,
        voxel_m=reg.voxel_m,
        max_points=reg.max_points,
        seed=reg.seed,
        keep=keep,
        net_rgb=pair.frame_net_rgb,
        sight_max_points=reg.sight_max_points,
    )
    lap("cloud")
    if len(xyz) == 0:
        raise Reject("no confident frame point falls inside the area of interest (site.aoi)")
    return RegistrationResult(
        status="ok",
        method=METHOD,
        world_from_camera=transform,
        camera_centre=t.copy(),
        camera_rotation=r.copy(),
        timings_ms=timings,
        cloud_xyz=xyz,
        cloud_rgb=rgb,
        sight_xyz=sight,
        **_clean(counts),
    )
