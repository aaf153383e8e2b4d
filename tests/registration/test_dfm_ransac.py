"""2DFM-RANSAC pure parts: scale median, RANSAC Sim3, tie-point lookup, cloud, rejection paths."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.cloudops import crop_aoi, voxel_downsample
from edgeagent.config import RegistrationConfig
from edgeagent.geometry import (
    apply_transform,
    rotation_angle_deg,
    rotation_from_axis_angle,
    sim3_matrix,
    sim3_parts,
)
from edgeagent.pointmap.base import ImageMapping, PairPointmaps
from edgeagent.registration.common import Reject, check_thresholds, pointmap_cloud
from edgeagent.registration.dfm_ransac import (
    TiePointIndex,
    assess_fit,
    estimate_scale,
    lookup_tie_points,
    ransac_sim3,
    register_matches,
)

TRUE = sim3_matrix(7.3, rotation_from_axis_angle([1.0, 2.0, 3.0], 0.7), [10.0, 20.0, 30.0])


def _cloud(n: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    q = rng.uniform(-1, 1, (n, 3)) * [3, 2, 1] + [0, 0, 5]
    return q, apply_transform(TRUE, q), rng


def test_sim3_recovered_with_half_outliers():
    q, p, rng = _cloud(1000)
    out = rng.random(len(q)) < 0.5
    p[out] = rng.uniform(p.min(0), p.max(0), (int(out.sum()), 3))
    s, _, _ = estimate_scale(p, q)
    fit = ransac_sim3(q, p, s, threshold_m=0.3, max_iters=2000, confidence=0.999, seed=0)
    assert np.abs(fit.transform - TRUE).max() < 1e-6
    # Every true inlier found; an outlier can only sneak in by landing within the threshold.
    assert fit.inliers[~out].all()
    assert fit.rmse_m < 1e-6


def test_ransac_is_deterministic_for_a_seed():
    q, p, rng = _cloud(400, seed=3)
    p += rng.normal(0, 0.05, p.shape)
    out = rng.random(len(q)) < 0.4
    p[out] += rng.normal(0, 5, (int(out.sum()), 3))
    a = ransac_sim3(q, p, 7.0, threshold_m=0.2, max_iters=500, confidence=0.99, seed=5)
    b = ransac_sim3(q, p, 7.0, threshold_m=0.2, max_iters=500, confidence=0.99, seed=5)
    assert np.array_equal(a.transform, b.transform) and np.array_equal(a.inliers, b.inliers)
    # The median's 4 % scale error is absorbed by the Sim3 local optimisation.
    assert abs(np.cbrt(np.linalg.det(a.transform[:3, :3])) - 7.3) < 0.05


def test_scale_median_robust_to_outliers():
    q, p, rng = _cloud(600, seed=2)
    out = rng.random(len(q)) < 0.2
    p[out] = rng.uniform(p.min(0), p.max(0), (int(out.sum()), 3)) * 3.0
    s, spread, ratios = estimate_scale(p, q, n_pairs=5000, seed=0)
    assert abs(s - 7.3) / 7.3 < 0.05
    assert spread > 0 and len(ratios) > 4000
    # Without outliers every ratio is the scale: spread 0.
    s0, spread0, _ = estimate_scale(apply_transform(TRUE, q), q)
    assert s0 == pytest.approx(7.3) and spread0 == pytest.approx(0.0, abs=1e-9)


def test_scale_uses_plain_distances_not_squared():
    q = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]] * 5) + np.arange(20)[:, None] * 0.01
    s, _, _ = estimate_scale(4.0 * q, q)
    assert s == pytest.approx(4.0)  # squared norms would give 16


def test_collinear_samples_are_rejected():
    t = np.linspace(0, 10, 200)
    q = np.stack([t, 2 * t, 0 * t], 1)
    p = apply_transform(TRUE, q)
    with pytest.raises(Reject, match="degenerate"):
        ransac_sim3(q, p, 7.3, threshold_m=0.1, max_iters=200, confidence=0.99)


def test_tie_point_lookup_across_resize_and_crop():
    # Original survey image 1600x1200 -> resized by 0.32 to 512x384 -> centre crop 32 px off the left.
    mapping = ImageMapping(orig_w=1600, orig_h=1200, net_w=448, net_h=384, scale=0.32, crop_x=32, crop_y=0)
    rng = np.random.default_rng(0)
    xy = rng.uniform([200, 50], [1500, 1150], (300, 2))
    xyz = rng.normal(size=(300, 3))
    index = TiePointIndex.build("a.jpg", xy, xyz)
    uv = mapping.to_network(xy[:50]) + rng.uniform(-0.3, 0.3, (50, 2))  # within ~1 original px
    idx, got = lookup_tie_points(uv, (mapping,), index, radius_px=4.0)
    assert np.array_equal(idx, np.arange(50))
    assert np.allclose(got, xyz[:50])
    # A pixel far from every tie point finds none; so does an image without tie points.
    far = mapping.to_network(np.array([[5.0, 5.0]]))
    assert lookup_tie_points(far, (mapping,), index, 4.0)[0][0] == -1
    empty = TiePointIndex.build("b.jpg", np.zeros((0, 2)), np.zeros((0, 3)))
    assert (lookup_tie_points(uv, (mapping,), empty, 4.0)[0] == -1).all()


def test_tie_point_lookup_through_two_mappings():
    # Bundle's network image (long side 512) handed to a 224 model (centre square crop).
    bundle_map = ImageMapping(orig_w=1600, orig_h=1200, net_w=512, net_h=384, scale=0.32)
    model_map = ImageMapping(orig_w=512, orig_h=384, net_w=224, net_h=224, scale=224 / 384, crop_x=37)
    xy = np.array([[800.0, 600.0], [700.0, 300.0]])
    index = TiePointIndex.build("a.jpg", xy, np.eye(3)[:2])
    uv = model_map.to_network(bundle_map.to_network(xy))
    idx, _ = lookup_tie_points(uv, (model_map, bundle_map), index, radius_px=1.0)
    assert idx.tolist() == [0, 1]


def test_voxel_downsample_and_crop():
    xyz = np.array([[0.01, 0.01, 0.01], [0.02, 0.03, 0.04], [1.0, 1.0, 1.0]])
    rgb = np.array([[0, 0, 0], [100, 100, 100], [255, 0, 0]], np.uint8)
    v, c = voxel_downsample(xyz, rgb, 0.1)
    assert len(v) == 2 and v.dtype == np.float32 and c.dtype == np.uint8
    i = int(np.argmin(v[:, 0]))
    assert np.allclose(v[i], [0.015, 0.02, 0.025]) and c[i].tolist() == [50, 50, 50]
    assert crop_aoi(xyz, (0.0, 0.0, 0.5, 0.5)).tolist() == [True, True, False]
    assert crop_aoi(xyz, ()).all()


def _pair(h: int = 48, w: int = 64, scale: float = 0.25) -> tuple[PairPointmaps, np.ndarray]:
    """A planar-ish scene seen by the frame camera; the survey pointmap is the same (identity match)."""
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    z = 8.0 + 0.05 * uu + 0.02 * vv + np.sin(uu / 5.0)
    # A pinhole camera of focal 50 network pixels, its principal point at the image centre.
    pts = np.stack([(uu - (w - 1) / 2) / 50 * z, (vv - (h - 1) / 2) / 50 * z, z], -1) * scale
    conf = np.full((h, w), 5.0, np.float32)
    m = ImageMapping(orig_w=w * 2, orig_h=h * 2, net_w=w, net_h=h, scale=0.5)
    pair = PairPointmaps(pts.astype(np.float32), pts.astype(np.float32), conf, conf.copy(), m, m, source="test")
    return pair, np.stack([uu.ravel(), vv.ravel()], 1)


def test_register_matches_end_to_end_and_cloud():
    pair, uv = _pair()
    truth = sim3_matrix(1 / 0.25, rotation_from_axis_angle([0, 0, 1], 0.3), [5.0, -2.0, 30.0])
    # Tie points: every 4th pixel of the (2x) survey original, with its true site position.
    sel = np.arange(0, len(uv), 4)
    xy_orig = pair.survey_map.to_original(uv[sel])
    xyz = apply_transform(truth, pair.pts_frame.reshape(-1, 3)[sel].astype(np.float64))
    index = TiePointIndex.build("s.jpg", xy_orig, xyz)
    reg = RegistrationConfig(conf_threshold=1.0, ransac_threshold_m=0.1, voxel_m=0.2, min_inliers=20)
    frame = np.full((96, 128, 3), 77, np.uint8)
    res = register_matches(pair, uv, uv, index, reg, frame_rgb=frame, aoi=(-100, -100, 100, 100), survey_name="s.jpg")
    assert res.ok, res.reason
    assert np.abs(res.world_from_camera - truth).max() < 1e-4
    assert np.allclose(res.camera_centre, truth[:3, 3], atol=1e-4)
    assert res.n_pairs == len(sel) and res.n_inliers == len(sel) and res.inlier_ratio == 1.0
    assert res.scale == pytest.approx(4.0, rel=1e-6) and res.scale_spread < 1e-6
    assert 0 < len(res.cloud_xyz) <= reg.max_points and (res.cloud_rgb == 77).all()
    assert {"tie_lookup", "scale", "ransac", "cloud"} <= set(res.timings_ms)
    # Cloud points lie on the transformed pointmap (voxel means are within a voxel of it).
    gt = apply_transform(truth, pair.pts_frame.reshape(-1, 3).astype(np.float64))
    from scipy.spatial import cKDTree

    d, _ = cKDTree(gt).query(res.cloud_xyz)
    assert d.max() < 0.2


def test_the_points_beyond_the_aoi_come_back_as_sight_points_and_only_when_asked():
    pair, uv = _pair()
    truth = sim3_matrix(1 / 0.25, rotation_from_axis_angle([0, 0, 1], 0.3), [5.0, -2.0, 30.0])
    sel = np.arange(0, len(uv), 4)
    xyz = apply_transform(truth, pair.pts_frame.reshape(-1, 3)[sel].astype(np.float64))
    index = TiePointIndex.build("s.jpg", pair.survey_map.to_original(uv[sel]), xyz)
    gt = apply_transform(truth, pair.pts_frame.reshape(-1, 3).astype(np.float64))
    x_mid = float(np.median(gt[:, 0]))
    aoi = (x_mid, -1000.0, 1000.0, 1000.0)  # about half the frame's points lie beyond it
    for n in (0, 50_000):
        reg = RegistrationConfig(conf_threshold=1.0, ransac_threshold_m=0.1, voxel_m=0.2, min_inliers=20,
                                 sight_max_points=n)
        res = register_matches(pair, uv, uv, index, reg, aoi=aoi, survey_name="s.jpg")
        assert res.ok, res.reason
        assert (res.cloud_xyz[:, 0] >= x_mid).all()
        if n == 0:
            assert len(res.sight_xyz) == 0
            continue
        assert len(res.sight_xyz) > 0.3 * len(res.cloud_xyz) and (res.sight_xyz[:, 0] < x_mid).all()
        from scipy.spatial import cKDTree

        assert cKDTree(gt).query(res.sight_xyz)[0].max() < 0.2  # on the frame's own surface


def test_point_cap_and_aoi_crop_in_cloud():
    pair, _ = _pair()
    xyz, rgb = pointmap_cloud(pair.pts_frame, pair.conf_frame, 1.0, None, pair.frame_map, np.eye(4),
                              aoi=(-0.5, -0.5, 0.5, 0.5), voxel_m=0.01, max_points=100)
    assert len(xyz) == 100 and (np.abs(xyz[:, :2]) <= 0.5).all() and (rgb == 128).all()


@pytest.mark.parametrize(
    ("case", "reason"),
    [
        ("nan", "NaN/inf"),
        ("no_matches", "no pixel matches"),
        ("no_ties", "has no tie points"),
        ("few_pairs", "too few 3D-3D pairs"),
        ("rmse", "residual RMSE"),
        ("spread", "scale spread"),
    ],
)
def test_rejection_paths(case, reason):
    pair, uv = _pair()
    sel = np.arange(0, len(uv), 4)
    truth = sim3_matrix(4.0, np.eye(3), [0, 0, 0])
    xyz = apply_transform(truth, pair.pts_frame.reshape(-1, 3)[sel].astype(np.float64))
    index = TiePointIndex.build("s.jpg", pair.survey_map.to_original(uv[sel]), xyz)
    reg = RegistrationConfig(conf_threshold=1.0, ransac_threshold_m=0.1, min_inliers=20)
    if case == "nan":
        bad = pair.pts_frame.copy()
        bad[3, 3] = np.nan
        pair = PairPointmaps(bad, pair.pts_survey, pair.conf_frame, pair.conf_survey, pair.frame_map,
                             pair.survey_map, "test")
    elif case == "no_matches":
        uv = np.zeros((0, 2))
    elif case == "no_ties":
        index = TiePointIndex.build("s.jpg", np.zeros((0, 2)), np.zeros((0, 3)))
    elif case == "few_pairs":
        reg = RegistrationConfig(conf_threshold=1.0, min_inliers=10_000)
    elif case == "rmse":
        index = TiePointIndex.build("s.jpg", index.xy, xyz + np.random.default_rng(0).normal(0, 0.06, xyz.shape))
        reg = RegistrationConfig(conf_threshold=1.0, ransac_threshold_m=0.3, min_inliers=20, max_inlier_rmse_m=0.02,
                                 max_inlier_rmse_rel=0.0, pose_refine="none")
    elif case == "spread":
        warped = xyz * (1 + 0.8 * (xyz[:, :1] - xyz[:, 0].min()) / np.ptp(xyz[:, 0]))
        index = TiePointIndex.build("s.jpg", index.xy, warped)
        reg = RegistrationConfig(conf_threshold=1.0, ransac_threshold_m=20.0, min_inliers=20,
                                 max_inlier_rmse_m=100.0, max_scale_spread=0.05)
    res = register_matches(pair, uv, uv, index, reg, survey_name="s.jpg")
    assert res.status == "rejected" and reason in res.reason, res.reason
    assert res.world_from_camera is None and len(res.cloud_xyz) == 0



def test_sim3_recovered_at_60_percent_outliers_with_the_median_25_percent_off():
    # Camera-like cloud (the local frame's origin is the camera): 40 % inliers with noise, 60 % gross.
    rng = np.random.default_rng(11)
    n = 1500
    q = rng.uniform(-1, 1, (n, 3)) * [3, 2, 1] + [0, 0, 6]
    p = apply_transform(TRUE, q) + rng.normal(0, 0.03, (n, 3))
    out = rng.random(n) < 0.6
    p[out] = rng.uniform(p.min(0), p.max(0), (int(out.sum()), 3))
    s_med, _, _ = estimate_scale(p, q, seed=0)
    scale_in = 7.3 * 1.25  # the median 25 % off: the scale gate of the median-scale samples empties
    fit = ransac_sim3(q, p, scale_in, threshold_m=0.1, max_iters=2000, confidence=0.999, seed=0, min_consensus=30)
    s, r, t = sim3_parts(fit.transform)
    assert fit.mode == "sim3-minimal"
    assert s == pytest.approx(7.3, rel=2e-3)
    assert rotation_angle_deg(r, TRUE[:3, :3] / 7.3) < 0.05
    assert np.linalg.norm(t - TRUE[:3, 3]) < 0.05
    # The consensus is the inliers: (almost) all of them, few outliers that happen to land within 0.1 m.
    assert fit.inliers[~out].mean() > 0.95 and fit.inliers[out].mean() < 0.01
    # The median itself is closer here: it is the 25 % error given to RANSAC that empties the gate of
    # consistent triangles; the median-scale samples alone find no consensus of min_consensus.
    assert abs(s_med / 7.3 - 1) < 0.25
    try:
        alone = ransac_sim3(q, p, scale_in, threshold_m=0.1, max_iters=2000, confidence=0.999, seed=0,
                            min_consensus=30, modes=("median-scale",))
        assert alone.n_inliers < 30 or np.linalg.norm(alone.transform[:3, 3] - TRUE[:3, 3]) > 1.0
    except Reject as exc:
        assert "degenerate" in str(exc)


def test_rmse_acceptance_rejects_a_misregistered_frame():
    # A pointmap pair registered correctly passes; the same pairs under a transform turned 2.5 deg about
    # the cloud's centre, which keeps enough pairs within the RANSAC distance (those near the centre) to
    # pass the inlier counts, fail the residual RMSE.
    rng = np.random.default_rng(5)
    n = 800
    q = rng.uniform(-1, 1, (n, 3)) * [6, 3, 2] + [0, 0, 8]
    truth = sim3_matrix(5.0, rotation_from_axis_angle([0.2, 1.0, 0.1], 0.4), [30.0, -5.0, 12.0])
    p = apply_transform(truth, q) + rng.normal(0, 0.1, (n, 3))
    reg = RegistrationConfig(ransac_threshold_m=0.3, ransac_threshold_rel=0.0, max_inlier_rmse_m=0.5,
                             max_inlier_rmse_rel=0.0, min_inliers=30, min_inlier_ratio=0.05)
    good = assess_fit(q, p, truth, reg)
    assert good["rmse_m"] < 0.25 and good["pairs"] == n
    turn = rotation_from_axis_angle([0.3, 0.2, 1.0], np.radians(2.5))
    centre = p.mean(0)
    wrong = sim3_matrix(5.0, turn @ truth[:3, :3] / 5.0, turn @ (truth[:3, 3] - centre) + centre)
    bad = assess_fit(q, p, wrong, reg)
    res2 = ((apply_transform(wrong, q) - p) ** 2).sum(1)
    n_inl = int((res2 <= 0.3**2).sum())
    assert n_inl >= 30 and n_inl / n >= 0.05  # the inlier tests alone would accept it
    assert bad["rmse_m"] > reg.max_inlier_rmse_m
    reason = check_thresholds(n_inl, n_inl / n, bad["rmse_m"], 0.0, reg, rmse_limit_m=bad["limit_m"])
    assert reason.startswith("residual RMSE")
    # The old statistic (RMSE over the inliers at the RANSAC distance) cannot fail: it is at most 0.3 m.
    assert np.sqrt(res2[res2 <= 0.3**2].mean()) <= 0.3 < reg.max_inlier_rmse_m


def test_register_matches_stores_the_true_reason_when_most_pairs_are_outliers():
    # 65 % of the tie points wrong: the median-of-ratios spread over all pairs is wide, but the frame has a
    # consensus; it must be registered (the spread is re-estimated on the inliers), not rejected for it.
    pair, uv = _pair()
    truth = sim3_matrix(1 / 0.25, rotation_from_axis_angle([0, 0, 1], 0.3), [5.0, -2.0, 30.0])
    sel = np.arange(0, len(uv), 4)
    xyz = apply_transform(truth, pair.pts_frame.reshape(-1, 3)[sel].astype(np.float64))
    rng = np.random.default_rng(2)
    out = rng.random(len(sel)) < 0.65
    xyz[out] = rng.uniform(xyz.min(0) - 5, xyz.max(0) + 5, (int(out.sum()), 3))
    index = TiePointIndex.build("s.jpg", pair.survey_map.to_original(uv[sel]), xyz)
    reg = RegistrationConfig(conf_threshold=1.0, ransac_threshold_m=0.1, ransac_threshold_rel=0.0,
                             max_inlier_rmse_m=0.25, voxel_m=0.2, min_inliers=20, min_inlier_ratio=0.2)
    res = register_matches(pair, uv, uv, index, reg, aoi=(-100, -100, 100, 100), survey_name="s.jpg")
    assert res.ok, res.reason
    assert res.extras["scale_spread_all"] > reg.max_scale_spread  # the all-pairs spread would have rejected it
    assert res.scale_spread < 1e-6 and np.abs(res.world_from_camera - truth).max() < 1e-3
