"""Self-calibration of a camera from its own registrations (edgeagent.registration.self_calibration).

The tiny site through a wide-angle lens (``sim_tiny_wide``, k1 about -0.35) registered with real SIFT and
pycolmap: the camera self-calibrated from its own frames is within centimetres, the same camera model
without distortion far off, and its k1 within 0.02 of the lens's. The simulator's truth is read only to
assert. The fit itself, the refit rule and the store round trip on exact synthetic data.
"""

from __future__ import annotations

import dataclasses
import json
import math

import cv2
import numpy as np
import pytest

from edgeagent.config import Config, RegistrationConfig, SiteConfig
from edgeagent.records import RegistrationResult
from edgeagent.registration import register_camera_frame, register_frame
from edgeagent.registration.metrics import pose_errors
from edgeagent.registration.self_calibration import (
    MISFITS_TO_REFIT,
    CalibrationError,
    Intrinsics,
    Observation,
    SelfCalibration,
    calibrate,
    normalise,
    project,
)


def _frames(site):
    from edgeagent.bench.registration import Site

    s = Site(site)
    return s, [(f, cv2.cvtColor(cv2.imread(str(f["file"])), cv2.COLOR_BGR2RGB)) for f in s.frames]


@pytest.fixture(scope="module")
def wide_run(sim_tiny_wide, reference_tiny):
    """Every frame of the wide-lens camera, in order, through the daemon's registration with a 3-frame
    self-calibration; and the same frames again on the camera's final calibration and on the same camera
    without distortion."""
    from edgeagent.bench.registration import survey_picker
    from edgeagent.survey.bundle import ReferenceBundle

    site, frames = _frames(sim_tiny_wide)
    bundle = ReferenceBundle.load(reference_tiny)
    cfg = Config(site=SiteConfig(aoi=site.aoi), registration=RegistrationConfig(self_calibration_frames=3))
    pick, _ = survey_picker(bundle, cfg)
    calib = SelfCalibration(3)
    names = [pick(rgb, f) for f, rgb in frames]
    changes = [register_camera_frame(f["camera"], rgb, bundle, n, cfg, calib)[1]
               for (f, rgb), n in zip(frames, names, strict=True)]
    cam = frames[0][0]["camera"]
    intr = calib.state(cam).intrinsics
    # the same camera without its distortion: an undistorted-only model
    pinhole = dataclasses.replace(intr, k1=0.0, k2=0.0)
    pin, cal = [], []
    for (f, rgb), n in zip(frames, names, strict=True):
        for out, kw in ((pin, {"intrinsics": pinhole}), (cal, {"intrinsics": intr})):
            r = register_frame(rgb, bundle, n, cfg, **kw)
            out.append(pose_errors(r.camera_centre, r.camera_rotation, f["cam_from_world"]) if r.ok else None)
    return site, calib, cam, changes, pin, cal


def test_a_self_calibrated_wide_lens_camera_is_placed_far_better_than_an_undistorted_model(wide_run):
    _, calib, cam, changes, pin, cal = wide_run
    st = calib.state(cam)
    assert st.state == "calibrated" and st.intrinsics.generation == 2, st.todict()
    assert all(e is not None for e in cal), "a frame the calibrated camera could not register"
    cal_m = float(np.median([e["centre_err_m"] for e in cal]))
    pin_m = float(np.median([e["centre_err_m"] if e is not None else math.inf for e in pin]))
    cal_deg = float(np.median([e["rotation_err_deg"] for e in cal]))
    assert cal_m < 0.10 and cal_deg < 0.2, (cal_m, cal_deg)
    assert pin_m > 5 * cal_m, (pin_m, cal_m)
    assert changes[-1] is not None and changes[-1].intrinsics.generation == 2  # the refit is reported to store


