"""2DFM-RANSAC placed on pnp's pose: the network's focal error leaves the cloud, a disagreeing pose is declined."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial import cKDTree

from edgeagent.config import RegistrationConfig
from edgeagent.geometry import apply_transform, rotation_from_axis_angle, sim3_matrix
from edgeagent.pointmap.base import ImageMapping, PairPointmaps
from edgeagent.registration.dfm_ransac import TiePointIndex, register_matches, registered_pointmap
from edgeagent.registration.pose_fusion import network_focal, pose_camera, ray_pointmap
from edgeagent.registration.result import RegistrationResult
from edgeagent.registration.self_calibration import Intrinsics, normalise

H, W, F_NET = 48, 64, 50.0  # network pixels; the original frame is twice the size (focal 100 px)
CX, CY = (W - 1) / 2, (H - 1) / 2
SCALE = 0.25  # network units per metre
TRUTH = sim3_matrix(1 / SCALE, rotation_from_axis_angle([0.2, 1.0, 0.3], 0.4), [5.0, -2.0, 30.0])


def _true_camera_points() -> np.ndarray:
    """The scene in the frame camera's coordinates (network units): a bumpy surface 8-12 m away."""
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    z = 8.0 + 0.05 * uu + 0.02 * vv + np.sin(uu / 5.0)
    return np.stack([(uu - CX) / F_NET * z, (vv - CY) / F_NET * z, z], -1) * SCALE


def _pair_with_focal_error(focal_error: float) -> tuple[PairPointmaps, np.ndarray, TiePointIndex]:
    true_pts = _true_camera_points()
    net = true_pts.copy()
    net[..., :2] /= 1.0 + focal_error  # the network's implied focal is f (1 + e): lateral coordinates shrink
    conf = np.full((H, W), 5.0, np.float32)
    m = ImageMapping(orig_w=2 * W, orig_h=2 * H, net_w=W, net_h=H, scale=0.5)
    pair = PairPointmaps(net.astype(np.float32), net.astype(np.float32), conf, conf.copy(), m, m, source="test")
    vv, uu = np.mgrid[0:H, 0:W]
    uv = np.stack([uu.ravel(), vv.ravel()], 1).astype(np.float64)
    sel = np.arange(0, len(uv), 3)
    xyz = apply_transform(TRUTH, true_pts.reshape(-1, 3)[sel])
    return pair, uv, TiePointIndex.build("s.jpg", m.to_original(uv[sel]), xyz)


def _pnp_result(centre: np.ndarray, rotation: np.ndarray, focal_px: float = 2 * F_NET) -> RegistrationResult:
    wfc = np.eye(4)
    wfc[:3, :3], wfc[:3, 3] = rotation, centre
    return RegistrationResult(status="ok", method="pnp", world_from_camera=wfc, camera_centre=centre,
                              camera_rotation=rotation, n_inliers=400, inlier_ratio=0.8, inlier_rmse_m=0.01,
                              extras={"focal_px": focal_px})


def _reg(**kw) -> RegistrationConfig:
    return RegistrationConfig(conf_threshold=1.0, ransac_threshold_m=0.05, ransac_threshold_rel=0.0,
                              max_inlier_rmse_m=0.1, max_inlier_rmse_rel=0.0, voxel_m=0.001, min_inliers=20,
                              min_inlier_ratio=0.05, cloud_filter="none", **kw)


def _cloud_error(res: RegistrationResult) -> float:
    truth = apply_transform(TRUTH, _true_camera_points().reshape(-1, 3))
    d, _ = cKDTree(truth).query(res.cloud_xyz)
    return float(np.median(d))


MAPPING = ImageMapping(orig_w=2 * W, orig_h=2 * H, net_w=W, net_h=H, scale=0.5)
#: A wide-angle lens (CCTV barrel distortion) with its principal point off the centre (original pixels).
WIDE = Intrinsics(2 * W, 2 * H, 2 * F_NET, W - 0.5 + 3.0, H - 0.5 - 2.0, k1=-0.25, k2=0.05)


def _lens_camera_points(camera: Intrinsics) -> np.ndarray:
    """The bumpy surface seen through ``camera``: each network pixel's point on its undistorted ray."""
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    z = 8.0 + 0.05 * uu + 0.02 * vv + np.sin(uu / 5.0)
    ab = normalise(camera, MAPPING.to_original(np.stack([uu.ravel(), vv.ravel()], 1))).reshape(H, W, 2)
    return np.concatenate([ab * z[..., None], z[..., None]], -1) * SCALE


