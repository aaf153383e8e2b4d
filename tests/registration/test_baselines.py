"""Open3D baselines (benchmark only): the paper's ICP start and a converging ICP on a box scene."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.geometry import (
    apply_transform,
    invert_transform,
    rotation_angle_deg,
    rotation_from_axis_angle,
    sim3_matrix,
)
from edgeagent.registration.baselines import GLOBAL_VOXEL_M, perturbed_init, run_baseline


def _scene(n: int, rng: np.random.Generator) -> np.ndarray:
    """Ground plus four boxes (metres): enough structure for ICP to lock on."""
    g = rng.uniform([0, 0], [30, 20], (n, 2))
    pts = [np.c_[g, 0.05 * np.sin(g[:, 0])]]
    for cx, cy, h in [(5, 5, 3), (15, 8, 6), (22, 14, 4), (10, 15, 2)]:
        u = rng.uniform(0, 1, (n // 4, 3))
        box = np.c_[cx + 4 * u[:, 0], cy + 3 * u[:, 1], h * u[:, 2]]
        face = rng.integers(0, 5, len(box))
        box[face == 0, 0], box[face == 1, 0] = cx, cx + 4
        box[face == 2, 1], box[face == 3, 1] = cy, cy + 3
        box[face == 4, 2] = h
        pts.append(box)
    return np.concatenate(pts)


def test_perturbed_init_is_the_papers_offset():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(100, 3))
    gt = sim3_matrix(1.0, rotation_from_axis_angle([1, 0, 0], 0.4), [100.0, 200.0, 30.0])
    init = perturbed_init(gt, src)
    delta = init @ invert_transform(gt)
    assert abs(rotation_angle_deg(delta[:3, :3]) - 5.0) < 1e-9
    centroid = apply_transform(gt, src).mean(0)
    assert np.allclose(apply_transform(delta, centroid[None])[0] - centroid, [1.0, 1.0, 1.0])


def test_icp_point_to_plane_converges_from_the_offset():
    rng = np.random.default_rng(0)
    tgt = _scene(6000, rng)
    gt = sim3_matrix(1.0, rotation_from_axis_angle([0.3, 1, 0.2], 1.0), [3.0, -4.0, 20.0])
    src = apply_transform(invert_transform(gt), _scene(6000, rng))
    m, seconds = run_baseline("icp-p2l-0.25", src, tgt, gt)
    d = m @ invert_transform(gt)
    assert np.linalg.norm(d[:3, 3]) < 0.1 and rotation_angle_deg(d[:3, :3]) < 0.5
    assert seconds > 0


@pytest.mark.parametrize("method", ["fpfh-ransac", "fgr"])
def test_global_baselines_recover_a_known_transform_on_the_easy_case(method):
    """The same dense cloud moved by a known Sim3 (the true scale given back), normals oriented towards one
    physical viewpoint in each frame: FPFH-RANSAC and FGR find the transform to well within their 0.25 m
    voxel (a coarse alignment; it is ICP's job to refine). With Open3D's unoriented normals both failed
    here by metres to 180 degrees, which is why the baselines orient them. The bounds: one voxel RMS over
    the cloud and 1.5 deg (Open3D runs its RANSAC threads in parallel, so the result is not the same on
    every machine: 0.08-0.12 m and 0.4-0.8 deg were seen), far below the metres the site gives them."""
    rng = np.random.default_rng(3)
    tgt = _scene(40_000, rng)
    s, r, t = 0.37, rotation_from_axis_angle([0.2, -0.4, 1.0], 2.1), np.array([120.0, -35.0, 8.0])
    site_from_src = sim3_matrix(s, r, t)
    src = apply_transform(invert_transform(site_from_src), tgt) * s  # the same points, at the true scale
    gt = sim3_matrix(1.0, r, t)  # rigid once the scale is given
    view = np.array([[15.0, 10.0, 40.0]])  # a sensor above the scene, in each cloud's own coordinates
    for seed in (0, 1):
        m, seconds = run_baseline(method, src, tgt, np.full((4, 4), np.nan), seed=seed,
                                  source_views=apply_transform(invert_transform(gt), view), target_views=view)
        d = m @ invert_transform(gt)
        moved = np.linalg.norm(apply_transform(d, tgt) - tgt, axis=1)
        assert np.sqrt(np.mean(moved**2)) < GLOBAL_VOXEL_M, (seed, d)
        assert rotation_angle_deg(d[:3, :3]) < 1.5
        assert seconds > 0