def test_the_estimated_k1_is_the_lens_s(wide_run):
    site, calib, cam, *_ = wide_run
    truth = next(c for c in site.meta["cameras"] if c["name"] == cam)  # read only to assert
    intr = calib.state(cam).intrinsics
    assert abs(intr.k1 - truth["distortion"]["k1"]) < 0.02, (intr.k1, truth["distortion"])
    assert abs(intr.focal_px - truth["params"][0]) / truth["params"][0] < 0.01, (intr.focal_px, truth["params"][0])
    assert intr.rmse_px < 1.5 and intr.pinhole_rmse_px > 3 * intr.rmse_px, intr


@pytest.fixture(scope="module")
def wide_dfm_run(sim_tiny_wide, reference_tiny):
    """The wide-lens camera's frames through 2dfm-ransac (the simulated pointmap, pnp's pose refinement) with a
    3-frame self-calibration, in order; and the same frames through 2dfm-ransac with a per-frame focal."""
    from edgeagent.bench.registration import survey_picker
    from edgeagent.sim.pointmap_model import SimulatedPointmap
    from edgeagent.survey.bundle import ReferenceBundle

    site, frames = _frames(sim_tiny_wide)
    bundle = ReferenceBundle.load(reference_tiny)
    cfg = Config(site=SiteConfig(aoi=site.aoi), registration=RegistrationConfig(method="2dfm-ransac", self_calibration_frames=3))
    pick, _ = survey_picker(bundle, cfg)
    source = SimulatedPointmap(sim_tiny_wide, seed=0)
    calib = SelfCalibration(3)
    names = [pick(rgb, f) for f, rgb in frames]
    on_fit = [register_camera_frame(f["camera"], rgb, bundle, n, cfg, calib, source)[0]
              for (f, rgb), n in zip(frames, names, strict=True)]
    per_frame = [register_frame(rgb, bundle, n, cfg, source) for (f, rgb), n in zip(frames, names, strict=True)]
    return frames, calib, on_fit, per_frame


def _err(res, frame):
    return pose_errors(res.camera_centre, res.camera_rotation, frame["cam_from_world"]) if res.ok else None


def test_2dfm_ransac_refines_its_pose_on_the_camera_s_self_calibration(wide_dfm_run):
    """2dfm-ransac's pnp refinement uses the stored calibration as the pnp method does: the frames after the
    camera's fit are registered on it and placed closer than the same frames with a per-frame focal."""
    frames, calib, on_fit, per_frame = wide_dfm_run
    cam = frames[0][0]["camera"]
    assert calib.state(cam).state == "calibrated", calib.state(cam).todict()
    fitted = [i for i, r in enumerate(on_fit) if r.ok and r.extras["intrinsics"]["model"] == "self-calibrated"]
    assert len(fitted) >= 2, [(r.status, r.reason, r.extras.get("intrinsics")) for r in on_fit]
    assert all(on_fit[i].method == "2dfm-ransac" and on_fit[i].extras["pose_refine"]["source"] == "pnp" for i in fitted)
    cal_m = float(np.median([_err(on_fit[i], frames[i][0])["centre_err_m"] for i in fitted]))
    free = [_err(per_frame[i], frames[i][0]) for i in fitted]
    free_m = float(np.median([e["centre_err_m"] if e is not None else math.inf for e in free]))
    assert cal_m < 0.05 and cal_m < 0.7 * free_m, (cal_m, free_m)


def test_wide_lens_frames_before_the_camera_s_first_fit_are_never_ok(wide_dfm_run, sim_tiny, reference_tiny):
    """Before a camera's first fit a per-frame k1 of a wide lens is not trusted (it trades off against depth):
    those frames are refused as provisional, their pairs collected for the fit; a pinhole camera's are ok."""
    from edgeagent.bench.registration import survey_picker
    from edgeagent.survey.bundle import ReferenceBundle

    frames, calib, on_fit, _ = wide_dfm_run
    for r in on_fit[:3]:  # the three frames the fit is made from
        assert r.status == "rejected" and r.reason.startswith("uncalibrated wide-angle lens"), (r.status, r.reason)
        assert r.world_from_camera is None and len(r.cloud_xyz) == 0
    assert calib.state(frames[0][0]["camera"]).intrinsics is not None  # their pairs made the fit
    site, plain = _frames(sim_tiny)
    bundle = ReferenceBundle.load(reference_tiny)
    cfg = Config(site=SiteConfig(aoi=site.aoi), registration=RegistrationConfig(self_calibration_frames=3))
    pick, _ = survey_picker(bundle, cfg)
    f, rgb = plain[0]
    res, _ = register_camera_frame(f["camera"], rgb, bundle, pick(rgb, f), cfg, SelfCalibration(3))
    assert res.ok and res.extras["intrinsics"]["model"] == "per-frame focal", (res.status, res.reason)


