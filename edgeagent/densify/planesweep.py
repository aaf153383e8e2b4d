"""Plane-sweep multi-view stereo for one registered view (pure: numpy and OpenCV in, arrays out).

For each of ``n_planes`` fronto-parallel planes of the reference camera, sampled uniformly in inverse
depth over ``[depth_min, depth_max]``, every source image is warped onto the reference by the plane's
homography ``H = K_s (R + t n^T / d) K_r^-1`` and compared with the reference by zero-mean normalised
cross-correlation (NCC) over a square window. The score of a plane is the mean of the best ``best_k``
source NCCs (COLMAP's and Gallup et al.'s occlusion-robust aggregation): a source that sees something
else there (occluded, or a survey image from before the site changed) simply drops out instead of
voting. The winning plane is refined to sub-plane precision by a parabola through its neighbours.

A pixel keeps a depth only when it is

- textured (the reference window's grey-level std above ``min_texture``),
- photo-consistent in at least ``min_sources`` sources (NCC at the winning depth >= ``min_ncc``), and
- geometrically consistent between them: each supporting source's own best plane lies within
  ``consistency_planes`` planes of the winner (so two sources agree on the depth, not just on a score);
  where survey images see the pixel and none of them supports the winner (the site changed there: they
  cannot be the second vote for what was built since), one live source supporting it at NCC >=
  ``changed_min_ncc`` is enough,
- supported by a live view wherever one sees the pixel: survey images show the site as it was, so
  where a live view disagrees with them the site has changed and they are not evidence,
- part of a surface: connected regions of consistent depth smaller than ``speckle_px`` pixels
  (islands of wrong matches on repetitive texture) are dropped,
- and not the background fattened at an occluding edge: within ``edge_band_px`` of a farther depth or of a
  region without one, a pixel coloured like the far side is dropped (``edge_rule``, :class:`SweepParams`).

Everything else is NaN. Units: metres (depth is the z-depth in the reference camera), pixels in
OpenCV's convention (the centre of the top-left pixel is (0, 0)), as the bundle's ``SurveyCamera.K``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["EDGE_RULES", "View", "SweepParams", "DepthMap", "plane_sweep", "to_grey"]

#: What :class:`SweepParams`' ``edge_rule`` may say of the pixels in the edge band.
EDGE_RULES = ("colour", "drop")


@dataclass(frozen=True)
class View:
    """An image with its calibration and pose.

    ``image``: (H, W) grey, float32 in [0, 1] (see :func:`to_grey`) or uint8; ``K``: 3x3 pinhole at this image's
    size, (0, 0) at the top-left pixel's centre (undistort first); ``R``, ``t``: camera from site frame (``x_cam = R @ x + t``, metres);
    ``live``: a frame from a camera now (True) or a survey image from the past (False); ``name``.
    """

    image: np.ndarray
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    live: bool = True
    name: str = ""

    @property
    def centre(self) -> np.ndarray:
        """Camera centre in the site frame (m)."""
        return -self.R.T @ self.t

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return int(self.image.shape[1]), int(self.image.shape[0])


@dataclass(frozen=True)
class SweepParams:
    """Plane-sweep settings (see the module docstring)."""

    n_planes: int = 64
    window: int = 7
    best_k: int = 2
    min_sources: int = 2
    min_ncc: float = 0.6
    min_texture: float = 0.01
    consistency_planes: float = 1.5
    #: Uniqueness: the best plane's score must beat every plane more than ``unique_planes`` away by
    #: ``min_margin`` (repetitive texture gives several good planes: then none is kept). Off (0) by
    #: default: on the synthetic site the speckle filter removes the same gross errors at a third of the
    #: completeness cost (docs/densify.md), and the test needs a byte per plane and pixel.
    unique_planes: int = 3
    min_margin: float = 0.0
    #: Speckles: connected regions of kept depths (neighbours within ``speckle_planes`` planes) smaller
    #: than ``speckle_px`` pixels are dropped; real surfaces are large, wrong matches come in islands.
    speckle_px: int = 400
    speckle_planes: float = 1.0
    #: Planes of the second family (horizontal in the site frame; 0 = fronto-parallel planes only).
    horizontal_planes: int = 48
    #: Changed since the survey: where survey images see the pixel and none agrees with the winning depth,
    #: one live source agreeing at NCC >= ``changed_min_ncc`` is enough (the survey cannot be the second
    #: vote for what was built after it; docs/densify.md "New geometry"). 0 = off: ``min_sources`` everywhere.
    changed_min_ncc: float = 0.7
    #: Edge fattening: near an occluding edge a window straddles both surfaces and the stronger texture
    #: wins it, so the background within about half a window of a silhouette gets the foreground's depth:
    #: points in the air beside the object (Kang, Szeliski & Chai, CVPR 2001, "Handling occlusions in
    #: dense multi-view stereo"). A kept depth within ``edge_band_px`` pixels (a square) of a depth farther
    #: by more than ``edge_jump_planes`` fronto-parallel plane steps of inverse depth, or of a region without
    #: a depth (the far side of a silhouette is often sky, shadow or background only one view sees), is in
    #: the band; 0: no band. ``edge_rule`` says what goes: ``"colour"`` (the default) the band's pixels whose
    #: colour belongs to the far side, nearer the mean colour of the farther pixels around than that of
    #: their own surface's, within ``edge_band_px`` + half a window (a fattened pixel is the background's, a
    #: rim pixel its object's: the colour cue of adaptive support weights, Yoon & Kweon, TPAMI 2006);
    #: ``"drop"`` every pixel of it, the outermost pixels of every surface with the fattening (at 2 px the
    #: weights-free path's added recall fell from 0.831 to 0.568 on small seed 1; docs/densify.md "Edges").
    edge_band_px: int = 3
    edge_jump_planes: float = 2.0
    edge_rule: str = "colour"


@dataclass(frozen=True)
class DepthMap:
    """``depth`` (H, W) float32 metres, NaN where no depth was kept; ``score`` the aggregated NCC there;
    ``support`` the number of sources that agree; ``planes`` the inverse-depth samples used; ``edge`` (H, W)
    bool: the kept depths in the edge band (``edge_band_px`` of a farther depth: the rim pixels the edge rule
    kept, and what fattening it could not tell from them), all False with no band."""

    depth: np.ndarray
    score: np.ndarray
    support: np.ndarray
    planes: np.ndarray
    edge: np.ndarray | None = None

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.depth)


def to_grey(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB or (H, W) uint8 -> (H, W) float32 grey in [0, 1]."""
    if rgb.ndim == 3:
        rgb = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
    return rgb.astype(np.float32) / 255.0


