"""Plane sweep on an analytic textured world: it recovers what is there, and nothing else."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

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
        fast, (x0, y0, x1, y1) = _inside(H, src, (320, 180), 3, out)
        fast = fast.copy()
        assert not fast[:y0].any() and not fast[y1:].any() and not fast[:, :x0].any() and not fast[:, x1:].any()
        slow = cv2.warpPerspective(src, H, (320, 180), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)
        differ = fast != slow
        # Only on the boundary: every differing pixel has a neighbour on which both agree it is inside.
        both = cv2.dilate((fast & slow).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        assert slow.sum() > 1000 and differ.sum() < 0.02 * slow.sum() and np.all(both[differ])


def test_near_edge_drops_the_near_side_of_an_occluding_edge_and_the_rim_of_unknown():
    from edgeagent.densify.planesweep import near_edge

    depth = np.full((40, 60), 30.0, np.float32)  # a far wall
    depth[10:30, 20:40] = 10.0  # a near block in front of it
    depth[:, 50:] = np.nan  # no depth there (sky)
    jump = 2 * (1 / 8.0 - 1 / 80.0) / 63  # two plane steps of a 64-plane sweep over 8-80 m
    drop = near_edge(depth, 2, jump)
    # The block's outer two pixels go (its windows straddle the wall), its inside stays.
    assert drop[10:12, 20:40].all() and drop[28:30, 20:40].all() and drop[10:30, 20:22].all()
    assert not drop[12:28, 22:38].any()
    # The wall beside the block is the far side: kept; next to the pixels without a depth it goes.
    assert not drop[10:30, 15:18].any() and not drop[:, 42:48].any()
    assert drop[:, 48:50].all() and not drop[:, 50:].any()
    # A gentle slope (less than the jump per pixel) is no edge.
    ramp = np.tile(np.linspace(20.0, 20.5, 60, dtype=np.float32), (40, 1))
    assert not near_edge(ramp, 2, jump)[3:-3, 3:-3].any()


def test_the_colour_rule_drops_the_fattened_background_and_keeps_the_rim():
    from edgeagent.densify.planesweep import _far_coloured, _inverse, near_edge

    rng = np.random.default_rng(3)
    depth = np.full((40, 60), 30.0, np.float32)  # a far wall
    depth[10:30, 20:40] = 10.0  # a near block in front of it
    depth[10:30, 17:20] = 10.0  # fattened: three columns of the wall beside it took the block's depth
    depth[:, 50:] = np.nan  # no depth there (sky)
    rgb = np.empty((40, 60, 3), np.float32)
    rgb[...] = (120, 90, 60)  # a brown wall
    rgb[10:30, 20:40] = (170, 170, 175)  # a grey block
    rgb[:, 50:] = (140, 180, 230)  # the sky
    rgb = np.clip(rgb + rng.normal(0, 8, (40, 60, 1)), 0, 255).astype(np.uint8)  # texture
    jump = 2 * (1 / 8.0 - 1 / 80.0) / 63
    band = near_edge(depth, 3, jump)
    drop = _far_coloured(_inverse(depth, 0), band, rgb, 3 + 3, jump)
    # The fattened wall pixels are the wall's colour: they go, every one.
    assert drop[10:30, 17:20].all()
    # The block's rim is in the band (the drop rule takes it) but is the block's colour: it stays.
    assert band[10:13, 20:40].all() and band[10:30, 37:40].all() and not drop[10:30, 20:40].any()
    # The wall beside the sky is in the band too (a region without a depth is far) but wall-coloured: kept.
    assert band[:, 47:50].all() and not drop[:, 47:50].any()
    # Nothing outside the band goes; in grey (no colour) the brown wall and the grey block still differ.
    assert not (drop & ~band).any()
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    assert np.array_equal(_far_coloured(_inverse(depth, 0), band, grey, 6, jump)[10:30, 16:24], drop[10:30, 16:24])


def test_an_unknown_edge_rule_is_refused():
    ref, _, _ = _view((0.0, -10.0, 18.0))
    with pytest.raises(ValueError, match="edge_rule must be one of colour, drop, got 'erode'"):
        plane_sweep(ref, [ref, ref], 8.0, 80.0, SweepParams(edge_rule="erode"))
    with pytest.raises(ValueError, match="colour image is 320x180 px, the view 480x270"):
        plane_sweep(ref, [ref, ref], 8.0, 80.0, colour=np.zeros((180, 320, 3), np.uint8))


def test_the_background_beside_a_silhouette_does_not_take_the_foreground_depth():
    ref, gt, _ = _view((0.0, -10.0, 18.0), boxes=[BOX])
    sources = [_view((-4.0, -9.0, 18.0), boxes=[BOX])[0], _view((4.0, -9.0, 18.5), boxes=[BOX])[0]]

    def nearer_than_truth(edge_band_px, edge_rule):
        dm = plane_sweep(ref, sources, 8.0, 80.0, SweepParams(n_planes=96, edge_band_px=edge_band_px, edge_rule=edge_rule))
        ok = dm.valid
        return int((dm.depth[ok] < 0.97 * gt[ok]).sum()), _in_box(_world(ref, dm)[0]).sum()

    (fat_off, box_off), (fat_drop, box_drop) = nearer_than_truth(0, "drop"), nearer_than_truth(2, "drop")
    fat_colour, box_colour = nearer_than_truth(3, "colour")  # the default
    # What the colour rule keeps of the band is marked (the site model weighs it less): kept depths only, next to
    # a farther one; none without a band.
    dm = plane_sweep(ref, sources, 8.0, 80.0, SweepParams(n_planes=96))
    assert dm.edge.any() and not (dm.edge & ~dm.valid).any()
    assert dm.edge.sum() < 0.2 * dm.valid.sum()
    from edgeagent.densify.planesweep import near_edge
    jump = 2.0 * (dm.planes[0] - dm.planes[-1]) / (len(dm.planes) - 1)
    assert not (dm.edge & ~near_edge(dm.depth, 3 + 1, jump, SweepParams().speckle_px)).any()
    assert not plane_sweep(ref, sources, 8.0, 80.0, SweepParams(n_planes=96, edge_band_px=0)).edge.any()
    # Edge fattening: ground beside the box given the box's depth (more than 3 % nearer than the truth).
    assert fat_off >= 10 and fat_drop <= 0.2 * fat_off, (fat_off, fat_drop)
    assert box_drop > 0.6 * box_off  # the box keeps most of its points: only its rim goes
    # The colour rule on this grey world (box and ground share one texture's grey levels): it takes part of the
    # fattening (21 -> 13 pixels when written) and keeps more of the box than the drop rule (2019 against 1785).
    assert fat_colour < fat_off and box_colour > box_drop, (fat_colour, box_colour)


def test_the_uniqueness_margin_keeps_a_subset_of_the_depths():
    """min_margin > 0 (off by default): the best plane must beat every plane far from it; it only removes."""
    ref, gt, hit = _view((0.0, -10.0, 18.0))
    sources = [_view((-4.0, -9.0, 18.0))[0], _view((4.0, -9.0, 18.5))[0]]
    # No edge band: which pixels it judges depends on the depths around them, which the margin thins.
    plain = plane_sweep(ref, sources, 8.0, 80.0, SweepParams(n_planes=64, edge_band_px=0))
    strict = plane_sweep(ref, sources, 8.0, 80.0, SweepParams(n_planes=64, min_margin=0.3, edge_band_px=0))
    assert strict.valid.sum() > 0.5 * plain.valid.sum()
    assert not (strict.valid & ~plain.valid).any()
    assert strict.valid.sum() < plain.valid.sum()  # a 0.3 margin removes something on this texture
    both = strict.valid
    assert np.array_equal(strict.depth[both], plain.depth[both])


def test_the_edge_keys_reach_the_sweep_and_a_wrong_rule_is_named():
    from edgeagent.config import ConfigError, parse_config
    from edgeagent.densify.cloud import DenseParams

    default = DenseParams.from_config(parse_config("").registration)
    assert (default.sweep.edge_band_px, default.sweep.edge_rule, default.edge_weight) == (3, "colour", 0.25)
    cfg = parse_config('[registration]\ndensify_edge_band_px = 2\ndensify_edge_rule = "drop"\ndensify_edge_weight = 1.0\n')
    params = DenseParams.from_config(cfg.registration)
    assert (params.sweep.edge_band_px, params.sweep.edge_rule, params.edge_weight) == (2, "drop", 1.0)
    with pytest.raises(ConfigError, match=r"registration\.densify_edge_rule.*'erode'"):
        parse_config('[registration]\ndensify_edge_rule = "erode"\n', "site.toml")
    with pytest.raises(ConfigError, match=r"registration\.densify_edge_weight.*1\.5"):
        parse_config('[registration]\ndensify_edge_weight = 1.5\n', "site.toml")