def test_ray_pointmap_rebuilds_a_pinhole_pointmap_from_its_depths():
    pts = _true_camera_points().astype(np.float32)
    garbled = pts.copy()
    garbled[..., :2] *= 1.07
    pinhole = Intrinsics(2 * W, 2 * H, 2 * F_NET, W - 0.5, H - 0.5)
    assert np.abs(ray_pointmap(garbled, pinhole, MAPPING) - pts).max() < 1e-5


def test_ray_pointmap_follows_the_lens_principal_point_and_distortion():
    truth = _lens_camera_points(WIDE)
    garbled = truth.astype(np.float32)
    garbled[..., :2] *= 1.07
    placed = ray_pointmap(garbled, WIDE, MAPPING)
    assert np.abs(placed - truth).max() < 1e-4
    # The same depths on a pinhole at the centre (what was done before): the corners bend by decimetres.
    pinhole = ray_pointmap(garbled, Intrinsics(2 * W, 2 * H, 2 * F_NET, W - 0.5, H - 0.5), MAPPING)
    assert np.linalg.norm(pinhole - truth, axis=-1).max() / SCALE > 0.5


def test_ray_pointmap_leaves_the_pixels_past_the_lens_fold_empty():
    # k1 = -0.5: the image radius stops growing at 0.54 (focal units), inside this frame's corners (0.8).
    folded = Intrinsics(2 * W, 2 * H, 2 * F_NET, W - 0.5, H - 0.5, k1=-0.5)
    out = ray_pointmap(_true_camera_points().astype(np.float32), folded, MAPPING)
    bad = ~np.isfinite(out).all(-1)
    assert bad[0, 0] and bad[-1, -1] and not bad[H // 2, W // 2]
    assert 0 < bad.mean() < 0.5


def test_pose_camera_reads_pnp_intrinsics():
    per_frame = _pnp_result(np.zeros(3), np.eye(3))
    per_frame.extras["intrinsics"] = {"model": "per-frame focal", "k1": -0.03}
    cam = pose_camera(per_frame, MAPPING)
    assert (cam.focal_px, cam.cx, cam.cy, cam.k1, cam.k2) == (2 * F_NET, W - 0.5, H - 0.5, -0.03, 0.0)
    fitted = _pnp_result(np.zeros(3), np.eye(3), focal_px=WIDE.focal_px)
    fitted.extras["intrinsics"] = {"model": "self-calibrated", "generation": 2, "cx": WIDE.cx, "cy": WIDE.cy,
                                   "k1": WIDE.k1, "k2": WIDE.k2}
    cam = pose_camera(fitted, MAPPING)
    assert (cam.cx, cam.cy, cam.k1, cam.k2) == (WIDE.cx, WIDE.cy, WIDE.k1, WIDE.k2)


def test_a_self_calibrated_wide_lens_places_the_cloud_on_its_own_rays():
    truth = _lens_camera_points(WIDE)
    net = truth.astype(np.float32)
    net[..., :2] /= 1.04  # the network's own focal error
    conf = np.full((H, W), 5.0, np.float32)
    pair = PairPointmaps(net, net.copy(), conf, conf.copy(), MAPPING, MAPPING, source="test")
    vv, uu = np.mgrid[0:H, 0:W]
    uv = np.stack([uu.ravel(), vv.ravel()], 1).astype(np.float64)
    sel = np.arange(0, len(uv), 3)
    world = apply_transform(TRUTH, truth.reshape(-1, 3))
    index = TiePointIndex.build("s.jpg", MAPPING.to_original(uv[sel]), world[sel])
    centre, rot = TRUTH[:3, 3].copy(), TRUTH[:3, :3] * SCALE

    def cloud_error(intrinsics: dict | None) -> tuple[float, RegistrationResult]:
        prior = _pnp_result(centre, rot)
        if intrinsics is not None:
            prior.extras["intrinsics"] = intrinsics
        res = register_matches(pair, uv, uv, index, dataclasses.replace(_reg(pose_refine="pnp"), ransac_threshold_m=1.0),
                               aoi=(), survey_name="s.jpg", pose_prior=prior)
        assert res.ok and res.gate == "pnp", res.reason
        return float(np.median(cKDTree(world).query(res.cloud_xyz)[0])), res

    lens = {"model": "self-calibrated", "generation": 2, "cx": WIDE.cx, "cy": WIDE.cy, "k1": WIDE.k1, "k2": WIDE.k2}
    on_lens, res = cloud_error(lens)
    on_pinhole, _ = cloud_error(None)
    assert on_lens < 1e-3 and on_pinhole > 0.05
    assert res.extras["pose_refine"]["k1"] == WIDE.k1 and res.extras["pose_refine"]["principal_px"] == [WIDE.cx, WIDE.cy]
    assert np.abs(registered_pointmap(pair, res) - truth).max() < 1e-4


def test_network_focal_reads_the_focal_a_pointmap_implies():
    pair, uv, _ = _pair_with_focal_error(0.04)
    q = pair.pts_frame.reshape(-1, 3).astype(np.float64)
    assert network_focal(uv, q, pair.frame_map) == pytest.approx(2 * F_NET * 1.04, rel=1e-4)


def test_pnp_pose_removes_the_network_focal_error_from_pose_and_cloud():
    pair, uv, index = _pair_with_focal_error(0.04)
    centre, rot = TRUTH[:3, 3].copy(), TRUTH[:3, :3] * SCALE
    sim3_only = register_matches(pair, uv, uv, index, _reg(pose_refine="none"), aoi=(), survey_name="s.jpg")
    fused = register_matches(pair, uv, uv, index, _reg(pose_refine="pnp"), aoi=(), survey_name="s.jpg",
                             pose_prior=_pnp_result(centre, rot))
    assert sim3_only.ok and fused.ok, (sim3_only.reason, fused.reason)
    # The Sim3 cannot absorb a 4 % focal error: its camera and cloud are off; on pnp's pose both are right.
    assert np.linalg.norm(sim3_only.camera_centre - centre) > 0.05
    assert np.allclose(fused.camera_centre, centre) and np.allclose(fused.camera_rotation, rot)
    assert fused.scale == pytest.approx(1 / SCALE, rel=1e-6) and fused.scale_spread < 1e-6
    assert _cloud_error(fused) < 1e-3 < 0.02 < _cloud_error(sim3_only)
    ext = fused.extras["pose_refine"]
    assert ext["source"] == "pnp" and ext["focal_px"] == 2 * F_NET
    assert ext["network_focal_px"] == pytest.approx(2 * F_NET * 1.04, rel=1e-3)
    assert fused.extras["sim3"]["n_inliers"] > 0 and fused.n_inliers == 400  # pnp's figures, the Sim3's in extras
    assert np.abs(registered_pointmap(pair, fused) - _true_camera_points()).max() < 1e-5


def test_a_pnp_pose_that_disagrees_with_the_sim3_is_declined_with_the_reason():
    pair, uv, index = _pair_with_focal_error(0.0)
    far = TRUTH[:3, 3] + np.array([4.0, 0.0, 0.0])  # about 40 % of the ~10 m range away
    res = register_matches(pair, uv, uv, index, _reg(pose_refine="pnp"), aoi=(), survey_name="s.jpg",
                           pose_prior=_pnp_result(far, TRUTH[:3, :3] * SCALE))
    assert res.ok
    assert "from the Sim3's" in res.extras["pose_refine"]["declined"]
    assert np.linalg.norm(res.camera_centre - TRUTH[:3, 3]) < 1e-3  # the Sim3 kept
    assert "sim3" not in res.extras


@pytest.mark.parametrize(
    ("prior", "reason"),
    [
        (None, "pnp was not run"),
        (RegistrationResult(status="rejected", method="pnp", reason="too few inliers: 4 < registration.min_inliers = 30"),
         "pnp rejected: too few inliers"),
    ],
)
def test_without_a_pnp_pose_the_sim3_and_its_checks_stand(prior, reason):
    pair, uv, index = _pair_with_focal_error(0.0)
    res = register_matches(pair, uv, uv, index, _reg(pose_refine="pnp"), aoi=(), survey_name="s.jpg", pose_prior=prior)
    assert res.ok and res.extras["pose_refine"]["declined"].startswith(reason)
    # ... and a Sim3 that fails its own residual check is still rejected for it.
    strict = dataclasses.replace(_reg(pose_refine="pnp"), max_inlier_rmse_m=1e-3)
    noisy = TiePointIndex.build("s.jpg", index.xy, index.xyz + np.random.default_rng(0).normal(0, 0.03, index.xyz.shape))
    res = register_matches(pair, uv, uv, noisy, strict, aoi=(), survey_name="s.jpg", pose_prior=prior)
    assert res.status == "rejected" and "residual RMSE" in res.reason
    assert res.gate == "sim3" and res.sim3_verdict == res.reason


def _pnp_with_pairs(centre: np.ndarray, rotation: np.ndarray, every: int = 5) -> RegistrationResult:
    """pnp's result with its inlier pairs: exact keypoints (original px) of true scene points."""
    m = ImageMapping(orig_w=2 * W, orig_h=2 * H, net_w=W, net_h=H, scale=0.5)
    vv, uu = np.mgrid[0:H, 0:W]
    uv = np.stack([uu.ravel(), vv.ravel()], 1).astype(np.float64)[::every]
    xyz = apply_transform(TRUTH, _true_camera_points().reshape(-1, 3)[::every])
    return dataclasses.replace(_pnp_result(centre, rotation), pose_pairs=(m.to_original(uv), xyz))


def _no_consensus(uv: np.ndarray) -> np.ndarray:
    """Survey pixels shuffled against the frame's: every 3D-3D pair is wrong, the Sim3 finds no consensus."""
    return uv[np.random.default_rng(1).permutation(len(uv))]


def test_without_a_sim3_consensus_pnp_pose_is_placed_by_its_own_pairs():
    pair, uv, index = _pair_with_focal_error(0.04)
    centre, rot = TRUTH[:3, 3].copy(), TRUTH[:3, :3] * SCALE
    alone = register_matches(pair, uv, _no_consensus(uv), index, _reg(pose_refine="none"), aoi=(), survey_name="s.jpg")
    assert alone.status == "rejected" and "too few inliers" in alone.reason
    fused = register_matches(pair, uv, _no_consensus(uv), index, _reg(pose_refine="pnp"), aoi=(),
                             survey_name="s.jpg", pose_prior=_pnp_with_pairs(centre, rot))
    assert fused.ok, fused.reason
    ext = fused.extras["pose_refine"]
    assert ext["gate"] == "pnp" and ext["depth_pairs"] == len(range(0, H * W, 5))
    assert fused.scale == pytest.approx(1 / SCALE, rel=1e-6) and fused.scale_spread < 1e-6
    assert np.allclose(fused.camera_centre, centre) and _cloud_error(fused) < 1e-3
    # The Sim3's own verdict is kept beside it, so the record says what confirmed the pose.
    assert "too few inliers" in fused.extras["sim3"]["would_reject"]
    # ... as its own field (a store column), and the gate that decided the record is pnp's.
    assert fused.gate == "pnp" and fused.sim3_verdict == fused.extras["sim3"]["would_reject"]
    assert alone.gate == "sim3" and alone.sim3_verdict == alone.reason


def test_without_a_sim3_consensus_depths_that_do_not_follow_pnp_are_refused():
    pair, uv, index = _pair_with_focal_error(0.0)
    rng = np.random.default_rng(2)
    garbled = pair.pts_frame * rng.uniform(0.2, 3.0, pair.pts_frame.shape[:2] + (1,)).astype(np.float32)
    bad = dataclasses.replace(pair, pts_frame=garbled)  # confident, and unrelated to the scene's depth
    res = register_matches(bad, uv, _no_consensus(uv), index, _reg(pose_refine="pnp"), aoi=(), survey_name="s.jpg",
                           pose_prior=_pnp_with_pairs(TRUTH[:3, 3].copy(), TRUTH[:3, :3] * SCALE))
    assert res.status == "rejected"
    assert "depth-ratio spread" in res.reason and "max_scale_spread" in res.reason


@pytest.mark.parametrize(
    ("conf", "every", "reason"),
    [
        (5.0, None, "pnp's inlier pairs are not available"),
        (0.5, 5, "fall on confident pixels"),  # every keypoint on a pixel below conf_threshold
        (5.0, 200, "fall on confident pixels"),  # too few pairs (16 < min_inliers = 20)
    ],
)
def test_without_a_sim3_consensus_or_usable_pnp_pairs_the_frame_is_rejected(conf, every, reason):
    pair, uv, index = _pair_with_focal_error(0.0)
    low = dataclasses.replace(pair, conf_frame=np.full((H, W), conf, np.float32))
    centre, rot = TRUTH[:3, 3].copy(), TRUTH[:3, :3] * SCALE
    prior = _pnp_result(centre, rot) if every is None else _pnp_with_pairs(centre, rot, every)
    res = register_matches(low, uv, _no_consensus(uv), index, _reg(pose_refine="pnp"),
                           aoi=(), survey_name="s.jpg", pose_prior=prior)
    assert res.status == "rejected" and "too few inliers" in res.reason
    assert reason in res.extras["pose_refine"]["declined"]