def _as_float(img: np.ndarray) -> np.ndarray:
    """A view's image as float32 in [0, 1] (views may keep uint8 grey to save memory)."""
    if img.dtype == np.uint8:
        return img.astype(np.float32) * np.float32(1.0 / 255.0)
    return img.astype(np.float32, copy=False)


def _box(img: np.ndarray, w: int) -> np.ndarray:
    return cv2.boxFilter(img, cv2.CV_32F, (w, w), normalize=True, borderType=cv2.BORDER_REFLECT)


#: Sub-pixel bits of the polygon that :func:`_inside` fills (OpenCV's ``shift``).
_SHIFT = 8


def _inside(H: np.ndarray, src_mask: np.ndarray, size: tuple[int, int], half: int,
            out: np.ndarray) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """Which reference pixels ``x`` land, by ``H`` (reference -> source pixels), on a source pixel whose
    window lies inside the source image (``src_mask``: 1 there, 0 in the half-window border).

    The set is the preimage of the source's inner rectangle: where the whole reference image maps in
    front of the source (every corner's homogeneous ``w`` > 0), that is the convex quadrilateral through
    the rectangle's corners mapped back by ``H^-1``, filled in ~1/25 of the time a nearest-neighbour
    warp of the mask takes (the profile in docs/densify.md); otherwise (the plane's horizon crosses the
    image) the mask is warped. ``out``: an (h, w) uint8 buffer it may fill and return. Also returns the
    box ``(x0, y0, x1, y1)`` (exclusive ends) outside which the mask is 0: the quadrilateral's bounds, or
    the whole image where the mask was warped."""
    w, h = size
    sh, sw = src_mask.shape
    # Nearest-neighbour sampling takes source pixel round(u): inside for u in [half - 0.5, sw - half - 0.5).
    lo_u, hi_u, lo_v, hi_v = half - 0.5, sw - half - 0.5, half - 0.5, sh - half - 0.5
    # Plain floats, not numpy: this runs for every plane and source, and 3x3 numpy calls cost more than
    # the fill (docs/densify.md "Where the time goes").
    (a, b, c), (d, e, f), (g, k, m) = H.tolist()
    if hi_u > lo_u and hi_v > lo_v and min(m, g * (w - 1) + m, g * (w - 1) + k * (h - 1) + m, k * (h - 1) + m) > 0:
        # H^-1 up to a positive factor: the adjugate, signed by the determinant.
        i00, i01, i02 = e * m - f * k, c * k - b * m, b * f - c * e
        i10, i11, i12 = f * g - d * m, a * m - c * g, c * d - a * f
        i20, i21, i22 = d * k - e * g, b * g - a * k, a * e - b * d
        det = a * i00 + b * i10 + c * i20
        sign = 1.0 if det > 0 else -1.0
        quad = []
        for u, v in ((lo_u, lo_v), (hi_u, lo_v), (hi_u, hi_v), (lo_u, hi_v)):
            z = sign * (i20 * u + i21 * v + i22)
            if det == 0 or not z > 0:
                break
            x, y = sign * (i00 * u + i01 * v + i02) / z, sign * (i10 * u + i11 * v + i12) / z
            if not (abs(x) < 1e6 and abs(y) < 1e6):  # False for NaN too
                break
            # Pixel centres are integer coordinates; fillConvexPoly's sub-pixel vertices with ``shift``.
            quad.append((round(x * (1 << _SHIFT)), round(y * (1 << _SHIFT))))
        else:
            out.fill(0)
            cv2.fillConvexPoly(out, np.array(quad, np.int32), 1, lineType=cv2.LINE_8, shift=_SHIFT)
            xs, ys = [q[0] >> _SHIFT for q in quad], [q[1] >> _SHIFT for q in quad]
            box = (max(0, min(xs)), max(0, min(ys)), min(w, max(xs) + 2), min(h, max(ys) + 2))
            return out, box if box[0] < box[2] and box[1] < box[3] else (0, 0, 0, 0)
    return cv2.warpPerspective(src_mask, H, (w, h), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0), (0, 0, w, h)