def test_a_frame_that_no_longer_fits_a_wide_lens_s_calibration_is_refused_not_placed_by_a_per_frame_focal(
        wide_run, reference_tiny):
    """After the fit, a frame that misfits a wide-angle calibration (here a 1.25x zoom) is registered again with
    a per-frame focal and k1 to count the misfit toward a refit, but that pose trades focal and k1 against depth
    on such a lens (0.78 m off on the small site's mast, substream frame, seed 3): it is refused with the
    reason, never stored ok."""
    from edgeagent.bench.registration import survey_picker
    from edgeagent.survey.bundle import ReferenceBundle

    site, fitted, cam, _, _, _ = wide_run
    # A copy, as a restart loads it, of a camera long past its fit's probation (the tiny site has too few
    # frames to get there: a frame on probation is judged against the per-frame model instead).
    calib = SelfCalibration(3, [{**d, "probation": 0} for d in fitted.states().values()])
    intr = calib.state(cam).intrinsics
    assert intr is not None and abs(intr.k1) > 0.02
    bundle = ReferenceBundle.load(reference_tiny)
    cfg = Config(site=SiteConfig(aoi=site.aoi), registration=RegistrationConfig(self_calibration_frames=3))
    pick, _ = survey_picker(bundle, cfg)
    _, frames = _frames(site.dir)
    f, rgb = frames[-1]
    h, w = rgb.shape[:2]
    dx, dy = int(0.1 * w), int(0.1 * h)
    zoomed = cv2.resize(rgb[dy:h - dy, dx:w - dx], (w, h), interpolation=cv2.INTER_LINEAR)
    misfits = calib.state(cam).misfits
    res, _ = register_camera_frame(cam, zoomed, bundle, pick(zoomed, f), cfg, calib)
    assert res.status == "rejected", (res.status, res.reason, res.extras.get("intrinsics"))
    assert res.reason.startswith("frame does not fit the camera's wide-angle calibration"), res.reason
    assert res.world_from_camera is None and len(res.cloud_xyz) == 0
    assert res.extras["intrinsics"]["model"] == "per-frame focal" and "misfit" in res.extras["intrinsics"]
    assert calib.state(cam).misfits == misfits + 1  # counted toward the refit a zoom needs


# ------------------------------------------------------------------ the fit on exact synthetic data


def _synthetic(intr: Intrinsics, n_frames: int = 4, noise_px: float = 0.3, seed: int = 0) -> list[Observation]:
    rng = np.random.default_rng(seed)
    obs = []
    for i in range(n_frames):
        R = cv2.Rodrigues(np.array([0.05 * i, -0.04 * i, 0.02]))[0]
        t = np.array([0.3 * i, -0.2, 0.1 * i])
        # points spread over the whole image at 15-40 m
        uv = rng.uniform([0, 0], [intr.width - 1, intr.height - 1], size=(800, 2))
        z = rng.uniform(15, 40, size=800)
        ab = normalise(intr, uv)
        xc = np.c_[ab * z[:, None], z]
        xyz = (xc - t) @ R  # world = R^T (xc - t)
        cfw = np.hstack([R, t[:, None]])
        x2 = project(intr, cfw, xyz)[0] + rng.normal(0, noise_px, size=(800, 2))
        # the frame's own (pinhole) pose estimate, a little off
        cfw0 = np.hstack([cv2.Rodrigues(cv2.Rodrigues(R)[0] + 0.002)[0], (t + 0.05)[:, None]])
        obs.append(Observation(x2, xyz, cfw0, intr.focal_px * 0.97))
    return obs


