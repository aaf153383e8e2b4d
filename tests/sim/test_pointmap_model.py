"""The simulated pointmap model: contract, frame identification, and error statistics vs its parameters."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.stats import spearmanr

from edgeagent.errors import SimError
from edgeagent.pointmap.base import PointmapSource
from edgeagent.sim.pointmap_model import PROFILES, SimulatedPointmap


def _rgb(path: Path) -> np.ndarray:
    return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)


@pytest.fixture(scope="module")
def model(sim_tiny: Path) -> SimulatedPointmap:
    return SimulatedPointmap(sim_tiny, seed=0)


@pytest.fixture(scope="module")
def pair(sim_tiny: Path):
    meta = json.loads((sim_tiny / "sim.json").read_text())
    cam = meta["cameras"][0]
    frame = _rgb(sim_tiny / "cameras" / cam["name"] / cam["frames"][3]["file"])
    name = meta["survey"]["images"][2]["name"]
    return frame, _rgb(sim_tiny / "survey" / "images" / name), name, cam


def _expected_median_rel(p: dict) -> float:
    """Median of |error| / depth implied by the warp and noise parameters (Monte Carlo of the same model)."""
    rng = np.random.default_rng(1)
    n = 200_000
    along = rng.standard_normal(n) * np.hypot(p["warp_rel"], p["noise_rel"])
    lat = rng.standard_normal((n, 2)) * np.hypot(p["warp_rel"], p["noise_rel"]) * 0.5
    return float(np.median(np.sqrt(along**2 + (lat**2).sum(1))))


def test_it_is_a_pointmap_source_with_the_onnx_shapes(model, pair):
    frame, survey, name, _ = pair
    assert isinstance(model, PointmapSource) and model.name == "simulated"
    out = model.infer(frame, survey, survey_name=name)
    assert out.source == "simulated" and out.simulated and out.finite()
    H, W = out.pts_frame.shape[:2]
    assert max(H, W) == 512 and H % 16 == 0 and W % 16 == 0
    assert out.pts_survey.shape == (H, W, 3) and out.conf_frame.shape == out.conf_survey.shape == (H, W)
    assert (out.frame_map.net_w, out.frame_map.net_h) == (out.survey_map.net_w, out.survey_map.net_h) == (W, H)
    assert out.conf_frame.min() >= 1.0 and out.conf_survey.min() >= 1.0
    # The frame as the network saw it, kept for the cloud's colours: the pixels a fresh resize gives.
    from edgeagent.registration.common import network_colours

    np.testing.assert_array_equal(out.frame_net_rgb, network_colours(frame, out.frame_map))
    # Network pixel (0, 0) maps back inside each original image.
    for m, img in ((out.frame_map, frame), (out.survey_map, survey)):
        x, y = m.to_original(np.array([[0.0, 0.0], [W - 1.0, H - 1.0]])).T
        assert x.min() >= 0 and x.max() < img.shape[1] and y.min() >= 0 and y.max() < img.shape[0]


def test_frames_are_identified_from_decoded_video(model, sim_tiny: Path, pair):
    _, survey, _, cam = pair
    cap = cv2.VideoCapture(str(sim_tiny / cam["video"]))
    for fr in cam["frames"]:
        ok, bgr = cap.read()
        assert ok
        name, idx, dist = model.identify(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        assert name == cam["name"] and dist < 0.1
        # Still frames share a pose: any of them is the right answer.
        assert cam["frames"][idx]["centre"] == fr["centre"]
    with pytest.raises(SimError, match="matches no ground-truth frame"):
        model.identify(survey)
    with pytest.raises(SimError, match="no survey image"):
        model.infer(pair[0], survey, survey_name="nope.jpg")


def _rel_error_frame(out, truth) -> np.ndarray:
    """|error| / depth of the frame view's points (metres), the implied-focal error undone (H, W)."""
    pts = out.pts_frame.astype(np.float64) / truth.scale
    pts[..., :2] *= truth.focal_scale_frame
    return np.linalg.norm(pts - truth.gt_frame, axis=-1) / truth.gt_frame[..., 2]