def plane_sweep(ref: View, sources: Sequence[View], depth_min: float, depth_max: float,
                params: SweepParams = SweepParams(), *, heights: tuple[float, float] | None = None,
                colour: np.ndarray | None = None) -> DepthMap:
    """Depth map of ``ref`` from ``sources`` between ``depth_min`` and ``depth_max`` metres; ``colour``: the
    reference's RGB image at its size (uint8, or float in [0, 1]) for the colour edge rule, else its grey.

    Two families of planes (Gallup et al., CVPR 2007, "multiple sweeping directions"): planes parallel
    to the reference image, and, when ``heights`` (site z range, metres) is given, horizontal planes
    ``z = h`` of the site frame, which fit the ground and slabs seen at a grazing angle exactly over
    the whole window where a fronto-parallel plane cannot. Each pixel keeps the family that scores best.
    """
    if params.edge_rule not in EDGE_RULES:
        raise ValueError(f"edge_rule must be one of {', '.join(EDGE_RULES)}, got {params.edge_rule!r}")
    if not 0 < depth_min < depth_max or not np.isfinite(depth_max):
        raise ValueError(f"depth range must satisfy 0 < min < max < inf, got [{depth_min}, {depth_max}]")
    h, w = ref.image.shape
    if colour is not None and colour.shape[:2] != (h, w):
        raise ValueError(f"colour image is {colour.shape[1]}x{colour.shape[0]} px, the view {w}x{h}")
    n = params.n_planes
    inv = np.linspace(1.0 / depth_min, 1.0 / depth_max, n)  # near to far
    nan = np.full((h, w), np.nan, np.float32)
    if len(sources) < params.min_sources:
        return DepthMap(nan, nan.copy(), np.zeros((h, w), np.int8), inv, np.zeros((h, w), bool))
    n_front = np.array([0.0, 0.0, 1.0])
    k_inv = np.linalg.inv(np.asarray(ref.K, np.float64))
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.stack([u, v, np.ones_like(u)], -1) @ k_inv.T  # z = 1: a plane's z-depth is d / (n . ray)
    families = [(n_front, 1.0 / inv, lambda d: d * np.ones((h, w)))]
    if heights is not None and params.horizontal_planes > 0:
        n_up = ref.R @ np.array([0.0, 0.0, 1.0])  # the site's up in the camera frame
        cz = float(ref.centre[2])
        zs = np.linspace(heights[0], heights[1], params.horizontal_planes)
        dots = rays @ n_up
        families.append((n_up, zs - cz, lambda d: d / dots))
    best_depth, best_score, best_support = nan.copy(), nan.copy(), np.zeros((h, w), np.int8)
    edge = np.zeros((h, w), bool)
    for normal, offsets, depth_of in families:
        depth, score, support = _sweep(ref, sources, normal, offsets, depth_of, depth_min, depth_max, params)
        better = np.isfinite(depth) & ~(score <= best_score)  # NaN best_score counts as worse
        best_depth[better], best_score[better], best_support[better] = depth[better], score[better], support[better]
    if params.edge_band_px > 0:
        jump = params.edge_jump_planes * (inv[0] - inv[-1]) / max(n - 1, 1)
        inv_depth = _inverse(best_depth, params.speckle_px)  # the band and the colour rule share it
        edge = _edge_band(inv_depth, params.edge_band_px, jump)
        drop = edge
        if params.edge_rule == "colour" and edge.any():
            drop = _far_coloured(inv_depth, edge, ref.image if colour is None else colour,
                                 params.edge_band_px + params.window // 2, jump)
        best_depth[drop], best_score[drop], best_support[drop] = np.nan, np.nan, 0
        edge = edge & ~drop
    return DepthMap(best_depth, best_score, best_support, inv, edge)


def _inverse(depth: np.ndarray, hole_px: int) -> np.ndarray:
    """``1 / depth`` where kept; 0 (infinitely far) in regions without a depth of at least ``hole_px``
    pixels, inf (no vote) in smaller ones."""
    kept = np.isfinite(depth)
    inv = np.zeros(depth.shape, np.float32)
    np.divide(1.0, depth, out=inv, where=kept)
    if hole_px > 1:
        n, labels, stats, _ = cv2.connectedComponentsWithStats((~kept).view(np.uint8), connectivity=8)
        small = stats[:, cv2.CC_STAT_AREA] < hole_px
        small[0] = False  # label 0: the kept pixels
        inv[small[labels]] = np.inf
    return inv


def _far_coloured(inv: np.ndarray, band: np.ndarray, image: np.ndarray, radius: int, jump: float) -> np.ndarray:
    """The pixels of ``band`` whose colour is the far side's (``sweep_kernel.far_side``; ``inv``: the depth map
    as :func:`_inverse` gives it), in CIELab for an RGB ``image`` (uint8 or float in [0, 1]), grey otherwise."""
    from edgeagent.densify.sweep_kernel import far_side

    img = _as_float(image)
    if img.ndim == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2Lab)  # L 0..100, a and b about -128..127
    else:
        img = img[..., None] * np.float32(100.0)  # grey on L's scale
    return far_side(inv, band, img, radius, jump)