def test_calibrate_recovers_focal_and_radial_distortion():
    truth = Intrinsics(960, 540, 700.0, 479.5, 269.5, k1=-0.28, k2=0.09)
    got = calibrate(_synthetic(truth), 960, 540)
    assert abs(got.focal_px - 700.0) < 2.0 and abs(got.k1 + 0.28) < 0.01 and abs(got.k2 - 0.09) < 0.02, got
    assert got.rmse_px < 0.6 and got.frames == 4


def test_a_pinhole_camera_calibrates_to_no_distortion():
    got = calibrate(_synthetic(Intrinsics(960, 540, 700.0, 479.5, 269.5)), 960, 540)
    assert abs(got.k1) < 0.01 and abs(got.k2) < 0.02, got


def test_one_frame_is_not_a_calibration():
    obs = _synthetic(Intrinsics(960, 540, 700.0, 479.5, 269.5), n_frames=1)
    with pytest.raises(CalibrationError, match="at least 2 frames"):
        calibrate(obs, 960, 540)


def _result(o: Observation, rmse_px: float, ok: bool = True) -> RegistrationResult:
    R, t = o.cam_from_world[:, :3], o.cam_from_world[:, 3]
    wfc = np.eye(4)
    wfc[:3, :3], wfc[:3, 3] = R.T, -R.T @ t
    if not ok:
        return RegistrationResult(status="rejected", method="pnp", reason="too few inliers")
    return RegistrationResult(status="ok", method="pnp", world_from_camera=wfc, camera_centre=wfc[:3, 3],
                              camera_rotation=R.T, pose_pairs=(o.x2, o.x3),
                              extras={"focal_px": o.focal_px, "reproj_rmse_px": rmse_px})


def test_frames_that_stop_fitting_drop_the_calibration_and_it_is_estimated_again():
    obs = _synthetic(Intrinsics(960, 540, 700.0, 479.5, 269.5, k1=-0.2), n_frames=4)
    calib = SelfCalibration(2)
    for o in obs[:2]:
        calib.observe("cam", _result(o, 3.0), 960, 540, calibrated=False)
    st = calib.state("cam")
    assert st.state == "calibrated" and st.intrinsics.generation == 1
    assert calib.intrinsics("cam", 960, 540) is st.intrinsics and calib.intrinsics("cam", 1920, 1080) is None
    limit = st.intrinsics.misfit_px()
    fits = _result(obs[2], 0.5 * limit)
    assert not calib.misfit("cam", fits) and calib.misfit("cam", _result(obs[2], 1.5 * limit))
    # a zoom: frames register only with a per-frame focal (the caller found that), MISFITS_TO_REFIT in a row
    for i in range(MISFITS_TO_REFIT):
        assert calib.state("cam").intrinsics is not None, i
        calib.observe("cam", _result(obs[2], 0.0, ok=False), 960, 540, calibrated=True, misfit=True)
    st = calib.state("cam")
    assert st.state == "collecting" and st.intrinsics is None and st.refits == 1 and "did not fit" in st.reason
    # a frame refused on the calibration *and* without it (fog) says nothing: no misfit counted
    calib2 = SelfCalibration(2)
    for o in obs[:2]:
        calib2.observe("cam", _result(o, 3.0), 960, 540, calibrated=False)
    for _ in range(2 * MISFITS_TO_REFIT):
        calib2.observe("cam", _result(obs[2], 0.0, ok=False), 960, 540, calibrated=True, misfit=False)
    assert calib2.state("cam").state == "calibrated" and calib2.state("cam").misfits == 0


