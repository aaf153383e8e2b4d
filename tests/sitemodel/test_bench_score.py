"""The scoring of ``edgeagent bench changes`` on hand-computed voxel sets (the bench itself needs the small preset)."""

from __future__ import annotations

import math

import numpy as np

from edgeagent.bench.changes import grow_keys, score
from edgeagent.sitemodel import Grid

G = Grid.from_aoi((0.0, 0.0, 10.0, 10.0), -0.5, 9.5, 1.0)  # 10 x 10 x 10 voxels of 1 m


def k(*ijk):
    return G.flat(np.array(ijk))


def test_grow_keys_is_the_26_neighbourhood_clipped_to_the_grid():
    assert len(grow_keys(G, k([5, 5, 5]), 1)) == 27
    assert len(grow_keys(G, k([0, 0, 0]), 1)) == 8


def test_score_within_one_voxel_and_strict():
    truth = k([5, 5, 5], [5, 5, 6])
    found = k([5, 5, 5], [6, 6, 6], [9, 9, 0])  # one exact, one a voxel off (diagonal), one far
    s = score(G, found, truth)
    assert math.isclose(s["precision"], 2 / 3) and math.isclose(s["precision_strict"], 1 / 3)
    assert s["recall"] == 1.0 and s["recall_strict"] == 0.5
    assert math.isnan(score(G, found[:0], truth)["precision"]) and score(G, found[:0], truth)["recall"] == 0.0
