"""Source selection: what was built since the survey gets a depth when live views see it, even where
survey images outrank them for the rest of the frame."""

from __future__ import annotations

import numpy as np

from edgeagent.densify import SweepParams, View
from edgeagent.densify.cloud import DenseParams, densify_view
from edgeagent.densify.views import select_sources
from tests.densify.scene import K, look_at, render

TARGET = (0.0, 12.0, 0.0)
#: Built after the survey: the live views see it, the survey images do not.
NEW_BOX = ((-2.0, 10.0, 0.0), (2.0, 14.0, 3.0))
#: Survey images 4-6 m from the frame (about 10 degrees at its 28 m range: the angle the ranking prefers) ...
SURVEY = ((-5.0, -9.0, 18.0), (5.0, -9.0, 18.5), (0.0, -4.0, 20.0), (-3.0, -14.0, 16.0))
#: ... and two live cameras 11-12 m off (about 22 degrees): each ranks below every survey image.
LIVE = ((-11.0, -6.0, 17.0), (11.5, -6.5, 18.0))


def _view(centre, boxes=(), live=True, name=""):
    R, t = look_at(centre, TARGET)
    img, depth, hit = render(K(), R, t, boxes)
    return View(img, K(), R, t, live=live, name=name), depth


def _ground_points():
    x, y = np.meshgrid(np.linspace(-12.0, 12.0, 25), np.linspace(2.0, 26.0, 25))
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1)


def _in_box_face(ref, depth, gt):
    """Pixels whose depth lies on the new box (within 3 % of the true depth, on a box pixel)."""
    v, u = np.nonzero(np.isfinite(depth))
    rays = np.stack([(u - ref.K[0, 2]) / ref.K[0, 0], (v - ref.K[1, 2]) / ref.K[1, 1], np.ones(len(u))], 1)
    world = (rays * depth[v, u][:, None] - ref.t) @ ref.R
    lo, hi = np.array(NEW_BOX[0]), np.array(NEW_BOX[1])
    on_box = np.all((world > lo - 0.2) & (world < hi + 0.2), axis=1) & (world[:, 2] > 0.5)
    right = np.abs(depth[v, u] - gt[v, u]) <= 0.03 * gt[v, u]
    return int((on_box & right).sum()), int((on_box & ~right).sum())


def test_new_geometry_seen_by_two_live_views_gets_a_depth_though_survey_images_rank_higher():
    ref, gt = _view((0.0, -10.0, 18.0), boxes=[NEW_BOX], name="ref")
    survey = [_view(c, live=False, name=f"survey{i}")[0] for i, c in enumerate(SURVEY)]
    live = [_view(c, boxes=[NEW_BOX], name=f"live{i}")[0] for i, c in enumerate(LIVE)]
    pts = _ground_points()
    # The premise: by the ranking alone (overlap x angle preference x live bonus) the survey images fill
    # all four places, or all but one: then nothing but the survey can vote, and it has not seen the box.
    ranked = select_sources(ref, [*live, *survey], pts, max_sources=4)
    assert sum(c.view.live for c in ranked) < 2, [c.view.name for c in ranked]
    params = DenseParams(sweep=SweepParams(n_planes=96, horizontal_planes=0))
    before = densify_view(ref, np.zeros((*ref.image.shape, 3), np.uint8), [*live, *survey], pts,
                          DenseParams(min_live=0, sweep=params.sweep))
    after = densify_view(ref, np.zeros((*ref.image.shape, 3), np.uint8), [*live, *survey], pts, params)
    assert sum(c.view.live for c in after.sources) == 2, [c.view.name for c in after.sources]
    right_before, _ = _in_box_face(ref, before.depth.depth, gt)
    right, wrong = _in_box_face(ref, after.depth.depth, gt)
    box_px = int((np.abs(gt - render(K(), ref.R, ref.t)[1]) > 0.1).sum())  # pixels the box changed
    assert right_before < 0.05 * box_px, (right_before, box_px)
    # With two live views among the sources a quarter of the box gets its depth (the faces both see), right.
    assert right > 0.15 * box_px and right > 20 * max(right_before, 1) and wrong < 0.05 * right, (right, wrong, right_before)
    # The unchanged ground keeps its depth from the survey images still among the sources.
    ground = np.isfinite(after.depth.depth) & (np.abs(gt - render(K(), ref.R, ref.t)[1]) <= 0.1)
    assert ground.sum() > 0.5 * np.isfinite(before.depth.depth).sum()


def test_min_live_takes_the_best_live_views_first_and_keeps_the_rest_by_rank():
    ref, _ = _view((0.0, -10.0, 18.0), name="ref")
    survey = [_view(c, live=False, name=f"survey{i}")[0] for i, c in enumerate(SURVEY)]
    live = [_view(c, name=f"live{i}")[0] for i, c in enumerate(LIVE)]
    pts = _ground_points()
    plain = select_sources(ref, [*live, *survey], pts, max_sources=4)
    two = select_sources(ref, [*live, *survey], pts, max_sources=4, min_live=2)
    assert {c.view.name for c in two} >= {"live0", "live1"}
    # The other places go to the best of the rest, in rank order, best first overall.
    rest = [c.view.name for c in plain if not c.view.live][:2]
    assert [c.view.name for c in two if not c.view.live] == rest
    assert [c.score for c in two] == sorted((c.score for c in two), reverse=True)
    # No live view qualifying: the same choice as without the rule.
    assert [c.view.name for c in select_sources(ref, survey, pts, max_sources=4, min_live=2)] == \
        [c.view.name for c in select_sources(ref, survey, pts, max_sources=4)]


def test_where_the_survey_disagrees_one_live_view_is_the_evidence_there_is():
    """The box is seen by one live source only: the survey images, which have not seen it, cannot be its
    second vote, so where none of them agrees one live source at NCC >= changed_min_ncc keeps the depth."""
    ref, gt = _view((0.0, -10.0, 18.0), boxes=[NEW_BOX], name="ref")
    live = _view((4.0, -9.0, 18.5), boxes=[NEW_BOX], name="live")[0]
    survey = [_view(c, live=False, name=f"survey{i}")[0] for i, c in enumerate(SURVEY[:3])]
    sweep = SweepParams(n_planes=96, horizontal_planes=0)
    rgb = np.zeros((*ref.image.shape, 3), np.uint8)
    two_votes = densify_view(ref, rgb, [live, *survey], _ground_points(), DenseParams(sweep=sweep))
    assert two_votes.depth is not None
    # Each point's fusion weight: the edge band's depths a quarter (DenseParams.edge_weight), the rest 1.
    assert len(two_votes.weight) == two_votes.n and set(np.unique(two_votes.weight)) == {0.25, 1.0}
    assert int((two_votes.weight < 1).sum()) == int(two_votes.depth.edge.sum())
    off = SweepParams(**{**sweep.__dict__, "changed_min_ncc": 0.0})
    strict = densify_view(ref, rgb, [live, *survey], _ground_points(), DenseParams(sweep=off))
    box_px = int((np.abs(gt - render(K(), ref.R, ref.t)[1]) > 0.1).sum())
    right_strict, _ = _in_box_face(ref, strict.depth.depth, gt)
    right, wrong = _in_box_face(ref, two_votes.depth.depth, gt)
    assert right_strict < 0.05 * box_px, (right_strict, box_px)
    assert right > 0.3 * box_px and wrong < 0.05 * right, (right, wrong, box_px)