def test_error_statistics_match_the_parameters(model, pair):
    frame, survey, name, _ = pair
    p = PROFILES["site"]
    out, truth = model.infer_with_truth(frame, survey, survey_name=name)
    v = truth.valid_frame
    rel = _rel_error_frame(out, truth)[v]
    kind = truth.outlier_kind_frame[v]
    inl = kind == 0
    assert np.median(rel[inl]) == pytest.approx(_expected_median_rel(p), rel=0.25)
    # Random gross outliers: the documented fraction, each off by at least outlier_min_rel; flying pixels
    # counted as gross are off by at least gross_rel; the frame view has no repeated-element mix-ups.
    assert (kind == 1).mean() == pytest.approx(p["outlier_frac"], abs=0.01)
    assert rel[kind == 1].min() >= p["outlier_min_rel"] * 0.9
    assert (kind == 2).any() and rel[kind == 2].min() >= p["gross_rel"] * 0.5  # less the noise on top
    assert not (kind == 3).any()
    assert np.array_equal(truth.outlier_frame, truth.outlier_kind_frame > 0)
    # The scale is unknown (not metric) but one for both views.
    assert not 0.9 < truth.scale < 1.1
    # Confidence is correlated with error (outliers are likelier where it is low), not an oracle.
    assert np.median(out.conf_frame[v][~inl]) < np.median(out.conf_frame[v][inl])
    assert spearmanr(out.conf_frame[v], rel).correlation < 0
    vs = truth.valid_survey
    rel_s = np.linalg.norm(out.pts_survey / truth.scale - truth.gt_survey, axis=-1)[vs] / truth.gt_survey[..., 2][vs]
    assert np.median(rel_s) < 0.05


def test_confidence_never_sees_the_injected_error(sim_tiny: Path, model, pair):
    """Same seed, a different error field (noise, outliers, focal, pose): the confidence maps are identical."""
    import inspect

    from edgeagent.sim.pointmap_model import confidence_from_cues

    assert list(inspect.signature(confidence_from_cues).parameters) == ["cues", "valid", "p", "rng"]
    frame, survey, name, _ = pair
    a, ta = model.infer_with_truth(frame, survey, survey_name=name)
    other = SimulatedPointmap(sim_tiny, seed=0, noise_rel=0.05, warp_rel=0.03, outlier_frac=0.2, flying_frac=0.0,
                              repeat_frac=1.0, focal_rel=0.1, pose_rot_deg=5.0)
    b, tb = other.infer_with_truth(frame, survey, survey_name=name)
    assert not np.array_equal(a.pts_frame, b.pts_frame)
    assert not np.array_equal(ta.outlier_frame, tb.outlier_frame)
    np.testing.assert_array_equal(a.conf_frame, b.conf_frame)
    np.testing.assert_array_equal(a.conf_survey, b.conf_survey)
    # The confidence does follow its own parameters.
    c = SimulatedPointmap(sim_tiny, seed=0, conf_slope=0.0).infer(frame, survey, survey_name=name)
    assert not np.array_equal(a.conf_frame, c.conf_frame)


def _pairs(sim_tiny: Path, n: int = 4):
    meta = json.loads((sim_tiny / "sim.json").read_text())
    cam = meta["cameras"][0]
    names = [im["name"] for im in meta["survey"]["images"]]
    for k in range(n):
        fr = cam["frames"][(2 * k) % len(cam["frames"])]
        name = names[(3 * k + 1) % len(names)]
        yield _rgb(sim_tiny / "cameras" / cam["name"] / fr["file"]), _rgb(sim_tiny / "survey" / "images" / name), name


def test_gross_outliers_above_the_threshold_are_what_the_profile_implies(sim_tiny: Path, model):
    """The fraction of gross outliers that pass the default threshold follows from the model's own
    confidence law on their visible difficulty (no error input), and is at least 20 %."""
    from scipy.stats import norm

    from edgeagent.config import RegistrationConfig

    thr = RegistrationConfig().conf_threshold
    p = PROFILES["site"]
    above = expected = n = 0.0
    for frame, survey, name in _pairs(sim_tiny):
        out, t = model.infer_with_truth(frame, survey, survey_name=name)
        for conf, kind, diff in ((out.conf_frame, t.outlier_kind_frame, t.difficulty_frame),
                                 (out.conf_survey, t.outlier_kind_survey, t.difficulty_survey)):
            sel = kind > 0
            n += sel.sum()
            above += (conf[sel] > thr).sum()
            z = (np.log(p["conf_max"] - 1) - p["conf_slope"] * diff[sel] - np.log(thr - 1)) / p["conf_noise"]
            expected += norm.cdf(z).sum()
    assert n > 1000
    assert above / n == pytest.approx(expected / n, abs=0.02)
    assert above / n >= 0.2


