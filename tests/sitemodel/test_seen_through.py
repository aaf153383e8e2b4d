"""The projective free-space test (edgeagent.sitemodel.grid.seen_through) on hand-built depth, and what it adds
to the site model: a box taken away is carved whole even when the ray walk's budget samples few of its rays."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.sitemodel import ChangeParams, SiteModel, SiteModelParams, extract_changes
from edgeagent.sitemodel.changes import occupied_at
from edgeagent.sitemodel.grid import seen_through
from tests.sitemodel.scene import AOI, BOX, CAM_A, CAM_B, CAM_OUT, EDGE_BOX, see, see_cropped

CENTRE = np.zeros(3)


def _wall(depth: float, n: int = 201, half: float = 5.0) -> np.ndarray:
    """A square of points facing the camera at ``depth`` m along +x, ``half`` m each side, ``n`` x ``n``."""
    y, z = np.meshgrid(np.linspace(-half, half, n), np.linspace(-half, half, n))
    return np.stack([np.full(y.size, depth), y.ravel(), z.ravel()], axis=1)


def _ask(points, queries, **kw):
    args = dict(spacings=2.0, max_cell_rad=0.05, margin_m=0.25, margin_rel=0.01, min_points=3)
    args.update(kw)
    return seen_through(CENTRE, points, np.asarray(queries, np.float64), **args)


def test_a_voxel_in_front_of_the_depth_is_seen_through_and_one_within_the_noise_margin_is_not():
    wall = _wall(10.0)
    # Margin at 10 m: 0.25 + 0.1 = 0.35 m.
    got = _ask(wall, [[5.0, 0.0, 0.0], [9.6, 1.0, 1.0], [9.7, 1.0, 1.0], [10.0, 0.0, 0.0], [12.0, 0.0, 0.0]])
    assert got.tolist() == [True, True, False, False, False]


def test_no_depth_says_nothing_outside_the_view_behind_the_camera_or_in_a_sparse_cell():
    wall = _wall(10.0)
    # Beside the wall (no point in that direction), behind the camera.
    assert not _ask(wall, [[5.0, 8.0, 0.0], [-5.0, 0.0, 0.0]]).any()
    # A cloud of four points: the cells hold one point each, under min_points.
    sparse = np.array([[10.0, 0.0, 0.0], [10.0, 2.0, 0.0], [10.0, 0.0, 2.0], [10.0, 2.0, 2.0]])
    assert not _ask(sparse, [[5.0, 0.0, 0.0], [5.0, 1.0, 1.0]]).any()


def test_a_nearer_point_in_the_cell_vetoes_and_only_depth_ok_points_make_a_sample():
    wall = _wall(10.0)
    flying = np.array([[4.0, 0.0, 0.0]])  # a flying pixel in front of the query's cell
    assert _ask(wall, [[5.0, 0.0, 0.0]]).all()
    assert not _ask(np.concatenate([wall, flying]), [[5.0, 0.0, 0.0]]).any()
    # Depth that is not a surface (depth_ok False: points in voxels no frame established) carves nothing.
    assert not _ask(wall, [[5.0, 0.0, 0.0]], depth_ok=np.zeros(len(wall), bool)).any()


def test_cells_follow_the_clouds_own_spacing():
    # A coarse cloud (0.5 m grid at 10 m): a query between points is answered by a cell that holds several of
    # them, not by an empty one.
    coarse = _wall(10.0, n=21)
    assert _ask(coarse, [[5.0, 0.1, 0.1]], spacings=3.0, max_cell_rad=1.0).all()
    # The cell never grows past max_cell_rad: at 0.01 rad the coarse cloud leaves the query's cell empty.
    assert not _ask(coarse, [[5.0, 0.1, 0.1]], spacings=3.0, max_cell_rad=0.01).any()


def _see_box(model: SiteModel, rounds: int, noise_m: float, t: float = 0.0) -> float:
    """Both cameras see the box ``rounds`` times, from time ``t`` on; the time of the last frame."""
    for i in range(rounds):
        for cam, name in ((CAM_A, "a"), (CAM_B, "b")):
            t += 1.0
            model.fuse(see(cam, [BOX], noise_m=noise_m, seed=int(t)), cam[0], t, name, seed=i)
    return t


def test_the_cell_cap_in_metres_is_that_width_at_the_points_median_range_and_one_cap_is_needed():
    coarse = _wall(10.0, n=21)  # 0.5 m apart at 10 m: 0.05 rad
    kw = dict(spacings=3.0, max_cell_rad=None)
    # 2 m at the 10-11 m median range is about 0.19 rad: cells wide enough to hold the sparse points ...
    assert _ask(coarse, [[5.0, 0.1, 0.1]], max_cell_m=2.0, **kw).all()
    # ... 0.1 m (0.01 rad) is not, as max_cell_rad=0.01 above.
    assert not _ask(coarse, [[5.0, 0.1, 0.1]], max_cell_m=0.1, **kw).any()
    with pytest.raises(ValueError, match="exactly one of max_cell_rad, max_cell_m"):
        _ask(coarse, [[5.0, 0.1, 0.1]], max_cell_m=0.1)
    with pytest.raises(ValueError, match="exactly one"):
        _ask(coarse, [[5.0, 0.1, 0.1]], **kw)


def _carve(params: SiteModelParams, frames_after: int) -> tuple[SiteModel, np.ndarray, float]:
    model = SiteModel.create(AOI, params)
    t = _see_box(model, 3, 0.02)
    between = t + 0.5
    box = occupied_at(model, between)
    for i in range(frames_after):
        t += 1.0
        model.fuse(see(CAM_A, [], noise_m=0.02, seed=int(t)), CAM_A[0], t, "a", seed=100 + i)
    return model, box, between


def test_a_box_taken_away_is_carved_whole_with_a_small_ray_budget_and_not_without_the_test():
    # 60 rays a frame: the walk alone samples few of the rays through the box.
    with_test = SiteModelParams(voxel_m=0.25, z_max=6.0, max_rays=60)
    walk_only = SiteModelParams(voxel_m=0.25, z_max=6.0, max_rays=60, see_through_cell=0.0)
    m1, box1, between = _carve(with_test, 8)
    m0, box0, _ = _carve(walk_only, 8)
    # The box's rows that were occupied before it went and lie above the ground layer.
    def still(model, box):
        r = model.rows()
        above = model.grid.centres(r["keys"])[:, 2] > 0.2
        sel = np.zeros(len(r["keys"]), bool)
        sel[: len(box)] = box
        sel &= above
        return int((r["logodds"][sel] > 0).sum()), int(sel.sum())
    left1, n1 = still(m1, box1)
    left0, n0 = still(m0, box0)
    assert n1 > 20 and n0 > 20
    assert left1 <= 0.1 * n1, (left1, n1)
    assert left0 >= 0.5 * n0, (left0, n0)  # the walk alone leaves most of the box standing
    removed = [r for r in extract_changes(m1, since=between, params=ChangeParams()).regions if r.kind == "removed"]
    assert len(removed) == 1
    lo, hi = BOX
    assert np.all(np.array(removed[0].bbox_min) >= lo - 0.25 - 1e-9)
    assert np.all(np.array(removed[0].bbox_max) <= hi + 0.25 + 1e-9)


def test_standing_geometry_seen_again_is_not_carved_by_the_test():
    params = SiteModelParams(voxel_m=0.25, z_max=6.0)
    model = SiteModel.create(AOI, params)
    between = _see_box(model, 3, 0.05) + 0.5
    _see_box(model, 9, 0.05, between - 0.5)
    assert not [r for r in extract_changes(model, since=between).regions if r.kind == "removed"]
    r = model.rows()
    lo, hi = BOX
    c = model.grid.centres(r["keys"])
    inside = np.all((c > lo + 0.3) & (c < hi - 0.3), axis=1)
    faces = np.all((c > lo - 0.1) & (c < hi + 0.1), axis=1) & ~inside & (c[:, 2] > 0.2)
    # The box's faces stand: nearly every row there still occupied.
    assert (r["logodds"][faces] > 0).mean() > 0.9


def test_bench_set_reads_each_field_as_its_type_and_turns_the_test_off():
    from edgeagent.bench.changes import parse_model_params

    got = parse_model_params(["see_through_cell=0", "see_through_min_points=4", "max_rays=500"])
    assert got == {"see_through_cell": 0.0, "see_through_min_points": 4, "max_rays": 500}
    assert isinstance(got["see_through_min_points"], int) and isinstance(got["see_through_cell"], float)
    assert SiteModelParams(**got).see_through_cell == 0.0


def _edge_frame(boxes, t: float, size: tuple[int, int] = (120, 90)) -> tuple[np.ndarray, np.ndarray]:
    return see_cropped(CAM_OUT, boxes, noise_m=0.02, seed=int(t), size=size)


def _edge_box_left(with_sight: bool) -> tuple[int, int]:
    """Occupied voxels of the box's upper half left after six frames without it, of those before."""
    model = SiteModel.create(AOI, SiteModelParams(voxel_m=0.25, z_max=6.0, max_rays=60))
    t = 0.0
    for boxes, n in (([EDGE_BOX], 4), ([], 6)):
        for i in range(n):
            t += 1.0
            xyz, sight = _edge_frame(boxes, t)
            model.fuse(xyz, CAM_OUT[0], t, "out", seed=i, sight=sight if with_sight else None)
        if boxes:
            r = model.rows()
            c = model.grid.centres(r["keys"])
            upper = (r["logodds"] > 0) & (c[:, 2] > 1.0) & (c[:, 0] > EDGE_BOX[0][0]) & (c[:, 0] < EDGE_BOX[1][0])
            rows = np.flatnonzero(upper)
    return int((model.rows()["logodds"][rows] > 0).sum()), len(rows)