def test_the_refit_keeps_the_camera_s_lineage_and_a_dropped_calibration_starts_a_new_one():
    """The lineage (what keeps a camera's keyframes) holds from the first fit through its refit and changes
    when the calibration is dropped."""
    obs = _synthetic(Intrinsics(960, 540, 700.0, 479.5, 269.5, k1=-0.2), n_frames=4)
    calib = SelfCalibration(2)
    assert calib.lineage("cam") == 0
    for o in obs[:2]:
        calib.observe("cam", _result(o, 3.0), 960, 540, calibrated=False)
    st = calib.state("cam")
    assert st.intrinsics.generation == 1 and calib.lineage("cam") == 0
    fits = 0.5 * st.intrinsics.misfit_px()
    for o in obs[2:]:  # frames registered on the first fit make the refit
        calib.observe("cam", _result(o, fits), 960, 540, calibrated=True)
    assert calib.state("cam").intrinsics.generation == 2 and calib.lineage("cam") == 0, calib.state("cam").todict()
    for _ in range(MISFITS_TO_REFIT):
        calib.observe("cam", _result(obs[2], 0.0, ok=False), 960, 540, calibrated=True, misfit=True)
    assert calib.state("cam").intrinsics is None and calib.lineage("cam") == 1


def test_before_the_first_fit_a_pinhole_like_camera_s_frames_are_a_prior_a_wide_lens_s_are_not():
    from edgeagent.registration.self_calibration import PRIOR_FRAMES

    def per_frame(o, focal, k1):  # a frame registered with its own focal and k1
        res = _result(dataclasses.replace(o, focal_px=focal), 1.0)
        return dataclasses.replace(res, extras={**res.extras, "intrinsics": {"model": "per-frame focal", "k1": k1}})

    pin = _synthetic(Intrinsics(960, 540, 700.0, 479.5, 269.5), n_frames=PRIOR_FRAMES)
    calib = SelfCalibration(8)
    for i, o in enumerate(pin):
        assert calib.provisional_intrinsics("cam", 960, 540) is None, i  # too few frames yet
        calib.observe("cam", per_frame(o, 700.0 + 10.0 * i, (-0.004, 0.001, 0.03)[i % 3]), 960, 540, calibrated=False)
    prior = calib.provisional_intrinsics("cam", 960, 540)
    # the median focal and k1 of the collected frames (one frame's k1 astray does not move it), no k2
    assert prior is not None and prior.focal_px == 710.0 and prior.k1 == 0.001 and prior.k2 == 0.0, prior
    assert (prior.cx, prior.cy, prior.generation) == (479.5, 269.5, 0)
    wide = SelfCalibration(8)
    for o in pin:
        wide.observe("cam", per_frame(o, 700.0, -0.3), 960, 540, calibrated=False)
    assert wide.provisional_intrinsics("cam", 960, 540) is None  # a wide-angle lens: its frames are no prior
    fitted = SelfCalibration(2)
    for o in pin[:2]:
        fitted.observe("cam", per_frame(o, 700.0, 0.0), 960, 540, calibrated=False)
    assert fitted.state("cam").intrinsics is not None and fitted.provisional_intrinsics("cam", 960, 540) is None


