"""A camera's accepted frames as extra reference views (edgeagent.registration.keyframes): who is admitted,
how keyframes age out, which are lent; and on the tiny site through a wide lens, the frames after the
camera's fit are registered with their keyframes' pairs (real SIFT and pycolmap)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from edgeagent.records import RegistrationResult
from edgeagent.registration.keyframes import MIN_INLIERS_FACTOR, Keyframes
from edgeagent.registration.pnp import Features, SurveyView
from edgeagent.registration.self_calibration import Intrinsics

INTR = Intrinsics(960, 540, 700.0, 479.5, 269.5, k1=-0.3, k2=0.1, generation=2)


def _survey(n=200, seed=0):
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-10, 10, (n, 3))
    return SurveyView(name="IMG_0001.jpg", xy=rng.uniform(0, 900, (n, 2)), point3d_ids=np.arange(n) + 1000, xyz=xyz,
                      descriptors=rng.random((n, 128)).astype(np.float32), K=np.eye(3), dist=np.zeros(4),
                      cam_from_world=np.hstack([np.eye(3), np.zeros((3, 1))]))


def _result(survey, n_inl=120, model="self-calibrated", centre=(0.0, 0.0, 30.0), misfit=False, seed=1):
    rng = np.random.default_rng(seed)
    feats = Features(rng.uniform(0, 900, (400, 2)), rng.random((400, 128)).astype(np.float32))
    rows = rng.choice(400, n_inl, replace=False)
    pts = rng.choice(len(survey.xyz), n_inl, replace=False)
    wfc = np.eye(4)
    wfc[:3, 3] = centre
    note = {"model": model, **({"misfit": "on the calibration"} if misfit else {})}
    res = RegistrationResult(status="ok", method="pnp", world_from_camera=wfc, camera_centre=np.asarray(centre),
                             camera_rotation=np.eye(3), n_inliers=n_inl, extras={"intrinsics": note},
                             pose_pairs=(feats.xy[rows], survey.xyz[pts]))
    return res, feats, rows, pts


def test_a_keyframe_is_the_frame_s_inlier_keypoints_with_the_survey_s_point_ids():
    survey = _survey()
    kf = Keyframes(per_frame=2)
    res, feats, rows, pts = _result(survey)
    assert kf.offer("jib", res, feats, INTR, [survey], min_inliers=30, now=100.0)
    (view,) = kf.views("jib", lineage=0, now=200.0)
    # Only the inliers are kept, in the frame's keypoint order, each with its descriptor and survey point.
    order = np.sort(rows)
    assert view.name.startswith("keyframe:jib@") and len(view.xy) == len(rows) < len(feats.xy)
    np.testing.assert_array_equal(view.xy, feats.xy[order])
    np.testing.assert_array_equal(view.descriptors, feats.descriptors[order])
    by_row = dict(zip(rows.tolist(), pts.tolist(), strict=True))
    want = [by_row[r] for r in order.tolist()]
    np.testing.assert_array_equal(view.point3d_ids, survey.point3d_ids[want])
    np.testing.assert_array_equal(view.xyz, survey.xyz[want])
    np.testing.assert_allclose(view.K, INTR.K) and np.testing.assert_allclose(view.dist, INTR.dist)
    arrays = view.xy.nbytes + view.point3d_ids.nbytes + view.xyz.nbytes + view.descriptors.nbytes
    assert kf.nbytes() == arrays


@pytest.mark.parametrize("kw", [{"model": "per-frame focal"}, {"misfit": True}, {"n_inl": MIN_INLIERS_FACTOR * 30 - 1}],
                         ids=["uncalibrated", "misfit", "too-few-inliers"])
def test_only_a_frame_that_passed_every_check_on_the_calibrated_camera_becomes_a_keyframe(kw):
    survey = _survey()
    kf = Keyframes(per_frame=2)
    res, feats, *_ = _result(survey, **kw)
    assert not kf.offer("jib", res, feats, INTR, [survey], min_inliers=30, now=100.0)
    rejected = RegistrationResult(status="rejected", method="pnp", reason="too few inliers")
    assert not kf.offer("jib", rejected, feats, INTR, [survey], min_inliers=30, now=100.0)
    assert len(kf) == 0


def test_keyframes_age_out_go_with_a_dropped_calibration_and_are_replaced_by_the_nearest_newer_one():
    survey = _survey()
    kf = Keyframes(per_frame=3, keep=2, max_age_s=1000.0)
    gen1 = dataclasses.replace(INTR, generation=1)
    for i, x in enumerate((0.0, 5.0)):  # made on the camera's first fit
        res, feats, *_ = _result(survey, centre=(x, 0.0, 30.0), seed=i)
        assert kf.offer("jib", res, feats, gen1, [survey], min_inliers=30, now=100.0 + i, lineage=4)
    res, feats, *_ = _result(survey, centre=(4.8, 0.0, 30.0), seed=5)  # nearest the one at x = 5, on the refit
    assert kf.offer("jib", res, feats, INTR, [survey], min_inliers=30, now=110.0, lineage=4)
    names = {v.name for v in kf.views("jib", 4, now=120.0)}
    # the x = 5 one replaced, the kept count 2; the refit (generation 2) kept the first fit's keyframe
    assert names == {"keyframe:jib@100.0", "keyframe:jib@110.0"}
    kf.seen("jib", _result(survey, centre=(5.0, 0.0, 30.0))[0])
    assert kf.views("jib", 4, now=120.0)[0].name == "keyframe:jib@110.0"  # nearest the last pose first
    assert [v.name for v in kf.views("jib", 4, now=1105.0)] == ["keyframe:jib@110.0"]  # the one at 100 s aged out
    assert kf.views("jib", 5, now=1105.0) == [] and kf.count("jib") == 0  # the calibration dropped: all dropped


def test_frames_after_the_fit_are_registered_with_their_camera_s_keyframes(sim_tiny_wide, reference_tiny):
    """The wide-lens camera's frames twice over (a later day): once keyframes are held, pnp pools their pairs too,
    and the frames stay where they were placed without them (within centimetres of the truth)."""
    import cv2

    from edgeagent.bench.registration import Site, survey_picker
    from edgeagent.config import Config, RegistrationConfig, SiteConfig
    from edgeagent.registration import register_camera_frame
    from edgeagent.registration.metrics import pose_errors
    from edgeagent.registration.self_calibration import SelfCalibration
    from edgeagent.survey.bundle import ReferenceBundle

    site = Site(sim_tiny_wide)
    bundle = ReferenceBundle.load(reference_tiny)
    cfg = Config(site=SiteConfig(aoi=site.aoi), registration=RegistrationConfig(self_calibration_frames=3))
    pick, _ = survey_picker(bundle, cfg)
    calib, kf = SelfCalibration(3), Keyframes(per_frame=2)
    lent, errs = [], []
    for day in range(2):
        for f in site.frames:
            rgb = cv2.cvtColor(cv2.imread(str(f["file"])), cv2.COLOR_BGR2RGB)
            held = kf.count(f["camera"])  # keyframes of the fit in force before this frame
            res, _ = register_camera_frame(f["camera"], rgb, bundle, pick(rgb, f), cfg, calib, keyframes=kf,
                                           now=day * 86_400.0 + f["index"])
            if day and res.ok and held:
                lent.append(sum(n for name, n in res.extras["view_pairs"].items() if name.startswith("keyframe:")))
                errs.append(pose_errors(res.camera_centre, res.camera_rotation, f["cam_from_world"])["centre_err_m"])
                assert res.survey_image is not None and not res.survey_image.startswith("keyframe:")
    # Keyframes are admitted only after the fit's probation (and its refinement's), so the first frames of
    # the later day may find none; every frame that found some was lent their pairs.
    assert len(kf) > 0 and len(lent) >= 2 and min(lent) > 0, lent
    assert max(errs) < 0.1, errs
