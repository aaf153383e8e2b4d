"""The site model on a tiny synthetic site (tests/sitemodel/scene.py): a box added, a box removed, a camera that
looks away, and the pure parts (grid, ray walk, clustering) on hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.errors import SiteModelError
from edgeagent.sitemodel import ChangeParams, Grid, SiteModel, SiteModelParams, extract_changes
from edgeagent.sitemodel.changes import cluster, occupied_at
from edgeagent.sitemodel.grid import free_voxels
from tests.sitemodel.scene import AOI, BOX, CAM_A, CAM_AWAY, CAM_B, see

PARAMS = SiteModelParams(voxel_m=0.25, z_max=6.0)
V = PARAMS.voxel_m


def _fuse(model: SiteModel, boxes, frames: int, t0: float, cams=((CAM_A, "a"), (CAM_B, "b"))) -> float:
    t = t0
    for i in range(frames):
        for cam, name in cams:
            t += 1.0
            model.fuse(see(cam, boxes, noise_m=0.02, seed=int(t)), cam[0], t, name, seed=i)
    return t


def test_grid_centres_z_layers_on_the_ground_and_round_trips_indices():
    g = Grid.from_aoi(AOI, -1.0, 6.0, 0.25)
    assert g.origin == (-10.0, -10.0, -1.125)  # z = 0 is the middle of a layer
    assert g.shape == (80, 80, 29)
    xyz = np.array([[0.1, -9.9, 0.0], [9.99, 9.99, 5.0]])
    q, inside = g.ijk(xyz)
    assert inside.all()
    assert np.allclose(g.centres(g.flat(q)), [[0.125, -9.875, 0.0], [9.875, 9.875, 5.0]])
    with pytest.raises(SiteModelError, match="site.aoi"):
        Grid.from_aoi((), -1.0, 6.0, 0.25)


def test_a_ray_carves_the_voxels_before_its_hit_and_not_the_hit():
    g = Grid.from_aoi((0.0, 0.0, 10.0, 1.0), -0.5, 0.5, 1.0)  # a row of ten 1 m voxels along x, z layer [-0.5, 0.5)
    crossed = free_voxels(g, np.array([-5.0, 0.5, 0.0]), np.array([[7.5, 0.5, 0.0]]), margin_m=1.0)
    assert g.unflat(crossed)[:, 0].tolist() == [0, 1, 2, 3, 4, 5, 6]  # the hit voxel 7 is kept


def test_clustering_is_26_connected():
    ijk = np.array([[0, 0, 0], [1, 1, 1], [5, 5, 5]])
    labels = cluster(ijk)
    assert labels[0] == labels[1] != labels[2]


def test_a_box_added_between_two_stages_is_one_added_region_within_one_voxel_of_its_bounds():
    model = SiteModel.create(AOI, PARAMS)
    t = _fuse(model, [], 3, 0.0)
    between = t + 0.5
    _fuse(model, [BOX], 3, t)
    changes = extract_changes(model, since=between)
    added = [r for r in changes.regions if r.kind == "added"]
    assert len(added) == 1, changes.to_json()
    assert not [r for r in changes.regions if r.kind == "removed"]
    region = added[0]
    lo, hi = BOX
    # The camera sees the top and two sides; the box's lowest layer is also the ground's (in the baseline).
    assert np.all(np.abs(np.array(region.bbox_min) - lo) <= V + 1e-9), region
    assert np.all(np.abs(np.array(region.bbox_max) - hi) <= V + 1e-9), region
    assert set(region.cameras) == {"a", "b"}
    assert 0.5 * 4.5 < region.volume_m3 < 1.5 * 4.5  # the box is 2 x 1.5 x 1.5 m
    # Against the model before anything was fused nothing was built: all of it was first *seen* since.
    assert len(extract_changes(model, since=-1.0).added_xyz) == 0


def test_a_box_removed_is_reported_only_after_it_has_been_seen_through():
    model = SiteModel.create(AOI, PARAMS)
    t = _fuse(model, [BOX], 3, 0.0)
    between = t + 0.5
    # The box is gone, but only a camera looking elsewhere runs: nothing saw through it.
    t = _fuse(model, [], 5, t, cams=((CAM_AWAY, "away"),))
    assert not [r for r in extract_changes(model, since=between).regions if r.kind == "removed"]
    # One frame seeing through it is not enough evidence.
    t = _fuse(model, [], 1, t, cams=((CAM_A, "a"),))
    assert not [r for r in extract_changes(model, since=between).regions if r.kind == "removed"]
    t = _fuse(model, [], 10, t, cams=((CAM_A, "a"),))
    removed = [r for r in extract_changes(model, since=between).regions if r.kind == "removed"]
    assert len(removed) == 1
    lo, hi = BOX
    assert np.all(np.array(removed[0].bbox_min) >= lo - V - 1e-9) and np.all(np.array(removed[0].bbox_max) <= hi + V + 1e-9)
    assert "a" in removed[0].cameras and "away" not in removed[0].cameras


def test_a_camera_that_stops_seeing_a_region_does_not_make_it_removed():
    model = SiteModel.create(AOI, PARAMS)
    t = _fuse(model, [BOX], 3, 0.0)
    between = t + 0.5
    box_rows = occupied_at(model, between)
    _fuse(model, [BOX], 20, t, cams=((CAM_AWAY, "away"),))
    assert not [r for r in extract_changes(model, since=between).regions if r.kind == "removed"]
    assert np.all(model.rows()["logodds"][: len(box_rows)][box_rows] > 0)  # still occupied


def test_survey_baseline_added_and_removed():
    model = SiteModel.create(AOI, PARAMS)
    ground = see(CAM_A, [])  # the "survey": ground plus the box
    survey = np.concatenate([ground, see(CAM_A, [BOX]), see(CAM_B, [BOX])])
    model.seed(survey)
    _fuse(model, [], 10, 0.0)  # the box is gone
    changes = extract_changes(model, survey_xyz=survey, params=ChangeParams())
    kinds = [r.kind for r in changes.regions]
    assert kinds.count("removed") == 1 and "added" not in kinds, changes.to_json()


def test_fuse_rejects_a_camera_centre_that_is_not_finite():
    model = SiteModel.create(AOI, PARAMS)
    with pytest.raises(SiteModelError, match="camera 'a'"):
        model.fuse(np.zeros((3, 3)), np.array([np.nan, 0, 0]), 0.0, "a")


def test_voxels_that_one_frame_hit_next_to_a_new_box_are_not_reported():
    model = SiteModel.create(AOI, PARAMS)
    t = _fuse(model, [], 3, 0.0)
    between = t + 0.5
    t = _fuse(model, [BOX], 3, t)
    # One frame's depth-noise shell: a layer of points half a metre above the box top, hit once.
    lo, hi = BOX
    xs, ys = np.meshgrid(np.arange(lo[0] + 0.1, hi[0], 0.05), np.arange(lo[1] + 0.1, hi[1], 0.05))
    shell = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, hi[2] + 0.3)], axis=1)
    model.fuse(np.concatenate([see(CAM_A, [BOX], noise_m=0.02, seed=99), shell]), CAM_A[0], t + 1.0, "a")
    changes = extract_changes(model, since=between)
    added = [r for r in changes.regions if r.kind == "added"]
    assert len(added) == 1
    assert changes.added_xyz[:, 2].max() < hi[2] + V  # the shell (one hit) is not part of the change
    assert added[0].bbox_max[2] <= hi[2] + V + 1e-9
    rows = model._index[model.grid.flat(model.grid.ijk(changes.added_xyz)[0])]
    assert np.all(model.rows()["hits"][rows] >= ChangeParams().min_frames)


WALL = (np.array([-1.0, 2.0, 0.0]), np.array([4.0, 2.3, 2.0]))


def _moved_wall(shift_m: float) -> tuple[SiteModel, float]:
    """A wall seen ``shift_m`` nearer the cameras (−y) by the first frames, then where it is."""
    model = SiteModel.create(AOI, PARAMS)
    ghost = (WALL[0] - [0, shift_m, 0], WALL[1] - [0, shift_m, 0])
    t = _fuse(model, [ghost], 4, 0.0)
    _fuse(model, [WALL], 8, t)
    return model, t + 0.5


def test_a_surface_seen_again_within_its_depth_noise_is_not_removed_but_one_moved_farther_is():
    # ~15 m from the cameras the carve margin (0.25 m + 1 % of the range) is 0.4 m: a wall seen 0.3 m off by
    # earlier frames is the same wall (depth noise of another view), not a removal.
    model, between = _moved_wall(0.3)
    assert not [r for r in extract_changes(model, since=between).regions if r.kind == "removed"]
    # Without the band its old place would be "removed".
    flat = ChangeParams(removed_band_m=0.0, removed_band_rel=0.0)
    assert [r for r in extract_changes(model, since=between, params=flat).regions if r.kind == "removed"]
    # Moved by more than the noise: removed at its old place, added at its new one.
    model, between = _moved_wall(0.6)
    kinds = [r.kind for r in extract_changes(model, since=between).regions]
    assert "removed" in kinds and "added" in kinds
    assert model.centres["a"] == CAM_A[0].tolist()


def test_depth_noise_in_front_of_a_removed_box_is_not_removed_with_it():
    # A wide depth-noise band (carve margin 0.25 m + 4 % of the ~15 m range = 0.87 m): 4 of the 20 stage-0 frames
    # see the box 0.6 m nearer camera a (horizontally), inside the margin, so no ray of the box's own frames could
    # carve those voxels while it stood. Once the box is gone and seen through, they turn free with it; they are
    # the near side of the box's noise, not a removal of their own: the removed region stays on the box.
    params = SiteModelParams(voxel_m=0.25, z_max=6.0, carve_margin_rel=0.04)
    model = SiteModel.create(AOI, params)
    lo, hi = BOX
    view = ((lo + hi) / 2 - CAM_A[0]) * [1.0, 1.0, 0.0]
    shift = -0.6 * view / np.linalg.norm(view)
    t = _fuse(model, [(lo + shift, hi + shift)], 4, 0.0, cams=((CAM_A, "a"),))
    t = _fuse(model, [BOX], 16, t, cams=((CAM_A, "a"),))
    between = t + 0.5
    _fuse(model, [], 12, t, cams=((CAM_A, "a"),))
    removed = [r for r in extract_changes(model, since=between).regions if r.kind == "removed"]
    assert removed
    for r in removed:
        assert np.all(np.array(r.bbox_min) >= lo - V - 1e-9) and np.all(np.array(r.bbox_max) <= hi + V + 1e-9), r


def _box_points(n_per_voxel: int, lo=(2.0, 2.0, 1.0), size=(1.0, 1.0, 0.25)) -> np.ndarray:
    """``n_per_voxel`` points in each 0.25 m voxel of a thin box (a rim, say), voxel centres +- 5 cm."""
    rng = np.random.default_rng(n_per_voxel)
    c = np.stack(np.meshgrid(*(np.arange(a + V / 2, a + s, V) for a, s in zip(lo, size, strict=True)),
                             indexing="ij"), -1).reshape(-1, 3)
    return np.repeat(c, n_per_voxel, axis=0) + rng.uniform(-0.05, 0.05, (len(c) * n_per_voxel, 3))


def test_a_voxel_only_the_edge_band_reaches_counts_once_a_second_camera_reaches_it():
    """Weak hits (SiteModel docstring): points enough by count, not by weight. One camera alone never makes
    them occupied (its own fattening repeats frame after frame); a second camera's reaching them does."""
    ground = see(CAM_A, [])
    rim = _box_points(3)
    xyz = np.concatenate([ground, rim])
    w = np.concatenate([np.ones(len(ground)), np.full(len(rim), 0.25)])  # 3 x 0.25 < 1 point
    model = SiteModel.create(AOI, PARAMS)
    rim_keys = np.unique(model.grid.flat(model.grid.ijk(rim)[0]))
    for t in range(6):
        model.fuse(xyz, CAM_A[0], float(t), "a", w)
    rows = model.row_of(rim_keys)
    r = model.rows()
    assert (rows >= 0).all() and (r["hits"][rows] == 0).all() and (r["logodds"][rows] == 0).all()
    assert (r["weak_cams"][rows] == 1).all() and (r["hit_cams"][rows] == 0).all()
    # With weight 1 the same points are hits at once: the weight is what held them back.
    plain = SiteModel.create(AOI, PARAMS)
    plain.fuse(xyz, CAM_A[0], 0.0, "a")
    assert (plain.rows()["hits"][plain.row_of(rim_keys)] == 1).all()
    # A second camera's weak hits count: the rim is where it is for every camera.
    model.fuse(np.concatenate([see(CAM_B, []), rim]), CAM_B[0], 10.0, "b",
               np.concatenate([np.ones(len(see(CAM_B, []))), np.full(len(rim), 0.25)]))
    r = model.rows()
    assert (r["hits"][rows] == 1).all() and (r["logodds"][rows] > 0).all() and (r["hit_cams"][rows] == 2).all()
    # ... and so do the first camera's from then on.
    model.fuse(xyz, CAM_A[0], 11.0, "a", w)
    assert (model.rows()["hits"][rows] == 2).all()
    # The weak cameras survive a save and load; a model saved before they were kept loads with none.
    meta, data = model.to_bytes()
    back = SiteModel.from_bytes(meta, data)
    np.testing.assert_array_equal(back.rows()["weak_cams"], model.rows()["weak_cams"])
    import io

    with np.load(io.BytesIO(data)) as z:
        old = {k: z[k] for k in z.files if k != "weak_cams"}
    buf = io.BytesIO()
    np.savez_compressed(buf, **old)
    assert not SiteModel.from_bytes(meta, buf.getvalue()).rows()["weak_cams"].any()
