"""The frame-quality gate (edgeagent/registration/frame_quality.py) and its place in register_frame."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from edgeagent.config import Config, RegistrationConfig, SiteConfig
from edgeagent.registration import frame_quality as fq
from edgeagent.registration import register_frame


def _texture(seed: int = 0, h: int = 540, w: int = 960) -> np.ndarray:
    """A textured grey scene in [0, 1]: blurred random blobs at several scales."""
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w), np.float32)
    for s in (1.5, 4.0, 10.0):
        img += cv2.GaussianBlur(rng.standard_normal((h, w)).astype(np.float32), (0, 0), s) * s
    img = (img - img.min()) / (img.max() - img.min())
    return img


def _rgb(grey: np.ndarray) -> np.ndarray:
    return np.repeat(np.clip(grey * 255.0 + 0.5, 0, 255).astype(np.uint8)[..., None], 3, axis=2)


def test_thresholds_follow_from_sift_and_the_dog():
    assert pytest.approx(0.04 / 3) == fq.SIFT_CONTRAST
    # DoG of white noise: measured std over the derived gain.
    rng = np.random.default_rng(1)
    n = rng.standard_normal((600, 600)).astype(np.float32)
    d = cv2.GaussianBlur(n, (0, 0), fq.SIGMA) - cv2.GaussianBlur(n, (0, 0), fq.SIGMA * 2 ** (1 / 3))
    assert float(d[20:-20, 20:-20].std()) == pytest.approx(fq.DOG_NOISE_GAIN, rel=0.05)
    assert pytest.approx(22.2, abs=0.1) == 255 * fq.NOISE_MAX


def test_a_textured_day_frame_passes():
    q = fq.assess(_rgb(_texture()))
    assert q.reason is None and q.contrast_fraction > fq.LOW_CONTRAST_FRACTION


def test_black_frame_is_too_dark():
    q = fq.assess(_rgb(_texture() * 0.02))
    assert q.reason is not None and q.reason.startswith("too dark: mean luminance")


def test_noise_dominated_frame_is_too_dark():
    rng = np.random.default_rng(2)
    img = 0.45 + 0.05 * (_texture() - 0.5) + rng.normal(0.0, 30 / 255, (540, 960)).astype(np.float32)
    q = fq.assess(_rgb(img))
    assert q.reason is not None and q.reason.startswith("too dark: sensor noise"), q
    # The same scene with a little noise passes: it is the noise, not the scene.
    img = 0.45 + 0.5 * (_texture() - 0.5) + rng.normal(0.0, 2 / 255, (540, 960)).astype(np.float32)
    assert fq.assess(_rgb(img)).reason is None


def test_flat_frame_is_blank_and_washed_out_texture_is_low_contrast():
    flat = 0.5 + 0.02 * _texture()  # 5 grey levels of spread: a tarp over the lens
    q = fq.assess(_rgb(flat))
    assert q.reason is not None and q.reason.startswith("blank/occluded"), q
    fog = 0.45 + 0.4 * (_texture() - 0.5)  # tens of grey levels of spread, nothing sharp
    fog = cv2.GaussianBlur(fog, (0, 0), 2.0)
    q = fq.assess(_rgb(fog))
    assert q.reason is not None and q.reason.startswith("low contrast"), q
    assert fq.low_contrast_note(_rgb(fog)).startswith("; low-contrast frame")
    assert fq.low_contrast_note(_rgb(_texture())) == ""


def _frame(site, index: int) -> np.ndarray:
    bgr = cv2.imread(str(site / "cameras" / "jib" / "frames" / f"{index:06d}.png"))
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _cfg(site) -> Config:
    meta = json.loads((site / "sim.json").read_text())
    return Config(site=SiteConfig(aoi=tuple(meta["site"]["aoi"])), registration=RegistrationConfig(method="pnp"))


def test_night_frame_is_refused_with_its_reason(sim_tiny_conditions, reference_tiny):
    from edgeagent.survey.bundle import ReferenceBundle

    bundle = ReferenceBundle.load(reference_tiny)
    res = register_frame(_frame(sim_tiny_conditions, 2), bundle, list(bundle.image_names), _cfg(sim_tiny_conditions))
    assert res.status == "rejected" and res.reason.startswith("too dark"), res.reason
    assert res.world_from_camera is None and res.extras["frame_quality"]["noise"] > fq.NOISE_MAX


def test_low_sun_frame_still_registers(sim_tiny_conditions, reference_tiny):
    from edgeagent.registration.metrics import pose_errors
    from edgeagent.sim.colmap_text import read_model
    from edgeagent.survey.bundle import ReferenceBundle

    meta = json.loads((sim_tiny_conditions / "sim.json").read_text())
    cond = meta["cameras"][0]["frames"][3]["condition"]
    # The seeded draw is a morning one (07:03, 10.9 deg up, from the east-south-east): long shadows at
    # right angles to the survey's; the passing gate and pnp must still place it.
    assert cond["name"] == "low-sun" and 2.0 <= cond["sun_elevation_deg"] <= 12.1
    bundle = ReferenceBundle.load(reference_tiny)
    res = register_frame(_frame(sim_tiny_conditions, 3), bundle, list(bundle.image_names), _cfg(sim_tiny_conditions))
    assert res.ok, res.reason
    gt = {im.name: im.pose.matrix for im in read_model(sim_tiny_conditions / "cameras" / "jib" / "gt")[1]}
    pe = pose_errors(res.camera_centre, res.camera_rotation, gt["000003.png"])
    assert pe["centre_err_m"] < 0.25 and pe["rotation_err_deg"] < 2.0, pe


def _haze(t: float, seed: int = 3) -> np.ndarray:
    """The textured scene behind fog: ``I = J t + A (1 - t)`` (airlight A = 0.8) with 1 grey level of noise."""
    rng = np.random.default_rng(seed)
    return _texture() * t + 0.8 * (1 - t) + rng.normal(0.0, 1 / 255, (540, 960)).astype(np.float32)


def test_auto_contrast_equalises_a_hazed_frame_and_leaves_a_day_frame_as_it_was():
    from edgeagent.registration.pnp import sift_features

    day = _rgb(_texture())
    grey, f, eq = fq.sift_grey(day, contrast="auto")
    assert not eq and np.array_equal(grey, fq.sift_grey(day, contrast="none")[0]) and f == 1.0
    haze = _rgb(_haze(0.25))  # a quarter of the scene's contrast left
    q = fq.assess(haze)
    assert q.reason is not None and q.reason.startswith("low contrast (fog/haze?)") and not q.equalised, q
    q = fq.assess(haze, contrast="auto")
    assert q.reason is None and q.equalised and q.contrast_pixels >= 10 * 30, q
    assert len(sift_features(haze, contrast="auto").xy) > 100 * max(1, len(sift_features(haze).xy))
    with pytest.raises(ValueError, match="registration.contrast 'dehaze': not one of none, clahe, auto"):
        fq.sift_grey(day, contrast="dehaze")


def test_equalising_finds_no_scene_in_noise():
    """A stretch amplifies the noise with the scene: a blank frame stays blank, and a flat noisy one is refused
    for the noise the stretch made, though SIFT would find keypoints in both."""
    rng = np.random.default_rng(4)
    flat = 0.5 + 0.03 * (_texture() - 0.5)
    blank = _rgb(flat + rng.normal(0.0, 0.03, flat.shape).astype(np.float32))
    q = fq.assess(blank, contrast="auto")
    assert q.equalised and q.contrast_pixels >= 10 * 30 and q.reason.startswith("blank/occluded"), q
    noisy = _rgb(flat + rng.normal(0.0, 0.04, flat.shape).astype(np.float32))
    assert fq.assess(noisy).reason.startswith("blank/occluded")  # as it is: nothing passes SIFT's threshold
    q = fq.assess(noisy, contrast="auto")
    assert q.equalised and q.reason.startswith("too dark: sensor noise") and "after equalising" in q.reason, q
