"""Reciprocal nearest-neighbour matching on small hand-built pointmaps."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.errors import BadInputError
from edgeagent.pointmap.base import ImageMapping, PairPointmaps
from edgeagent.pointmap.matching import matches_to_original, mutual_nn_descriptor_matches, mutual_nn_matches


def _grid(h: int, w: int) -> np.ndarray:
    v, u = np.mgrid[0:h, 0:w]
    return np.stack([u, v, np.full_like(u, 5)], axis=-1).astype(np.float32)


def _pair(p1, p2, c1=None, c2=None, **kw) -> PairPointmaps:
    h, w = p1.shape[:2]
    c1 = np.full((h, w), 3.0, np.float32) if c1 is None else c1
    c2 = np.full(p2.shape[:2], 3.0, np.float32) if c2 is None else c2
    m = ImageMapping(orig_w=2 * w, orig_h=2 * h, net_w=w, net_h=h, scale=0.5)
    return PairPointmaps(p1, p2, c1, c2, m, m, "test", **kw)


def test_shifted_grid_matches_the_shifted_pixels():
    # View 2's pixel (u, v) sees view 1's point (u + 2, v): every overlapping pixel matches its shift.
    p1 = _grid(6, 8)
    p2 = np.zeros_like(p1)
    p2[:, :6] = p1[:, 2:]
    p2[:, 6:] = p1[:, 2:4] + np.array([0, 0, 100], np.float32)  # far away: no reciprocal partner
    uv1, uv2 = mutual_nn_matches(_pair(p1, p2), conf_threshold=1.0, max_points=None)
    assert uv1.shape == uv2.shape == (6 * 6, 2)
    np.testing.assert_array_equal(uv1[:, 0], uv2[:, 0] + 2)
    np.testing.assert_array_equal(uv1[:, 1], uv2[:, 1])


def test_non_reciprocal_pairs_are_dropped():
    # Two view-1 points near one view-2 point: only the nearer one is reciprocal.
    p1 = np.array([[[0, 0, 1], [0.3, 0, 1], [10, 0, 1]]], np.float32)
    p2 = np.array([[[0.1, 0, 1], [50, 0, 1]]], np.float32)
    uv1, uv2 = mutual_nn_matches(_pair(p1, p2), conf_threshold=1.0, max_points=None)
    np.testing.assert_array_equal(uv1, [[0, 0]])
    np.testing.assert_array_equal(uv2, [[0, 0]])


def test_low_confidence_and_non_finite_points_are_ignored():
    p1 = _grid(4, 4)
    p2 = p1.copy()
    c1 = np.full((4, 4), 3.0, np.float32)
    c1[0, :] = 1.0  # row 0 of view 1 below threshold
    p2[3, 3] = np.nan
    uv1, uv2 = mutual_nn_matches(_pair(p1, p2, c1=c1), conf_threshold=1.5, max_points=None)
    assert len(uv1) == 16 - 4 - 1
    assert not np.any(uv1[:, 1] == 0)
    assert not np.any((uv2[:, 0] == 3) & (uv2[:, 1] == 3))
    np.testing.assert_array_equal(uv1, uv2)


def test_nothing_confident_gives_no_matches():
    p1 = _grid(4, 4)
    uv1, uv2 = mutual_nn_matches(_pair(p1, p1.copy()), conf_threshold=10.0)
    assert uv1.shape == uv2.shape == (0, 2)


def test_subsampling_caps_the_count_and_is_seeded():
    p1 = _grid(40, 50)
    pm = _pair(p1, p1.copy())
    a1, a2 = mutual_nn_matches(pm, 1.0, max_points=300, seed=3)
    b1, _ = mutual_nn_matches(pm, 1.0, max_points=300, seed=3)
    assert 0 < len(a1) <= 300
    np.testing.assert_array_equal(a1, b1)
    # Each side keeps its own random subset, so matches are near neighbours on the grid, not identical.
    assert np.abs(a1 - a2).max() <= 4 and np.mean(np.all(a1 == a2, axis=1)) > 0.05


def test_matches_map_back_to_original_pixels():
    p1 = _grid(4, 4)
    pm = _pair(p1, p1.copy())
    uv1, uv2 = mutual_nn_matches(pm, 1.0, max_points=None)
    xy1, _ = matches_to_original(pm, uv1, uv2)
    np.testing.assert_allclose(xy1, (uv1 + 0.5) * 2 - 0.5)


def test_shape_mismatch_is_reported():
    p1 = _grid(4, 4)
    with pytest.raises(BadInputError, match="conf_frame"):
        mutual_nn_matches(_pair(p1, p1.copy(), c1=np.ones((3, 4), np.float32)), 1.0)


def test_descriptor_matching_finds_the_permutation():
    rng = np.random.default_rng(0)
    d = rng.normal(size=(3, 4, 16)).astype(np.float32)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    d2 = d[:, ::-1].copy()  # view 2 is view 1 mirrored left-right
    p = _grid(3, 4)
    uv1, uv2 = mutual_nn_descriptor_matches(_pair(p, p.copy(), desc_frame=d, desc_survey=d2), max_points=None)
    assert len(uv1) == 12
    np.testing.assert_array_equal(uv1[:, 0], 3 - uv2[:, 0])


def test_descriptor_matching_needs_descriptors():
    p = _grid(3, 4)
    with pytest.raises(BadInputError, match="desc_1"):
        mutual_nn_descriptor_matches(_pair(p, p.copy()))