def test_the_calibration_is_stored_read_back_and_shown(tmp_path):
    from edgeagent.config import CameraConfig
    from edgeagent.store.db import Store
    from edgeagent.store.reader import StoreReader
    from edgeagent.tui.format import calibration_cell, detail_lines

    obs = _synthetic(Intrinsics(960, 540, 700.0, 479.5, 269.5, k1=-0.2), n_frames=2)
    calib = SelfCalibration(2)
    state = None
    for o in obs:
        state = calib.observe("cam", _result(o, 3.0), 960, 540, calibrated=False) or state
    db = tmp_path / "e.db"
    with Store.open(db) as s:
        s.upsert_camera(CameraConfig(name="cam", url="rtsp://h/s", mount="fixed"))
        s.save_calibration(state.todict())
        s.save_calibration(state.todict())  # replaced, not added
        assert len(s.query("SELECT * FROM calibrations")) == 1
    with StoreReader(db) as r:
        stored = r.calibrations()
        row = r.snapshot().cameras[0]
    again = SelfCalibration(2, list(stored.values()))
    assert again.intrinsics("cam", 960, 540) == state.intrinsics  # a restart keeps the fit
    assert row.calibration == "calibrated" and math.isclose(row.k1, state.intrinsics.k1)
    assert row.calibration_rmse_px == pytest.approx(state.intrinsics.rmse_px)
    assert calibration_cell(row).endswith(" px")
    assert any("self-calibration calibrated" in line for line in detail_lines(row))
    assert json.loads(json.dumps(stored))["cam"]["intrinsics"]["k1"] == pytest.approx(state.intrinsics.k1)
    # /metrics: the state and the fit's reprojection error, from the same database
    from prometheus_client import generate_latest
    from prometheus_client.parser import text_string_to_metric_families

    from edgeagent.config import StorageConfig
    from edgeagent.http import build_registry

    registry, _ = build_registry(Config(storage=StorageConfig(database=str(db))))
    samples = {(s.name, tuple(sorted(s.labels.items()))): s.value
               for fam in text_string_to_metric_families(generate_latest(registry).decode()) for s in fam.samples}
    assert samples[("edgeagent_camera_calibrated", (("camera", "cam"),))] == 1.0
    assert samples[("edgeagent_calibration_reprojection_px", (("camera", "cam"), ("kind", "fit")))] == pytest.approx(
        state.intrinsics.rmse_px)


def test_register_camera_registers_one_image_on_the_camera_s_stored_calibration(wide_run, sim_tiny_wide, reference_tiny,
                                                                              tmp_path):
    """``edgeagent register --camera``: the daemon's database holds the camera's fit; one image of that camera
    is registered on it (the same frame path), read-only."""
    from edgeagent.config import CameraConfig
    from edgeagent.errors import BadInputError
    from edgeagent.oneshot import register_image
    from edgeagent.store.db import Store

    site, calib, cam, *_ = wide_run
    db = tmp_path / "site.db"
    with Store.open(db) as s:
        s.upsert_camera(CameraConfig(name=cam, url="rtsp://h/1", mount="crane", mast_xy=(0.0, 0.0), jib_radius_m=1.0))
        s.save_calibration(calib.state(cam).todict())
    cfg = tmp_path / "site.toml"
    cfg.write_text(f'[storage]\ndatabase = "{db}"\n')
    frame = site.frames[-1]
    shot = register_image(reference_tiny, frame["file"], config=cfg, camera=cam, survey_image=None)
    assert shot.result.ok and shot.result.extras["intrinsics"]["model"] == "self-calibrated"
    err = pose_errors(shot.result.camera_centre, shot.result.camera_rotation, frame["cam_from_world"])
    assert err["centre_err_m"] < 0.1, err
    with pytest.raises(BadInputError, match="no self-calibration"):
        register_image(reference_tiny, frame["file"], config=cfg, camera="other")


def test_a_new_fit_that_explains_fewer_pairs_than_a_per_frame_focal_is_dropped():
    from edgeagent.registration.self_calibration import PROBATION_FRAMES

    obs = _synthetic(Intrinsics(960, 540, 700.0, 479.5, 269.5, k1=-0.2), n_frames=3)
    calib = SelfCalibration(2)
    for o in obs[:2]:
        calib.observe("cam", _result(o, 3.0), 960, 540, calibrated=False)
    assert calib.on_probation("cam")
    free = dataclasses.replace(_result(obs[2], 1.0), n_inliers=400)
    # as many inliers on the fit: one probation frame passed, the fit stays
    assert calib.judge("cam", dataclasses.replace(free, n_inliers=390), free) is None
    assert calib.state("cam").probation == PROBATION_FRAMES - 1
    # clearly fewer: dropped, collecting again
    dropped = calib.judge("cam", dataclasses.replace(free, n_inliers=200), free)
    assert dropped is not None and dropped.state == "failed" and dropped.intrinsics is None
    assert "200 inliers" in dropped.reason and not calib.on_probation("cam")


