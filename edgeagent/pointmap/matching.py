"""Pixel matches between the two views of a pointmap pair.

:func:`mutual_nn_matches` is upstream DUSt3R's reciprocal matching (``find_reciprocal_matches``: a
point of view 1 and a point of view 2 match when each is the other's nearest neighbour in 3D), written
here from the definition: both pointmaps are in the frame camera's coordinates, so points that see the
same surface coincide. :func:`mutual_nn_descriptor_matches` is the MASt3R alternative on the local
descriptors (reciprocal best cosine similarity).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from edgeagent.errors import BadInputError
from edgeagent.pointmap.base import PairPointmaps

__all__ = ["confident_pixels", "mutual_nn_matches", "mutual_nn_descriptor_matches", "matches_to_original"]


def confident_pixels(
    conf: np.ndarray, conf_threshold: float, max_points: int | None, rng: np.random.Generator
) -> np.ndarray:
    """Flat indices of the ``(H, W)`` confidence map above ``conf_threshold`` (at most ``max_points``).

    The subsample is uniform over the confident pixels: a Bernoulli mask (cheaper than a permutation of
    ~200k indices) then trimmed to the exact count, so that both views keep their spatial coverage.
    """
    flat = np.asarray(conf).reshape(-1)
    idx = np.flatnonzero(np.isfinite(flat) & (flat > conf_threshold))
    if max_points is not None and idx.size > max_points:
        # Slightly more than needed, then trim, so the count is exact without a full permutation.
        keep = rng.random(idx.size) < min(1.0, 1.05 * max_points / idx.size)
        sub = idx[keep]
        if sub.size > max_points:
            sub = sub[np.sort(rng.choice(sub.size, max_points, replace=False))]
        idx = sub
    return idx


def _reciprocal(nn_12: np.ndarray, nn_21: np.ndarray) -> np.ndarray:
    """Indices i of view 1 whose nearest neighbour j in view 2 has i as its nearest neighbour."""
    return np.flatnonzero(nn_21[nn_12] == np.arange(nn_12.size))


def _reverse_nn(tree1: cKDTree, p2: np.ndarray, nn_12: np.ndarray) -> np.ndarray:
    """View 2 -> view 1 nearest neighbours, computed only where the reciprocity test reads them.

    :func:`_reciprocal` looks at ``nn_21[j]`` only for ``j`` in ``nn_12``, and on a pointmap pair those are
    a quarter to a third of view 2 (many frame points share one survey point): the other rows are left
    at -1 (never read, and never equal to an index). The same matches as a query of every point, at a
    fraction of it.
    """
    nn_21 = np.full(len(p2), -1, dtype=np.intp)
    hit = np.unique(nn_12)
    if hit.size:
        _, nn_21[hit] = tree1.query(np.take(p2, hit, axis=0), k=1, workers=-1)
    return nn_21


def _flat_to_uv(flat: np.ndarray, width: int) -> np.ndarray:
    """Flat pixel indices -> ``(N, 2)`` float64 ``(u, v)`` = (column, row) network pixels."""
    v, u = np.divmod(flat, width)
    return np.stack([u, v], axis=1).astype(np.float64)


def _check_pair(pm: PairPointmaps) -> None:
    for name in ("pts_frame", "pts_survey"):
        a = getattr(pm, name)
        if a.ndim != 3 or a.shape[2] != 3:
            raise BadInputError(f"PairPointmaps.{name}: expected (H, W, 3), got {a.shape}")
    for name, pts in (("conf_frame", pm.pts_frame), ("conf_survey", pm.pts_survey)):
        if getattr(pm, name).shape != pts.shape[:2]:
            raise BadInputError(
                f"PairPointmaps.{name}: shape {getattr(pm, name).shape} != pointmap {pts.shape[:2]}"
            )


def mutual_nn_matches(
    pm: PairPointmaps, conf_threshold: float, max_points: int | None = 30000, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Reciprocal nearest neighbours in 3D between the confident points of the two pointmaps.

    Points with confidence ``> conf_threshold`` (and finite) take part; each side is subsampled to at most
    ``max_points`` (uniformly, ``seed`` fixes it; None keeps all). One KD-tree per side, each queried once
    with the other side's points. Returns ``(uv_frame, uv_survey)``, ``(N, 2)`` float64 *network* pixel
    coordinates (column, row) of the matched pixels; map them to original pixels with
    ``pm.frame_map.to_original`` / ``pm.survey_map.to_original`` (or :func:`matches_to_original`).
    """
    _check_pair(pm)
    rng = np.random.default_rng(seed)
    empty = (np.zeros((0, 2)), np.zeros((0, 2)))
    idx1 = confident_pixels(pm.conf_frame, conf_threshold, max_points, rng)
    idx2 = confident_pixels(pm.conf_survey, conf_threshold, max_points, rng)
    if idx1.size == 0 or idx2.size == 0:
        return empty
    # np.take on flat rows: several times faster than fancy indexing of an (N, 3) array.
    p1 = np.take(pm.pts_frame.reshape(-1, 3), idx1, axis=0).astype(np.float64)
    p2 = np.take(pm.pts_survey.reshape(-1, 3), idx2, axis=0).astype(np.float64)
    ok1 = np.isfinite(p1).all(axis=1)
    ok2 = np.isfinite(p2).all(axis=1)
    if not (ok1.all() and ok2.all()):
        idx1, p1, idx2, p2 = idx1[ok1], p1[ok1], idx2[ok2], p2[ok2]
        if idx1.size == 0 or idx2.size == 0:
            return empty
    # balanced_tree/compact_nodes off: faster build, queries barely slower at this size; leaves of 32
    # points: ~10 % less build + query time than the default 16 on 20 000-point pointmap sides (the
    # nearest neighbours are exact either way).
    tree1 = cKDTree(p1, leafsize=32, balanced_tree=False, compact_nodes=False)
    tree2 = cKDTree(p2, leafsize=32, balanced_tree=False, compact_nodes=False)
    # Queries on every core (the result does not depend on it; the trees are read-only).
    _, nn_12 = tree2.query(p1, k=1, workers=-1)
    nn_21 = _reverse_nn(tree1, p2, nn_12)
    i1 = _reciprocal(nn_12, nn_21)
    i2 = nn_12[i1]
    w1, w2 = pm.pts_frame.shape[1], pm.pts_survey.shape[1]
    return _flat_to_uv(idx1[i1], w1), _flat_to_uv(idx2[i2], w2)


