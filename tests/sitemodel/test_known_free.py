"""Known free, not seen: ``changes`` against a time adds only voxels a camera's ray had crossed by then.

A block that stood under a canopy all along, first seen by a low side camera after the baseline, is newly
*seen* (nothing crossed its voxels: the canopy hid them from the top camera, although its columns held hits);
the same block in the open, where the top camera saw the ground through that air, is newly *built*.
"""

from __future__ import annotations

import json

import numpy as np

from edgeagent.sitemodel.changes import ChangeParams, extract_changes
from edgeagent.sitemodel.model import SiteModel, SiteModelParams

AOI = (-10.0, -10.0, 10.0, 10.0)
TOP = np.array([0.0, 0.0, 30.0])
SIDE = np.array([-15.0, 0.0, 1.2])
DAY = 86_400.0


def _grid(x0, x1, y0, y1, z, step=0.05):
    x, y = np.meshgrid(np.arange(x0, x1, step), np.arange(y0, y1, step))
    return np.column_stack([x.ravel(), y.ravel(), np.full(x.size, z)])


def _face(x, y0, y1, z0, z1, step=0.05):
    y, z = np.meshgrid(np.arange(y0, y1, step), np.arange(z0, z1, step))
    return np.column_stack([np.full(y.size, x), y.ravel(), z.ravel()])


def _top_view() -> np.ndarray:
    """The top camera's cloud: ground, except under the canopy (x 3..8, y -2.5..2.5), and the canopy at 3 m."""
    ground = _grid(-10, 10, -10, 10, 0.0)
    under = (ground[:, 0] >= 3) & (ground[:, 0] < 8) & (np.abs(ground[:, 1]) < 2.5)
    return np.vstack([ground[~under], _grid(3, 8, -2.5, 2.5, 3.0)])


def _model() -> SiteModel:
    model = SiteModel.create(AOI, SiteModelParams(z_max=8.0))
    for i in range(3):
        model.fuse(_top_view(), TOP, 3600.0 * i, "top")
    hidden = _face(4.5, -0.5, 0.5, 0.75, 1.75)  # the block under the canopy's face towards the side camera
    open_ = _face(-4.5, 1.5, 2.5, 0.75, 1.75)  # a new block in the open
    for i in range(3):
        model.fuse(np.vstack([hidden, open_]), SIDE, DAY + 3600.0 * i, "side")
    return model


def test_a_ray_marks_the_air_it_crosses_known_free_from_its_time_on():
    model = SiteModel.create(AOI, SiteModelParams(z_max=8.0))
    model.fuse(_top_view(), TOP, 100.0, "top")
    g = model.grid
    air, below, ground, under = g.flat(g.ijk(np.array([[1.0, 1.0, 1.5], [1.0, 1.0, -0.75], [1.0, 1.0, 0.0],
                                                        [5.0, 0.0, 1.5]]))[0])
    assert model.known_free_at(np.array([air]), 100.0).tolist() == [True]  # crossed at 100 s
    assert model.known_free_at(np.array([air]), 99.0).tolist() == [False]  # not before
    assert model.known_free_at(np.array([below, ground, under]), 1e9).tolist() == [False, False, False]
    assert model.first_crossed(np.array([air]))[0] == 100.0


def test_a_block_seen_first_under_a_canopy_is_not_added_and_one_in_the_open_is():
    ch = extract_changes(_model(), since=DAY - 1.0, params=ChangeParams(min_persist_s=0.0))
    added = ch.added_xyz
    assert len(added) >= 4
    assert np.all(added[:, 0] < 0), added[added[:, 0] >= 0]  # only the open block's side (x = -4.5)
    assert np.all(np.abs(added[:, 0] + 4.5) <= 0.5) and np.all(added[:, 2] > 0.5)


def test_first_crossed_times_survive_a_save_and_a_model_saved_without_them_falls_back(tmp_path):
    import io

    model = _model()
    meta, data = model.to_bytes()
    back = SiteModel.from_bytes(meta, data)
    keys = np.arange(model.grid.n_voxels)
    assert np.array_equal(back.first_crossed(keys), model.first_crossed(keys))
    assert back.carve_since == -np.inf

    # The same model as an older edgeagent saved it: rows only. Its history starts at its last update.
    with np.load(io.BytesIO(data)) as z:
        rows = {k: z[k] for k in z.files if not k.startswith("crossed_")}
    buf = io.BytesIO()
    np.savez_compressed(buf, **rows)
    old = json.loads(meta)
    old.pop("carve_since")
    legacy = SiteModel.from_bytes(json.dumps(old), buf.getvalue())
    assert legacy.carve_since == model.updated
    assert legacy.known_free_at(keys[:3], DAY - 1.0) is None
    # ... so changes since then use the column rule: the hidden block's face counts as added too.
    ch = extract_changes(legacy, since=DAY - 1.0, params=ChangeParams(min_persist_s=0.0))
    assert (ch.added_xyz[:, 0] > 0).any() and (ch.added_xyz[:, 0] < 0).any()
