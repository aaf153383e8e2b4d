"""Plane sweep on an analytic textured world: it recovers what is there, and nothing else."""

from __future__ import annotations

import numpy as np

from edgeagent.densify import SweepParams, View, plane_sweep
from tests.densify.scene import K, look_at, render

TARGET = (0.0, 12.0, 0.0)


def _view(centre, boxes=(), live=True, name=""):
    R, t = look_at(centre, TARGET)
    img, depth, hit = render(K(), R, t, boxes)
    return View(img, K(), R, t, live=live, name=name), depth, hit


def test_two_registered_views_of_a_textured_plane_recover_the_plane():
    ref, gt, hit = _view((0.0, -10.0, 18.0))
    sources = [_view((-4.0, -9.0, 18.0))[0], _view((4.0, -9.0, 18.5))[0]]
    dm = plane_sweep(ref, sources, 8.0, 80.0, SweepParams(n_planes=96))
    ok = dm.valid & hit
    assert ok.mean() > 0.5  # most of the plane gets a depth
    rel = np.abs(dm.depth[ok] - gt[ok]) / gt[ok]
    assert np.median(rel) < 0.01 and np.mean(rel < 0.03) > 0.9
    # Back-projected, the points lie on z = 0.
    v, u = np.nonzero(ok)
    rays = np.stack([(u - ref.K[0, 2]) / ref.K[0, 0], (v - ref.K[1, 2]) / ref.K[1, 1], np.ones(len(u))], 1)
    world = (rays * dm.depth[ok][:, None] - ref.t) @ ref.R
    assert np.median(np.abs(world[:, 2])) < 0.15  # 0.5 % of the 20-47 m ranges


def test_sources_that_do_not_overlap_give_no_points():
    ref, _, _ = _view((0.0, -10.0, 18.0))
    # Looking the other way: nothing in common with the reference.
    away = []
    for cx in (-4.0, 4.0):
        R, t = look_at((cx, 40.0, 18.0), (cx, 80.0, 0.0))
        away.append(View(render(K(), R, t)[0], K(), R, t))
    dm = plane_sweep(ref, away, 8.0, 80.0, SweepParams(n_planes=64))
    assert dm.valid.sum() == 0


def test_one_source_is_not_evidence():
    ref, _, _ = _view((0.0, -10.0, 18.0))
    dm = plane_sweep(ref, [_view((-4.0, -9.0, 18.0))[0]], 8.0, 80.0)
    assert dm.valid.sum() == 0


def _world(ref, dm):
    v, u = np.nonzero(dm.valid)
    rays = np.stack([(u - ref.K[0, 2]) / ref.K[0, 0], (v - ref.K[1, 2]) / ref.K[1, 1], np.ones(len(u))], 1)
    return (rays * dm.depth[v, u][:, None] - ref.t) @ ref.R, v, u


BOX = ((-2.0, 10.0, 0.0), (2.0, 14.0, 3.0))


def _in_box(world, margin_z=0.5):
    """Points standing in the box's volume, above the depth noise of the ground (0.5 m)."""
    lo, hi = np.array(BOX[0]), np.array(BOX[1])
    return np.all((world[:, :2] > lo[:2]) & (world[:, :2] < hi[:2]), axis=1) & (world[:, 2] > margin_z) & (world[:, 2] < hi[2] + 0.2)


def test_a_source_from_before_a_change_puts_no_points_where_the_surface_has_gone():
    params = SweepParams(n_planes=96)
    old = [_view((-4.0, -9.0, 18.0), boxes=[BOX], live=False)[0], _view((-6.0, -6.0, 20.0), boxes=[BOX], live=False)[0]]
    # Control: the box still stands (the live views see it too): the sweep puts points on it.
    ref_then, _, _ = _view((0.0, -10.0, 18.0), boxes=[BOX])
    live_then = _view((4.0, -9.0, 18.5), boxes=[BOX])[0]
    world, _, _ = _world(ref_then, plane_sweep(ref_then, [live_then, *old], 8.0, 80.0, params))
    assert _in_box(world).sum() > 2000
    # Now the box is gone: the survey views still show it, the live ones do not.
    ref, gt, _ = _view((0.0, -10.0, 18.0))
    live = _view((4.0, -9.0, 18.5))[0]
    dm = plane_sweep(ref, [live, *old], 8.0, 80.0, params)
    world, v, u = _world(ref, dm)
    assert len(world) > 1000 and _in_box(world).sum() == 0
    # Where the points are, they are right (on the ground the box no longer hides).
    rel = np.abs(dm.depth[v, u] - gt[v, u]) / gt[v, u]
    assert np.median(rel) < 0.01


def test_horizontal_planes_recover_ground_seen_at_a_grazing_angle():
    """A low camera looking across the ground: windows on fronto-parallel planes straddle many depths,
    a horizontal plane fits them exactly (Gallup et al.'s second sweeping direction)."""
    R, t = look_at((0.0, -10.0, 3.0), (0.0, 30.0, 0.0))
    img, gt, hit = render(K(), R, t)
    ref = View(img, K(), R, t)
    sources = []
    for cx in (-2.0, 2.0):
        Rs, ts = look_at((cx, -9.0, 3.2), (0.0, 30.0, 0.0))
        sources.append(View(render(K(), Rs, ts)[0], K(), Rs, ts))
    params = SweepParams(n_planes=96, horizontal_planes=64)
    fronto = plane_sweep(ref, sources, 3.0, 120.0, params)
    both = plane_sweep(ref, sources, 3.0, 120.0, params, heights=(-1.0, 1.0))
    ok_f, ok_b = fronto.valid & hit, both.valid & hit
    assert ok_b.sum() > 1.3 * ok_f.sum(), (ok_f.sum(), ok_b.sum())
    rel = np.abs(both.depth[ok_b] - gt[ok_b]) / gt[ok_b]
    assert np.median(rel) < 0.01


def test_the_inside_mask_is_the_warped_one_up_to_its_boundary():
    import cv2

    from edgeagent.densify.planesweep import _inside

    src = np.zeros((200, 300), np.uint8)
    src[3:-3, 3:-3] = 1
    out = np.empty((180, 320), np.uint8)
    rng = np.random.default_rng(1)
    for _ in range(20):
        H = np.eye(3) + rng.normal(0, [[0.05, 0.05, 20], [0.05, 0.05, 20], [1e-4, 1e-4, 0]])
        fast = _inside(H, src, (320, 180), 3, out).copy()
        slow = cv2.warpPerspective(src, H, (320, 180), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)
        differ = fast != slow
        # Only on the boundary: every differing pixel has a neighbour on which both agree it is inside.
        both = cv2.dilate((fast & slow).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        assert slow.sum() > 1000 and differ.sum() < 0.02 * slow.sum() and np.all(both[differ])