def mutual_nn_descriptor_matches(
    pm: PairPointmaps, conf_threshold: float = 0.0, max_points: int | None = 8000, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Reciprocal best matches of the MASt3R local descriptors (cosine similarity), for MASt3R models.

    Uses ``desc_frame`` / ``desc_survey`` ``(H, W, D)`` and the pointmap confidences (``> conf_threshold``);
    each side is subsampled to at most ``max_points`` (the similarity matrix is ``N1 x N2`` floats).
    Returns network pixel coordinates like :func:`mutual_nn_matches`.
    """
    _check_pair(pm)
    if pm.desc_frame is None or pm.desc_survey is None:
        raise BadInputError(f"{pm.source}: descriptor matching needs desc_1/desc_2 outputs (MASt3R models)")
    rng = np.random.default_rng(seed)
    idx1 = confident_pixels(pm.conf_frame, conf_threshold, max_points, rng)
    idx2 = confident_pixels(pm.conf_survey, conf_threshold, max_points, rng)
    if idx1.size == 0 or idx2.size == 0:
        return np.zeros((0, 2)), np.zeros((0, 2))
    d = pm.desc_frame.shape[2]
    d1 = pm.desc_frame.reshape(-1, d)[idx1].astype(np.float32)
    d2 = pm.desc_survey.reshape(-1, d)[idx2].astype(np.float32)
    sim = d1 @ d2.T
    nn_12 = np.argmax(sim, axis=1)
    nn_21 = np.argmax(sim, axis=0)
    i1 = _reciprocal(nn_12, nn_21)
    i2 = nn_12[i1]
    return _flat_to_uv(idx1[i1], pm.pts_frame.shape[1]), _flat_to_uv(idx2[i2], pm.pts_survey.shape[1])


def matches_to_original(
    pm: PairPointmaps, uv_frame: np.ndarray, uv_survey: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Network-pixel matches -> ``(xy_frame, xy_survey)`` original-image pixels (float64)."""
    return pm.frame_map.to_original(uv_frame), pm.survey_map.to_original(uv_survey)