def near_edge(depth: np.ndarray, band: int, jump: float, hole_px: int = 0) -> np.ndarray:
    """Which kept pixels of ``depth`` (m, NaN: none) lie within ``band`` pixels (a square) of a pixel
    farther by more than ``jump`` in inverse depth (1/m), or of a region without a depth of at least
    ``hole_px`` pixels (counted as infinitely far: sky, a shadow, background only one view sees): the
    near side of an occluding edge, where a matching window straddles it. A smaller region without a
    depth is a hole in a surface, not its far side, and casts no vote."""
    return _edge_band(_inverse(depth, hole_px), band, jump)


def _edge_band(inv: np.ndarray, band: int, jump: float) -> np.ndarray:
    """:func:`near_edge` on the depth map as :func:`_inverse` gives it (a kept depth: 0 < inv < inf)."""
    far = cv2.erode(inv, np.ones((2 * band + 1, 2 * band + 1), np.uint8), borderType=cv2.BORDER_REPLICATE)
    with np.errstate(invalid="ignore"):  # inf - inf where a hole meets a hole
        return (inv > 0) & (inv < np.inf) & (inv - far > jump)


def _sweep(ref: View, sources: Sequence[View], normal: np.ndarray, offsets: np.ndarray, depth_of,
           depth_min: float, depth_max: float, params: SweepParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One family of planes ``normal . X = offsets[i]`` (reference camera frame, metres), swept in
    order; ``depth_of(offset)`` gives every pixel's z-depth on a plane (per pixel for a tilted one).
    Returns the kept depth (NaN elsewhere), its score and its support."""
    from edgeagent.densify.sweep_kernel import (  # numba: imported when first swept
        levels,
        plane_step,
        quantise,
    )

    h, w = ref.image.shape
    n = len(offsets)
    n_vec = np.asarray(normal, np.float64)
    win = params.window
    n_levels = levels(win)
    r_q = quantise(_as_float(ref.image), n_levels)  # the kernel's integer window sums (exact for 8-bit images)
    r_img = r_q.astype(np.float32) * np.float32(1.0 / n_levels)
    r_mean = _box(r_img, win)
    r_var = np.maximum(_box(r_img * r_img, win) - r_mean * r_mean, 0.0)
    textured = np.sqrt(r_var) >= params.min_texture
    r_std = np.sqrt(r_var) + 1e-6

    k_ref_inv = np.linalg.inv(np.asarray(ref.K, np.float64))
    rel = []
    for s in sources:
        r_rel = s.R @ ref.R.T
        t_rel = s.t - r_rel @ ref.t
        rel.append((np.asarray(s.K, np.float64), r_rel, t_rel, _as_float(s.image)))

    # Where a source window is inside the source image: its mask with a border of half a window removed
    # (box filters are running sums, so out-of-image pixels are masked, never NaN).
    half = win // 2
    inside_src = []
    for src in sources:
        m = np.zeros(src.image.shape, np.uint8)
        m[half:m.shape[0] - half, half:m.shape[1] - half] = 1
        inside_src.append(m)
    n_src = len(sources)
    k = min(params.best_k, n_src)
    # Each plane's step (window sums, NCC, best-k score, each source's own best and the winner with its
    # neighbours' scores) is one compiled pass: edgeagent.densify.sweep_kernel.
    # Finite starts below any score (NCC is -1 where a source window leaves its image): the kernel blends.
    best = np.full((h, w), -3.0, np.float32)
    best_idx = np.full((h, w), -1.0, np.float32)  # plane indices as float32, compared with the plane's
    state = {
        "best": best, "best_idx": best_idx,
        "best_prev": np.full((h, w), np.nan, np.float32),  # aggregated score one plane nearer than the best
        "best_next": np.full((h, w), np.nan, np.float32),  # one plane farther
        "best_src": np.full((n_src, h, w), -1.0, np.float32),  # each source's NCC at the best plane
        "own_val": np.full((n_src, h, w), -2.0, np.float32),  # each source's own best NCC ...
        "own_idx": np.full((n_src, h, w), -1.0, np.float32),  # ... and its plane
    }
    prev_score = np.full((h, w), np.nan, np.float32)
    score = np.empty((h, w), np.float32)
    # Zeros, not garbage: a plane warps each source only over the box its inside mask can reach (plus half a
    # window), and what lies outside is never used but is summed (the kernel's running sums pass over it).
    warped = np.zeros((n_src, h, w), np.float32)
    inside = np.empty((n_src, h, w), np.uint8)
    # Every plane's aggregated score, quantised to a byte (NCC in [-1, 1] -> 0..254), for the uniqueness
    # test after the sweep: n_planes x H x W bytes (50 MB at 960x540 and 96 planes).
    volume = np.empty((n, h, w), np.uint8) if params.min_margin > 0 else None
    flags_lin = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP

    for i, d in enumerate(offsets):
        for j, (k_s, r_rel, t_rel, s_img) in enumerate(rel):
            H = k_s @ (r_rel + np.outer(t_rel, n_vec) / d) @ k_ref_inv
            out = inside[j]
            mask, (x0, y0, x1, y1) = _inside(H, inside_src[j], (w, h), half, out)
            if mask is not out:
                out[...] = mask
            # Only the pixels a window of an inside pixel can reach are warped (a fifth fewer on these sites).
            x0, y0, x1, y1 = max(0, x0 - half), max(0, y0 - half), min(w, x1 + half), min(h, y1 + half)
            if x1 > x0 and y1 > y0:
                shift = np.array([[1.0, 0.0, x0], [0.0, 1.0, y0], [0.0, 0.0, 1.0]])
                cv2.warpPerspective(s_img, H @ shift, (x1 - x0, y1 - y0), dst=warped[j, y0:y1, x0:x1], flags=flags_lin,
                                    borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        plane_step(i, k, half, warped, inside, r_q, r_mean, r_std, state, prev_score, score)
        prev_score, score = score, prev_score
        if volume is not None:
            volume[i] = (np.clip(prev_score, -1.0, 1.0) + 1.0) * 127.0
    best_prev, best_next, best_src, own_idx = state["best_prev"], state["best_next"], state["best_src"], state["own_idx"]

    # Sub-plane refinement: a parabola through (prev, best, next) in plane-index space.
    denom = best_prev - 2.0 * best + best_next
    with np.errstate(invalid="ignore", divide="ignore"):
        offset = np.where(np.isfinite(denom) & (denom < 0), 0.5 * (best_prev - best_next) / denom, 0.0)
    offset = np.clip(np.nan_to_num(offset), -0.5, 0.5)
    index = best_idx + offset
    # Interpolate in the family's own parameter: inverse depth for fronto-parallel planes (uniform
    # there), the plane offset for tilted ones.
    if n_vec[2] == 1.0 and n_vec[0] == 0.0 and n_vec[1] == 0.0:
        inv_o = 1.0 / offsets
        step = inv_o[1] - inv_o[0] if n > 1 else 0.0
        depth_px = 1.0 / np.maximum(inv_o[0] + index * step, 1e-12)
    else:
        step = offsets[1] - offsets[0] if n > 1 else 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            depth_px = depth_of(offsets[0] + index * step)

    supporters = (best_src >= params.min_ncc) & (np.abs(own_idx - best_idx[None]) <= params.consistency_planes)
    support = supporters.sum(axis=0).astype(np.int8)
    enough = support >= params.min_sources
    live = np.array([s.live for s in sources], bool)
    if params.changed_min_ncc > 0 and live.any() and (~live).any():
        survey_disagrees = (best_src[~live] > -1.0).any(axis=0) & ~supporters[~live].any(axis=0)
        one_live = (supporters[live] & (best_src[live] >= params.changed_min_ncc)).any(axis=0)
        enough |= survey_disagrees & one_live
    keep = textured & enough & (best_idx > 0) & (best_idx < n - 1)
    with np.errstate(invalid="ignore"):
        keep &= (depth_px >= depth_min) & (depth_px <= depth_max)
    if volume is not None:  # uniqueness: the best score against the best of the planes far from it
        rival = np.zeros((h, w), np.uint8)
        for i in range(n):
            far = (np.abs(best_idx - i) > params.unique_planes).view(np.uint8)
            np.maximum(rival, cv2.bitwise_and(volume[i], volume[i], mask=far), out=rival)
        keep &= (np.clip(best, -1.0, 1.0) + 1.0) * 127.0 - rival >= params.min_margin * 127.0
    # Live views win: where a view of the site as it is now covers the pixel, a depth that no live view
    # supports rests on survey images alone, which may show what has since gone.
    if live.any():
        live_covers = (best_src[live] > -1.0).any(axis=0)
        live_supports = supporters[live].any(axis=0)
        keep &= ~live_covers | live_supports
    if params.speckle_px > 0:
        disp = np.where(keep, np.rint(index * 16.0), 0).astype(np.int16)  # plane index in 1/16 units
        cv2.filterSpeckles(disp, 0, params.speckle_px, int(round(16 * params.speckle_planes)))
        keep &= disp != 0
    depth = np.where(keep, depth_px, np.nan).astype(np.float32)
    score = np.where(keep, best, np.nan).astype(np.float32)
    return depth, score, np.where(keep, support, 0).astype(np.int8)
