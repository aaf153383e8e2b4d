"""pnp's acceptance checks, each on a frame built to fail it (real pycolmap): the reprojection RMSE in pixels,
the inlier ratio, the focal length and the pose against the camera's own history (fabricated bundle with
synthetic features, and the tiny simulated site's real frames); the history's rebase after a real move."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from edgeagent.config import Config, ConfigError, RegistrationConfig, SiteConfig, parse_config
from edgeagent.records import RegistrationResult
from edgeagent.registration import register_frame, survey_view
from edgeagent.registration.camera_history import MIN_HISTORY, CameraHistory
from edgeagent.registration.pnp import Features, register_pnp
from tests.registration.test_pnp import _crane_camera, _frame_features

W, H, FOCAL = 1920, 1080, 1650.0


@pytest.fixture(scope="module")
def fab_bundle(tmp_path_factory):
    """The fabricated bundle of tests/registration/test_pnp.py (exact tie points, nadir survey at 30 m)."""
    from edgeagent.survey.bundle import ReferenceBundle
    from edgeagent.survey.fabricate import fabricate_bundle

    out = tmp_path_factory.mktemp("fab") / "ref"
    fabricate_bundle(out, n_images=4, keypoints_per_image=800, n_points=4000, width=800, height=600,
                     focal=700.0, altitude=30.0, seed=1)
    return ReferenceBundle.load(out)


def _setup(bundle):
    view = survey_view(bundle, bundle.image_names[0])
    cfw, centre = _crane_camera(np.nanmean(view.xyz, axis=0))
    return view, cfw, centre


def _accepted(centre, rotation, focal) -> RegistrationResult:
    wfc = np.eye(4)
    wfc[:3, :3], wfc[:3, 3] = rotation, centre
    return RegistrationResult(status="ok", method="pnp", world_from_camera=wfc, camera_centre=np.asarray(centre, float),
                              camera_rotation=np.asarray(rotation, float), extras={"focal_px": focal})


def _history(mount, centre, rotation, focal, n=MIN_HISTORY) -> CameraHistory:
    hist = CameraHistory(mount, 10)
    for _ in range(n):
        hist.accept(_accepted(centre, rotation, focal))
    return hist


FRAME = np.zeros((H, W, 3), np.uint8)


def test_good_frame_passes_every_check(fab_bundle):
    view, cfw, centre = _setup(fab_bundle)
    feats, _ = _frame_features(view, cfw, FOCAL, W, H, np.random.default_rng(0))
    hist = _history("fixed", centre, cfw[:, :3].T, FOCAL)
    res = register_pnp(FRAME, [view], RegistrationConfig(), frame_features=feats, history=hist)
    assert res.ok, res.reason
    assert res.gate == "pnp" and res.sim3_verdict is None
    assert res.extras["reproj_rmse_px"] < 1.0


def test_reprojection_rmse_in_pixels_rejects_noisy_pairs(fab_bundle):
    # Keypoints 3 px off (per axis) still pass RANSAC's 6 px, but their RMSE exceeds the 3 px limit.
    view, cfw, _ = _setup(fab_bundle)
    feats, _ = _frame_features(view, cfw, FOCAL, W, H, np.random.default_rng(0), noise_px=3.0)
    res = register_pnp(FRAME, [view], RegistrationConfig(), frame_features=feats)
    assert res.status == "rejected", res.reason
    assert "reprojection RMSE" in res.reason and "registration.max_reproj_rmse_px = 3.0" in res.reason
    # The object-space RMSE (metres) passes: the check that used to decide could not see this frame.
    assert res.inlier_rmse_m < RegistrationConfig().max_inlier_rmse_m
    # The same frame passes a looser (valid) limit.
    ok = register_pnp(FRAME, [view], RegistrationConfig(max_reproj_rmse_px=5.5), frame_features=feats)
    assert ok.ok, ok.reason


def test_inlier_ratio_rejects_mostly_wrong_pairs(fab_bundle):
    # 80 correct pairs among ~4.5x as many whose keypoints sit at random places (matching descriptors):
    # a ratio of 0.22 against a limit of 0.3 (at the default 0.15, 4-point RANSAC would rarely find so
    # few inliers within its trials, and the inlier count would reject first).
    view, cfw, _ = _setup(fab_bundle)
    rng = np.random.default_rng(2)
    feats, n_vis = _frame_features(view, cfw, FOCAL, W, H, rng)
    good = rng.choice(n_vis, 80, replace=False)
    bad = np.setdiff1d(np.arange(n_vis), good)
    xy = feats.xy.copy()
    xy[bad] = rng.uniform([0, 0], [W, H], (len(bad), 2))
    reg = RegistrationConfig(min_inlier_ratio=0.3)
    res = register_pnp(FRAME, [view], reg, frame_features=Features(xy, feats.descriptors))
    assert res.status == "rejected" and res.n_inliers >= 75, res.reason
    assert "inlier ratio" in res.reason and "registration.min_inlier_ratio" in res.reason, res.reason


def test_focal_against_the_cameras_history_rejects_a_changed_focal(fab_bundle):
    # The frame is rendered at 1350 px; the camera's recent frames all had 1650 px (18 % off > 10 %).
    view, cfw, centre = _setup(fab_bundle)
    feats, _ = _frame_features(view, cfw, 1350.0, W, H, np.random.default_rng(0))
    for mount in ("fixed", "crane"):
        hist = _history(mount, centre, cfw[:, :3].T, FOCAL)
        res = register_pnp(FRAME, [view], RegistrationConfig(), frame_features=feats, history=hist)
        assert res.status == "rejected" and "focal length" in res.reason, (mount, res.reason)
        assert "registration.max_focal_change_rel" in res.reason
    # A PTZ camera zooms: no focal check; nor is there one without history.
    hist = _history("ptz", centre, cfw[:, :3].T, FOCAL)
    assert register_pnp(FRAME, [view], RegistrationConfig(), frame_features=feats, history=hist).ok
    assert register_pnp(FRAME, [view], RegistrationConfig(), frame_features=feats).ok


def test_pose_against_recent_poses_rejects_a_jump_of_a_fixed_mount(fab_bundle):
    # The camera's recent poses were 1.5 m away from where this frame puts it (limit 0.5 m).
    view, cfw, centre = _setup(fab_bundle)
    feats, _ = _frame_features(view, cfw, FOCAL, W, H, np.random.default_rng(0))
    elsewhere = centre + [1.5, 0.0, 0.0]
    hist = _history("fixed", elsewhere, cfw[:, :3].T, FOCAL)
    res = register_pnp(FRAME, [view], RegistrationConfig(), frame_features=feats, history=hist)
    assert res.status == "rejected" and "pose jump: camera centre" in res.reason, res.reason
    # Turned 4 deg (limit 2 deg) about the vertical.
    from edgeagent.geometry import rotation_from_axis_angle

    turned = rotation_from_axis_angle(np.array([0, 0, 1.0]), np.radians(4.0)) @ cfw[:, :3].T
    hist = _history("fixed", centre, turned, FOCAL)
    res = register_pnp(FRAME, [view], RegistrationConfig(), frame_features=feats, history=hist)
    assert res.status == "rejected" and "pose jump: rotation" in res.reason, res.reason
    # A crane camera moves with the jib: no pose check.
    hist = _history("crane", elsewhere, cfw[:, :3].T, FOCAL)
    assert register_pnp(FRAME, [view], RegistrationConfig(), frame_features=feats, history=hist).ok


def test_history_rebases_after_consistent_refused_poses():
    reg = RegistrationConfig()
    rot = np.eye(3)
    hist = _history("fixed", np.zeros(3), rot, FOCAL)
    moved = np.array([2.0, 0.0, 0.0])
    # Not enough history yet for a fresh camera: nothing to judge against.
    assert CameraHistory("fixed", 10).judge(FOCAL, moved, rot, reg) == ""
    assert "pose jump" in hist.judge(FOCAL, moved, rot, reg)
    assert "pose jump" in hist.judge(FOCAL, moved + [0.05, 0, 0], rot, reg)
    # The third consistent refused pose: the camera was moved; the history restarts from them.
    assert hist.judge(FOCAL, moved + [0.02, 0, 0], rot, reg) == ""
    hist.accept(_accepted(moved + [0.02, 0, 0], rot, FOCAL))
    assert hist.judge(FOCAL, moved, rot, reg) == ""
    assert "pose jump" in hist.judge(FOCAL, np.zeros(3), rot, reg)
    # Refused poses that disagree with each other never rebase.
    hist = _history("fixed", np.zeros(3), rot, FOCAL)
    for x in (2.0, 4.0, 6.0, 8.0):
        assert "pose jump" in hist.judge(FOCAL, np.array([x, 0, 0]), rot, reg)


def test_a_pose_without_a_focal_is_judged_by_the_mount_and_rebases_as_pnps():
    # judge_pose: the Sim3 standing alone (no focal of its own) against the camera's recent accepted poses.
    from edgeagent.geometry import rotation_from_axis_angle

    reg = RegistrationConfig()
    rot = np.eye(3)
    mast = (0.0, 0.0)
    crane = CameraHistory("crane", 10, mast)
    for angle in (0.0, 0.2, 0.4):  # slewing: 10 m from the mast, 30 m up
        crane.accept(_accepted([10 * np.cos(angle), 10 * np.sin(angle), 30.0], rot, FOCAL))
    assert crane.judge_pose(np.array([0.0, 10.0, 30.1]), rot, reg) == ""  # a quarter turn on, on the circle
    why = crane.judge_pose(np.array([0.0, 10.6, 30.0]), rot, reg)
    assert "0.60 m off its slewing circle (radius +0.60 m, height +0.00 m)" in why and "(crane mount)" in why
    # Without the mast's position only the height is known.
    blind = CameraHistory("crane", 10)
    for angle in (0.0, 0.2, 0.4):
        blind.accept(_accepted([10 * np.cos(angle), 10 * np.sin(angle), 30.0], rot, FOCAL))
    assert blind.judge_pose(np.array([0.0, 10.6, 30.0]), rot, reg) == ""
    assert "height -0.70 m from its recent poses" in blind.judge_pose(np.array([0.0, 10.0, 29.3]), rot, reg)
    # PTZ: the centre, not the rotation; fixed: both.
    turned = rotation_from_axis_angle(np.array([0, 0, 1.0]), np.radians(30.0))
    ptz = _history("ptz", np.zeros(3), rot, FOCAL)
    assert ptz.judge_pose(np.zeros(3), turned, reg) == ""
    assert "(ptz mount)" in ptz.judge_pose(np.array([0.0, 0.7, 0.0]), rot, reg)
    fixed = _history("fixed", np.zeros(3), rot, FOCAL)
    assert "pose jump: rotation" in fixed.judge_pose(np.zeros(3), turned, reg)
    # Three refused poses that agree: the camera was moved, the history restarts from them.
    fixed = _history("fixed", np.zeros(3), rot, FOCAL)
    moved = np.array([2.0, 0.0, 0.0])
    assert fixed.judge_pose(moved, rot, reg) and fixed.judge_pose(moved + 0.05, rot, reg)
    assert fixed.judge_pose(moved + 0.02, rot, reg) == ""
    fixed.accept(_accepted(moved + 0.02, rot, FOCAL))  # the frame it passed, accepted
    assert fixed.judge(FOCAL, moved, rot, reg) == "" and "pose jump" in fixed.judge(FOCAL, np.zeros(3), rot, reg)


def test_reprojection_limit_below_the_ransac_threshold_is_enforced():
    with pytest.raises(ConfigError) as info:
        parse_config("[registration]\nmax_reproj_rmse_px = 6.0\n", "site.toml")
    assert any("registration.max_reproj_rmse_px" in p and "could never fail" in p for p in info.value.problems)
    assert parse_config("[registration]\nmax_reproj_rmse_px = 5.9\n").registration.max_reproj_rmse_px == 5.9


# ------------------------------------------------------------------------------ the tiny simulated site


@pytest.fixture(scope="module")
def tiny(sim_tiny, reference_tiny):
    from edgeagent.bench.registration import Site
    from edgeagent.oneshot import read_rgb
    from edgeagent.retrieval.retriever import Retriever
    from edgeagent.survey.bundle import ReferenceBundle

    site = Site(Path(sim_tiny))
    bundle = ReferenceBundle.load(reference_tiny)
    frame = site.frames[0]
    rgb = read_rgb(frame["file"])
    names = [c.name for c in Retriever(bundle, top_k=3).query(rgb)]
    return site, bundle, frame, rgb, names


def test_tiny_frame_refused_by_history_checks(tiny):
    site, bundle, frame, rgb, names = tiny
    cfg = Config(site=SiteConfig(aoi=site.aoi))
    plain = register_frame(rgb, bundle, names, cfg, method="pnp")
    assert plain.ok, plain.reason
    centre, rotation = plain.camera_pose()
    focal = plain.extras["focal_px"]
    # Its own pose and focal as history: accepted.
    res = register_frame(rgb, bundle, names, cfg, method="pnp", history=_history("fixed", centre, rotation, focal))
    assert res.ok, res.reason
    # The camera's recent frames were 1 m to the side: a fixed camera does not do that.
    res = register_frame(rgb, bundle, names, cfg, method="pnp",
                         history=_history("fixed", centre + [0.0, 1.0, 0.0], rotation, focal))
    assert res.status == "rejected" and "pose jump" in res.reason, res.reason
    assert res.world_from_camera is None and len(res.cloud_xyz) == 0
    # Its recent frames had a 25 % longer focal.
    res = register_frame(rgb, bundle, names, cfg, method="pnp", history=_history("fixed", centre, rotation, 1.25 * focal))
    assert res.status == "rejected" and "focal length" in res.reason, res.reason
    # A tighter pixel limit than this frame's own reprojection RMSE rejects it (the check is live on real
    # frames: its figure sits between 0 and the limit, not pinned at 0).
    tight = dataclasses.replace(cfg, registration=dataclasses.replace(
        cfg.registration, max_reproj_rmse_px=0.5 * plain.extras["reproj_rmse_px"]))
    res = register_frame(rgb, bundle, names, tight, method="pnp")
    assert res.status == "rejected" and "reprojection RMSE" in res.reason, res.reason
