"""Pure metrics behind `edgeagent bench retrieval`: recall@k, frustum overlap, depth back-projection."""

from __future__ import annotations

import numpy as np

from edgeagent.bench.retrieval import backproject_depth, overlap_fractions, recall_at_k
from edgeagent.sim.render import Intrinsics


def test_recall_at_k_hand_computed():
    ranked = np.array([[2, 0, 1], [1, 2, 0], [0, 1, 2]])
    pos = [{0}, {0}, set()]
    assert recall_at_k(ranked, pos, 1) == 0.0
    assert recall_at_k(ranked, pos, 2) == 0.5
    assert recall_at_k(ranked, pos, 3) == 1.0


def _look_down(centre):
    # Camera looking straight down (-z world), x right = +x world, y down = -y world.
    R = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    return np.hstack([R, (-R @ np.asarray(centre, float))[:, None]])


def test_backproject_then_overlap():
    K = Intrinsics(100, 100, 100.0, 100.0, 50.0, 50.0)
    cfw = _look_down([0, 0, 10])
    depth = np.full((100, 100), 10.0, np.float32)
    depth[:10] = np.inf  # no hit
    pts = backproject_depth(depth, K, cfw, stride=2)
    assert np.allclose(pts[:, 2], 0.0, atol=1e-9)
    assert pts[:, 0].min() >= -5.0 and pts[:, 0].max() <= 5.0
    same = (K, cfw)
    half = (K, _look_down([5, 0, 10]))  # shifted by half the footprint
    away = (K, _look_down([50, 0, 10]))
    ov = overlap_fractions(pts, [same, half, away])
    assert ov[0] == 1.0 and 0.4 < ov[1] < 0.6 and ov[2] == 0.0
    # An occluder 1 m in front of the "same" camera hides everything.
    occl = np.full((100, 100), 1.0, np.float32)
    assert overlap_fractions(pts, [same], [occl])[0] == 0.0
    assert overlap_fractions(pts, [same], [np.full((50, 50), 10.0)])[0] == 1.0