def test_a_provisional_frame_says_whether_the_lens_is_wide_or_its_own_model_went_astray():
    from edgeagent.bench.conditions import reason_kind
    from edgeagent.registration.self_calibration import CameraCalibration, Intrinsics, provisional_reason

    state = CameraCalibration("mast", needed=8, collected=3)
    astray = RegistrationResult(status="ok", method="pnp", extras={"intrinsics": {"model": "per-frame focal", "k1": -0.031}})
    wide = provisional_reason(astray, state)
    assert wide.startswith("uncalibrated wide-angle lens (per-frame k1 -0.031, |k1| > 0.02)") and "3 of 8" in wide
    # The camera's frames so far agree on a pinhole-like lens and that lens refused the frame: not a wide lens.
    prior = Intrinsics(1920, 1080, 1423.0, 959.5, 539.5, 0.001, 0.0, generation=0)
    why = provisional_reason(astray, state, prior, "too few inliers: 24 < registration.min_inliers = 30")
    assert why.startswith("per-frame lens model astray (k1 -0.031, |k1| > 0.02)"), why
    assert "pinhole-like lens (focal 1423 px, k1 0.001)" in why and "too few inliers: 24" in why and "3 of 8" in why
    assert reason_kind(why) == "per-frame lens model astray" and reason_kind(wide) == "uncalibrated wide-angle lens"
    # A pinhole-like per-frame k1, a refused frame, or one on a fit is not provisional at all.
    small = dataclasses.replace(astray, extras={"intrinsics": {"model": "per-frame focal", "k1": 0.004}})
    assert provisional_reason(small, state, prior) == ""
    assert provisional_reason(dataclasses.replace(astray, status="rejected"), state, prior) == ""
    fitted = dataclasses.replace(astray, extras={"intrinsics": {"model": "self-calibrated", "k1": -0.031}})
    assert provisional_reason(fitted, state, prior) == ""