def test_the_implied_focal_is_off_by_the_configured_amount(sim_tiny: Path, model):
    def implied(out, t):
        v = (t.outlier_kind_frame == 0) & t.valid_frame
        a = (t.gt_frame[..., 0] / t.gt_frame[..., 2])[v]  # true x / z
        b = (out.pts_frame[..., 0] / out.pts_frame[..., 2])[v]  # the pointmap's x / z
        keep = np.abs(a) > 0.2
        return float(np.sum(a[keep] * b[keep]) / np.sum(b[keep] ** 2))  # f_implied / f_true, least squares

    scales = []
    for frame, survey, name in _pairs(sim_tiny, 6):
        out, t = model.infer_with_truth(frame, survey, survey_name=name)
        assert implied(out, t) == pytest.approx(t.focal_scale_frame, abs=0.003)
        scales += [t.focal_scale_frame, t.focal_scale_survey]
    rms = float(np.sqrt(np.mean((np.asarray(scales) - 1) ** 2)))
    assert 0.4 * PROFILES["site"]["focal_rel"] < rms < 2.0 * PROFILES["site"]["focal_rel"]
    exact = SimulatedPointmap(sim_tiny, focal_rel=0.0)
    out, t = exact.infer_with_truth(frame, survey, survey_name=name)
    assert t.focal_scale_frame == 1.0 and implied(out, t) == pytest.approx(1.0, abs=0.003)


def test_repeated_columns_are_put_one_bay_over(sim_tiny: Path, pair):
    """repeat_frac = 1: every column the survey view sees takes its neighbour's place, one bay (~4.9 m) off."""
    from edgeagent.sim.pointmap_model import _repeated_elements

    meta = json.loads((sim_tiny / "sim.json").read_text())
    _, _, bays = _repeated_elements(meta)
    assert bays[0][0] == pytest.approx(39.5 / 8) and bays[1][1] == pytest.approx(24.5 / 5)
    frame, survey, name, _ = pair
    out, t = SimulatedPointmap(sim_tiny, repeat_frac=1.0).infer_with_truth(frame, survey, survey_name=name)
    sel = t.outlier_kind_survey == 3
    assert sel.sum() > 100
    off = np.linalg.norm(out.pts_survey[sel] / t.scale - t.gt_survey[sel], axis=-1)
    assert np.median(off) == pytest.approx(4.9, rel=0.15)


def test_sky_is_missing_and_the_output_is_deterministic(sim_tiny: Path, model, pair):
    frame, survey, name, _ = pair
    a, ta = model.infer_with_truth(frame, survey, survey_name=name)
    b = model.infer(frame, survey, survey_name=name)
    np.testing.assert_array_equal(a.pts_frame, b.pts_frame)
    np.testing.assert_array_equal(a.conf_survey, b.conf_survey)
    other = SimulatedPointmap(sim_tiny, seed=1).infer(frame, survey, survey_name=name)
    assert not np.array_equal(a.pts_frame, other.pts_frame)
    # Pixels where nothing was hit carry confidence exactly 1; hit pixels more.
    assert np.all(a.conf_frame[~ta.valid_frame] == 1.0)
    assert np.all(a.conf_frame[ta.valid_frame] > 1.0)


def test_zero_shot_profile_is_noisier(sim_tiny: Path, pair):
    frame, survey, name, _ = pair
    errs = []
    for profile in ("site", "zero-shot"):
        out, t = SimulatedPointmap(sim_tiny, profile=profile).infer_with_truth(frame, survey, survey_name=name)
        v = t.valid_frame
        errs.append(np.median(np.linalg.norm(out.pts_frame / t.scale - t.gt_frame, axis=-1)[v] / t.gt_frame[..., 2][v]))
    assert errs[1] > 2 * errs[0]
    with pytest.raises(SimError, match="unknown error-model parameter"):
        SimulatedPointmap(sim_tiny, bogus=1.0)


def test_resized_inputs_use_rescaled_ground_truth(model, pair):
    # The daemon may pass the bundle's 512-px survey image and a smaller stream; the GT follows the size.
    frame, survey, name, _ = pair
    full, t_full = model.infer_with_truth(frame, survey, survey_name=name)
    small_frame = cv2.resize(frame, (frame.shape[1] // 2, frame.shape[0] // 2), interpolation=cv2.INTER_AREA)
    small_survey = cv2.resize(survey, (512, 384), interpolation=cv2.INTER_AREA)
    out, t = model.infer_with_truth(small_frame, small_survey, survey_name=Path(name).stem)
    assert out.pts_frame.shape == full.pts_frame.shape
    assert out.frame_map.orig_w == small_frame.shape[1] and out.survey_map.orig_w == 512
    assert (t.camera, t.frame_index) == (t_full.camera, t_full.frame_index)
    np.testing.assert_allclose(t.frame_K[0, 0] * 2, t_full.frame_K[0, 0])
    both = t.valid_frame & t_full.valid_frame
    # Same network pixels, same rays: the GT points agree up to one GT pixel's footprint.
    d = np.linalg.norm(t.gt_frame[both] - t_full.gt_frame[both], axis=-1) / t_full.gt_frame[both][:, 2]
    assert np.median(d) < 1e-3
