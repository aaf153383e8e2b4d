"""The horizontal planes reach the highest surface in view: a roof is a small share of the survey points."""

from __future__ import annotations

import numpy as np

from edgeagent.densify import SweepParams, View, plane_sweep
from edgeagent.densify.cloud import MAX_HORIZONTAL_PLANES_FACTOR, DenseParams, densify_view, sweep_heights
from edgeagent.densify.views import MIN_SURFACE_POINTS, depth_range, height_range
from tests.densify.scene import K, look_at, render

#: A cabin 6 m tall, its roof seen at a grazing angle (about 7 degrees) from cameras 8.3-8.7 m up.
CABIN = ((-4.0, 16.0, 0.0), (4.0, 26.0, 6.0))
TARGET = (0.0, 30.0, 2.0)


def _view(centre, name=""):
    R, t = look_at(centre, TARGET)
    img, depth, _ = render(K(), R, t, [CABIN])
    return View(img, K(), R, t, name=name), depth


def _survey_points(roof_points: int = 30, roof_z: float = 6.0) -> np.ndarray:
    """6 400 ground points and ``roof_points`` on a roof at ``roof_z`` (0.5 %: under the 99th percentile's 1 %)."""
    x, y = np.meshgrid(np.linspace(-20.0, 20.0, 80), np.linspace(0.0, 60.0, 80))
    ground = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1)
    rng = np.random.default_rng(0)
    roof = np.c_[rng.uniform(-3.5, 3.5, roof_points), rng.uniform(16.5, 25.5, roof_points), np.full(roof_points, roof_z)]
    return np.vstack([ground, roof])


def test_the_range_reaches_a_roof_the_upper_percentile_leaves_out():
    ref, _ = _view((0.0, -4.0, 8.5))
    pts = _survey_points()
    assert height_range(ref, pts) == (-1.0, 1.0)  # the 99th percentile: the ground
    assert height_range(ref, pts, up_to_top=True) == (-1.0, 7.0)
    # Fewer roof points than a surface needs: no surface there, the range stays the ground's.
    assert height_range(ref, _survey_points(MIN_SURFACE_POINTS - 1), up_to_top=True) == (-1.0, 1.0)


def test_the_planes_keep_their_step_up_to_the_cap():
    ref, _ = _view((0.0, -4.0, 8.5))
    pts = _survey_points()
    heights, sweep = sweep_heights(ref, _survey_points(roof_z=1.5), SweepParams(horizontal_planes=200))
    assert heights == (-1.0, 2.5)
    assert sweep.horizontal_planes == 350  # 3.5 m at the ground's 2 / 199 m step, both ends included
    heights, capped = sweep_heights(ref, pts, SweepParams(horizontal_planes=48))
    assert heights == (-1.0, 7.0) and capped.horizontal_planes == int(MAX_HORIZONTAL_PLANES_FACTOR * 48)
    # Nothing above the ground: the range and the sweep as they were.
    flat = pts[pts[:, 2] == 0.0]
    assert sweep_heights(ref, flat, SweepParams()) == ((-1.0, 1.0), SweepParams())


def test_a_roof_seen_at_a_grazing_angle_gets_its_depths():
    ref, gt = _view((0.0, -4.0, 8.5), "ref")
    sources = [_view((-2.5, -3.0, 8.7), "a")[0], _view((2.5, -3.5, 8.3), "b")[0]]
    pts = _survey_points()
    v, u = np.nonzero(gt > 0)
    rays = np.stack([(u - ref.K[0, 2]) / ref.K[0, 0], (v - ref.K[1, 2]) / ref.K[1, 1], np.ones(len(u))], 1)
    world = (rays * gt[v, u][:, None] - ref.t) @ ref.R
    roof = np.zeros(gt.shape, bool)
    roof[v, u] = np.abs(world[:, 2] - 6.0) < 0.05

    def right(depth: np.ndarray) -> int:
        return int((roof & np.isfinite(depth) & (np.abs(depth - gt) <= 0.03 * gt)).sum())

    sweep = SweepParams(n_planes=96, horizontal_planes=48)
    lo, hi = depth_range(ref, pts)
    ground_only = plane_sweep(ref, sources, lo, hi, sweep, heights=height_range(ref, pts))
    dense = densify_view(ref, np.zeros((*ref.image.shape, 3), np.uint8), sources, pts,
                         DenseParams(sweep=sweep, min_live=0))
    assert right(dense.depth.depth) > 0.6 * roof.sum() > 3 * right(ground_only.depth), (
        roof.sum(), right(ground_only.depth), right(dense.depth.depth))