def _views(intr: Intrinsics, poses: list[tuple[np.ndarray, np.ndarray]], relief_m: float = 10.0, noise_px: float = 0.5,
           seed: int = 0) -> list[Observation]:
    """Observations of a scene (a 40 x 40 m block around the origin, ``relief_m`` high) by ``intr`` at
    ``poses`` (rotation vector, camera centre; the camera looks at the origin), from pinhole frames."""
    rng = np.random.default_rng(seed)
    scene = rng.uniform([-20, -20, 0], [20, 20, relief_m], size=(20000, 3))
    obs = []
    for rv, centre in poses:
        fwd = -centre / np.linalg.norm(centre)
        right = np.cross(fwd, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        R = cv2.Rodrigues(np.asarray(rv, float))[0] @ np.vstack([right, np.cross(fwd, right), fwd])
        cfw = np.hstack([R, (-R @ centre)[:, None]])
        uv, z = project(intr, cfw, scene)
        inside = (z > 1) & (uv[:, 0] >= 0) & (uv[:, 0] < intr.width) & (uv[:, 1] >= 0) & (uv[:, 1] < intr.height)
        k = np.flatnonzero(inside)[:800]
        x2 = uv[k] + rng.normal(0, noise_px, size=(len(k), 2))
        cfw0 = np.hstack([cv2.Rodrigues(cv2.Rodrigues(R)[0] + 0.002)[0], (cfw[:, 3] + 0.05)[:, None]])
        obs.append(Observation(x2, scene[k], cfw0, intr.focal_px * 0.98))
    return obs


#: A principal point 20 px right of and 15 px above the centre of a 960 x 540 image.
_OFF_CENTRE = Intrinsics(960, 540, 700.0, 499.5, 254.5, k1=-0.05)


def test_a_principal_point_seen_from_many_viewpoints_is_fitted():
    # eight viewpoints around the block, 35-50 m away, 25-60 deg apart: the fountain-P11 case
    poses = [(np.zeros(3), np.array([45 * np.cos(a), 45 * np.sin(a), 12 + 3 * (i % 3)]))
             for i, a in enumerate(np.linspace(0, 1.6 * np.pi, 8))]
    got = calibrate(_views(_OFF_CENTRE, poses), 960, 540, principal_point="auto")
    assert got.principal_point == "fitted", got
    assert abs(got.cx - 499.5) < 1.0 and abs(got.cy - 254.5) < 1.0 and abs(got.focal_px - 700.0) < 2.0, got
    centre = calibrate(_views(_OFF_CENTRE, poses), 960, 540, principal_point=False)
    assert centre.principal_point == "centre" and centre.rmse_px > got.rmse_px + 0.2, (centre.rmse_px, got.rmse_px)


def test_a_principal_point_of_a_camera_that_sees_one_view_stays_at_the_centre():
    # a crane camera 25 m up over a flat site (half a metre of relief), turning by a degree or two: an offset
    # of the principal point is a turn of the pose
    base = np.array([40.0, 10.0, 25.0])
    poses = [(np.array([0.01 * (i % 3), -0.015 * (i % 2), 0.0]), base + [0.02 * i, 0, 0]) for i in range(8)]
    free = calibrate(_views(_OFF_CENTRE, poses, relief_m=0.5), 960, 540, principal_point=True)
    got = calibrate(_views(_OFF_CENTRE, poses, relief_m=0.5), 960, 540, principal_point="auto")
    assert max(free.cx_sd_px, free.cy_sd_px) > 1.0, free  # the frames cannot pin it down
    assert got.principal_point == "centre" and (got.cx, got.cy) == (479.5, 269.5), got
    assert got.cx_sd_px == pytest.approx(free.cx_sd_px)  # what the free fit saw is kept


def test_a_fitted_principal_point_is_stored_used_and_shown(tmp_path):
    from edgeagent.config import CameraConfig
    from edgeagent.store.db import Store
    from edgeagent.store.reader import StoreReader
    from edgeagent.tui.format import detail_lines

    poses = [(np.zeros(3), np.array([45 * np.cos(a), 45 * np.sin(a), 12 + 3 * (i % 3)]))
             for i, a in enumerate(np.linspace(0, 1.6 * np.pi, 8))]
    calib = SelfCalibration.from_config(RegistrationConfig(self_calibration_frames=8))  # the default: auto
    state = None
    for o in _views(_OFF_CENTRE, poses):
        state = calib.observe("cam", _result(o, 1.0), 960, 540, calibrated=False) or state
    intr = calib.intrinsics("cam", 960, 540)
    assert intr.principal_point == "fitted" and abs(intr.cx - 499.5) < 1.0 and abs(intr.K[1, 2] - 254.5) < 1.0
    db = tmp_path / "e.db"
    with Store.open(db) as s:
        s.upsert_camera(CameraConfig(name="cam", url="rtsp://h/s", mount="fixed"))
        s.save_calibration(state.todict())
    with StoreReader(db) as r:
        again = SelfCalibration.from_config(RegistrationConfig(), list(r.calibrations().values()))
        row = r.snapshot().cameras[0]
    assert again.intrinsics("cam", 960, 540) == intr  # a restart keeps the fitted principal point
    assert row.principal_point == pytest.approx((intr.cx, intr.cy))
    assert any(f"principal point ({intr.cx:.1f}, {intr.cy:.1f}) px" in line for line in detail_lines(row))
    # the centre is not shown as a principal point
    centre = SelfCalibration.from_config(RegistrationConfig(self_calibration_frames=8,
                                                            self_calibration_principal_point="centre"))
    for o in _views(_OFF_CENTRE, poses):
        centre.observe("cam", _result(o, 1.0), 960, 540, calibrated=False)
    assert centre.intrinsics("cam", 960, 540).principal_point == "centre"