def test_a_box_by_the_aois_edge_is_seen_gone_against_the_background_beyond_the_aoi():
    left, n = _edge_box_left(with_sight=True)
    left0, n0 = _edge_box_left(with_sight=False)
    assert n == n0 and n > 10
    # The background behind the box's upper half lies beyond the AOI: only the sight points show it there.
    assert left0 >= 0.5 * n0, (left0, n0)
    assert left <= 0.2 * n, (left, n)


#: A denser image for the tests that need several points in a voxel.
DENSE = (480, 360)


def test_a_sight_point_is_depth_only_where_its_voxel_holds_the_points_of_a_hit():
    # A hit needs three points in a voxel here. Far stray points beyond the AOI, one per voxel, behind the box:
    # no depth, nothing carved by them; the frame's whole background beyond the AOI is.
    model = SiteModel.create(AOI, SiteModelParams(voxel_m=0.25, z_max=6.0, max_rays=60, min_points=3.0))
    t = 0.0
    for i in range(4):
        t += 1.0
        xyz, _ = _edge_frame([EDGE_BOX], t, DENSE)
        model.fuse(xyz, CAM_OUT[0], t, "out", seed=i)
    xyz, sight = _edge_frame([], t + 1.0, DENSE)
    q = np.floor(sight / 0.25).astype(np.int64)
    _, first = np.unique(q, axis=0, return_index=True)
    stray = sight[np.sort(first)]  # one point per voxel
    a = model.rows()["logodds"]
    m1 = SiteModel.from_bytes(*model.to_bytes())
    m1.fuse(xyz, CAM_OUT[0], t + 1.0, "out", seed=9, sight=stray)
    m2 = SiteModel.from_bytes(*model.to_bytes())
    m2.fuse(xyz, CAM_OUT[0], t + 1.0, "out", seed=9, sight=sight)
    n = len(a)
    carved1 = int((m1.rows()["logodds"][:n] < a[:n]).sum())
    carved2 = int((m2.rows()["logodds"][:n] < a[:n]).sum())
    m0 = SiteModel.from_bytes(*model.to_bytes())
    m0.fuse(xyz, CAM_OUT[0], t + 1.0, "out", seed=9)
    carved0 = int((m0.rows()["logodds"][:n] < a[:n]).sum())
    assert carved1 == carved0 and carved2 > carved0 + 10, (carved0, carved1, carved2)


def test_wild_far_sight_points_change_nothing():
    # A broken pointmap's points 1e25-1e30 m away: left out before their voxel index is cast, so none wraps
    # around in int64 into a voxel that fifty of them would fill.
    xyz, sight = _edge_frame([EDGE_BOX], 1.0)
    wild = np.concatenate([sight, np.full((50, 3), 1e30), np.full((50, 3), -1e25)])
    models = []
    for s in (sight, wild):
        m = SiteModel.create(AOI, SiteModelParams(voxel_m=0.25, z_max=6.0))
        m.fuse(xyz, CAM_OUT[0], 1.0, "out", sight=s)
        models.append(m)
    for k in ("keys", "logodds", "free"):
        np.testing.assert_array_equal(models[0].rows()[k], models[1].rows()[k], err_msg=k)
