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
    none = score(G, found[:0], truth)
    assert none["precision"] is None and "nothing reported" in none["precision_undefined"] and none["recall"] == 0.0
    assert score(G, found, truth[:0])["recall"] is None


def test_false_breakdown_says_where_the_wrong_voxels_lie():
    from edgeagent.bench.changes import false_breakdown

    s0 = k([1, 1, 1], [5, 1, 1])  # a surface of both stages at (1, 1, 1); of stage 0 only at (5, 1, 1)
    s1 = k([1, 1, 1], [8, 8, 8])
    truth = k([8, 8, 8])
    found = k([8, 8, 7], [1, 2, 1], [5, 2, 1], [3, 5, 5])  # right, unchanged band, stage-0 band, air
    b = false_breakdown(G, found, truth, s0, s1)
    assert b == {"wrong": 3, "unchanged": 1, "stage0": 1, "stage1": 0, "both_stages_apart": 0, "air": 1}


def test_transient_regions_are_those_where_only_an_actor_was():
    from edgeagent.bench.changes import transient_regions
    from edgeagent.sitemodel.changes import ChangeRegion

    def region(lo, hi):
        return ChangeRegion("added", 1, 1.0, tuple(map(float, lo)), tuple(map(float, hi)), ("a",), 0.0, 1.0)

    actor = k([2, 2, 1], [2, 3, 1])  # a parked truck's voxels in some frame
    changed = k([7, 7, 1])  # a real (GT) change
    truck = region((2, 2, 0.5), (3, 4, 1.5))
    real = region((7, 7, 0.5), (8, 8, 1.5))
    both = region((2, 2, 0.5), (8, 8, 1.5))  # over the truck and the real change: not only an actor
    out = transient_regions(G, [truck, real, both], actor, changed)
    assert [r["bbox_min"] for r in out] == [list(truck.bbox_min)]
    assert transient_regions(G, [truck], actor[:0], changed) == []  # a plain site has no actors


def test_a_thing_that_stayed_longer_than_the_time_constant_is_no_transient_region():
    from edgeagent.bench.changes import stayed_regions, transient_regions
    from edgeagent.sitemodel.changes import ChangeRegion

    def region(lo, hi):
        return ChangeRegion("added", 1, 1.0, tuple(map(float, lo)), tuple(map(float, hi)), ("a",), 0.0, 1.0)

    per = {3: k([2, 2, 1], [2, 3, 1]), 7: k([5, 5, 1])}  # a truck parked 20 min, a van parked 2 h
    stays, tau = {3: 1200.0, 7: 7200.0}, 3600.0
    truck, van = region((2, 2, 0.5), (3, 4, 1.5)), region((5, 5, 0.5), (6, 6, 1.5))
    out = transient_regions(G, [truck, van], per, k([9, 9, 1]), stays, tau)
    assert [(r["bbox_min"], r["actors"]) for r in out] == [(list(truck.bbox_min), [3])]
    assert [r["actors"] for r in stayed_regions(G, [truck, van], per, k([9, 9, 1]), stays, tau)] == [[7]]
    # Without the stays every actor's region counts, as on a site seen for seconds.
    assert len(transient_regions(G, [truck, van], per, k([9, 9, 1]))) == 2


def test_the_headline_is_the_daemons_own_path_never_a_ground_truth_row():
    from edgeagent.bench.changes import GT_SOURCES, headline_source

    assert headline_source(["gt-pose", "2dfm-ransac"]) == "2dfm-ransac"
    assert headline_source(["gt-pose", "2dfm-ransac", "pnp+densify"]) == "pnp+densify"
    assert headline_source(["gt-pose"]) == "gt-pose" and GT_SOURCES == ("gt-pose",)


def test_the_bench_clock_gives_each_stage_its_day_and_the_simulators_time_within_it():
    from types import SimpleNamespace

    from edgeagent.bench.changes import STAGE_GAP_S, T0, StageFusion

    def fusion(interval, busy=None):
        frames = [{"camera": "jib", "index": i, "stage": int(i >= 3), "time_s": i * interval} for i in range(6)]
        f = StageFusion.__new__(StageFusion)  # the clock only: no bundle, no sources
        f.site, f.stages = SimpleNamespace(frames=frames, meta={"busy": busy} if busy else {}), [0, 1]
        return f, frames

    fast, frames = fusion(0.5)
    times = [fast.when(fr["stage"], fr) for fr in frames]
    assert times == [T0 + 0.5 * i + STAGE_GAP_S * (i >= 3) for i in range(6)]
    assert STAGE_GAP_S > 600.0  # past densify_max_age_s: no stage-0 frame is a stereo source for stage 1
    cut = fast.between(0)
    assert times[2] < cut < times[3] and int(times[2]) <= cut < int(times[3])
    slow, slow_frames = fusion(600.0, busy={"stays_s": {"0": {"3": 1200.0, "5": None}, "1": {"3": 1500.0, "5": None}}})
    # Hours of a stage's day keep their durations: two frames of stage 1 are 1200 s apart.
    assert slow.when(1, slow_frames[5]) - slow.when(1, slow_frames[3]) == 1200.0
    assert slow.actor_stays() == {3: 1500.0, 5: float("inf")}  # the longest stay of any day; null: never left
    assert fast.actor_stays() == {}


def test_the_gt_removed_set_holds_every_voxel_a_later_view_shows_empty():
    """A box taken away, seen before and after by one camera (the ground behind it): the projective test on the
    later view's exact depth shows every box voxel above its lowest layers empty (those lie within the margin,
    a voxel, in front of the ground), where GT rays to a 16th of the pixels cross fewer of them."""
    from edgeagent.bench.changes import gt_shown_empty
    from edgeagent.sitemodel.grid import free_voxels, hit_voxels
    from tests.sitemodel.scene import AOI, BOX, CAM_A, see

    grid = Grid.from_aoi(AOI, -1.0, 6.0, 0.25)
    before, after = see(CAM_A, [BOX]), see(CAM_A, [])
    gone = np.setdiff1d(hit_voxels(grid, before)[0], hit_voxels(grid, after)[0])
    xyz = grid.centres(gone)
    assert len(gone) > 20
    shown = gt_shown_empty(grid, CAM_A[0], after, xyz)
    up = xyz[:, 2] > 2 * grid.voxel_m
    assert shown[up].all(), (int(shown[up].sum()), int(up.sum()))
    walk = np.isin(gone, free_voxels(grid, CAM_A[0], after[::16], margin_m=grid.voxel_m))
    assert walk.sum() < shown.sum()
