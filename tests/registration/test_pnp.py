"""pnp on a fabricated bundle (real pycolmap): pose, focal, rejection; DLT triangulation; pose disagreement."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from edgeagent.config import Config, RegistrationConfig
from edgeagent.geometry import rotation_from_axis_angle, sim3_matrix
from edgeagent.registration import register_frame, survey_view
from edgeagent.registration.pnp import Features, pose_disagreement, register_pnp, triangulate_pairs


@pytest.fixture(scope="module")
def fab_bundle(tmp_path_factory):
    from edgeagent.survey.bundle import ReferenceBundle
    from edgeagent.survey.fabricate import fabricate_bundle

    out = tmp_path_factory.mktemp("fab") / "ref"
    fabricate_bundle(out, n_images=4, keypoints_per_image=800, n_points=4000, width=800, height=600,
                     focal=700.0, altitude=30.0, seed=1)
    return ReferenceBundle.load(out)


def _crane_camera(target: np.ndarray, height: float = 25.0) -> tuple[np.ndarray, np.ndarray]:
    """cam_from_world (3,4) of an oblique camera at ``height`` m looking at ``target``; and its centre."""
    centre = target + np.array([-15.0, -12.0, height])
    fwd = target - centre
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    r = np.stack([right, down, fwd])  # rows: camera axes in the site frame
    return np.column_stack([r, -r @ centre]), centre


def _frame_features(view, cfw, focal, w, h, rng, noise_px=0.3):
    has = view.point3d_ids >= 0
    xyz = view.xyz[has]
    xc = xyz @ cfw[:, :3].T + cfw[:, 3]
    uv = xc[:, :2] / xc[:, 2:] * focal + [w / 2 - 0.5, h / 2 - 0.5]
    vis = (xc[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    desc = view.descriptors[has][vis] + rng.normal(0, 0.005, (int(vis.sum()), 128)).astype(np.float32)
    xy = uv[vis] + rng.normal(0, noise_px, (int(vis.sum()), 2))
    distract = rng.random((200, 128)).astype(np.float32)
    distract /= np.linalg.norm(distract, axis=1, keepdims=True)
    xy = np.concatenate([xy, rng.uniform([0, 0], [w, h], (200, 2))])
    return Features(xy, np.concatenate([desc, distract]).astype(np.float32)), int(vis.sum())


def test_pnp_recovers_pose_and_focal(fab_bundle):
    name = fab_bundle.image_names[0]
    view = survey_view(fab_bundle, name)
    target = np.nanmean(view.xyz, axis=0)
    cfw, centre = _crane_camera(target)
    w, h, focal = 1920, 1080, 1650.0
    rng = np.random.default_rng(0)
    feats, n_vis = _frame_features(view, cfw, focal, w, h, rng)
    assert n_vis > 100
    frame = np.zeros((h, w, 3), np.uint8)
    res = register_pnp(frame, [view], RegistrationConfig(), frame_features=feats)
    assert res.ok, res.reason
    assert np.linalg.norm(res.camera_centre - centre) < 0.05
    assert np.allclose(res.camera_rotation, cfw[:, :3].T, atol=1e-3)
    assert res.extras["focal_px"] == pytest.approx(focal, rel=0.01)
    assert res.extras["reproj_rmse_px"] < 1.0
    assert res.n_inliers >= 0.9 * n_vis and res.inlier_rmse_m < 0.05
    # Its inlier pairs (kept for pose fusion) reproject onto their keypoints under the recovered camera.
    xy, xyz = res.pose_pairs
    assert len(xy) == len(xyz) == res.n_inliers
    xc = (xyz - res.camera_centre) @ res.camera_rotation
    proj = res.extras["focal_px"] * xc[:, :2] / xc[:, 2:] + [w / 2 - 0.5, h / 2 - 0.5]
    assert np.median(np.linalg.norm(proj - xy, axis=1)) < 1.0
    # world_from_camera is the inverse of cam_from_world.
    assert np.allclose(res.world_from_camera[:3, :3] @ cfw[:, :3], np.eye(3), atol=2e-3)


def test_pnp_rejections(fab_bundle):
    name = fab_bundle.image_names[0]
    view = survey_view(fab_bundle, name)
    frame = np.zeros((1080, 1920, 3), np.uint8)
    # Unrelated descriptors: nothing passes the ratio test.
    rng = np.random.default_rng(1)
    d = rng.random((300, 128)).astype(np.float32)
    junk = Features(rng.uniform(0, 1000, (300, 2)), d / np.linalg.norm(d, axis=1, keepdims=True))
    res = register_pnp(frame, [view], RegistrationConfig(), frame_features=junk)
    assert res.status == "rejected" and "too few 2D-3D pairs" in res.reason and res.world_from_camera is None
    # A survey image without tie points.
    bare = dataclasses.replace(view, point3d_ids=np.full_like(view.point3d_ids, -1))
    res = register_pnp(frame, [bare], RegistrationConfig(), frame_features=junk)
    assert res.status == "rejected" and "no tie points" in res.reason
    # A blank frame has no SIFT keypoints.
    res = register_pnp(frame, [view], RegistrationConfig())
    assert res.status == "rejected" and "SIFT keypoints" in res.reason and len(res.cloud_xyz) == 0


def test_register_frame_pnp_by_config(fab_bundle):
    # Texture (not a black frame, which the frame-quality check refuses before any method), matching nothing.
    import cv2

    blobs = np.random.default_rng(0).integers(0, 256, (150, 200, 3), dtype=np.uint8)
    frame = cv2.resize(blobs, (800, 600), interpolation=cv2.INTER_CUBIC)
    cfg = Config()
    res = register_frame(frame, fab_bundle, fab_bundle.image_names[0], cfg)
    assert res.method == "pnp" and res.status == "rejected"
    res = register_frame(frame, fab_bundle, fab_bundle.image_names[0], cfg, method="2dfm-ransac")
    assert res.status == "failed" and "pointmap source" in res.reason


def test_triangulation_two_views():
    rng = np.random.default_rng(0)
    xyz = rng.uniform([-5, -5, 0], [5, 5, 3], (50, 3))
    cams = []
    for c in ([0.0, -20.0, 15.0], [12.0, -18.0, 14.0]):
        centre = np.asarray(c)
        fwd = -centre / np.linalg.norm(centre)
        right = np.cross(fwd, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        r = np.stack([right, np.cross(fwd, right), fwd])
        cams.append(np.column_stack([r, -r @ centre]))
    n = []
    for cfw in cams:
        xc = xyz @ cfw[:, :3].T + cfw[:, 3]
        n.append(xc[:, :2] / xc[:, 2:])
    got, depth, angle = triangulate_pairs(n[0], cams[0], n[1], cams[1])
    assert np.allclose(got, xyz, atol=1e-8)
    assert (depth > 0).all() and (angle > 10).all()


def test_pose_disagreement_of_sim3_and_rigid():
    r = rotation_from_axis_angle([0, 0, 1], np.radians(3.0))
    a = sim3_matrix(4.0, np.eye(3), [1.0, 2.0, 3.0])
    b = sim3_matrix(1.0, r, [1.0, 2.0, 3.5])
    d = pose_disagreement(a, b)
    assert d["centre_m"] == pytest.approx(0.5) and d["angle_deg"] == pytest.approx(3.0)


def test_clahe_finds_keypoints_in_a_dim_flat_frame():
    """registration.contrast = "clahe": a frame with a fifth of the survey's contrast (dusk, haze) gets its
    keypoints back; unchanged config (``none``) is SIFT on the grey image as it is."""
    import cv2

    from edgeagent.registration.pnp import sift_features

    blobs = np.random.default_rng(1).integers(0, 256, (120, 160), dtype=np.uint8)
    tex = cv2.resize(blobs, (960, 720), interpolation=cv2.INTER_CUBIC).astype(np.float32)
    dim = np.clip(110 + (tex - 128) * 0.1, 0, 255).astype(np.uint8)
    rgb = np.repeat(dim[..., None], 3, axis=2)
    plain = sift_features(rgb)
    eq = sift_features(rgb, contrast="clahe")
    assert len(eq.xy) > 3 * max(1, len(plain.xy)), (len(plain.xy), len(eq.xy))
