"""Conditions of the live frames (edgeagent/sim/conditions.py, ``sim generate --conditions / --lens``)."""

from __future__ import annotations

import hashlib
import json
import math
from datetime import datetime, timedelta, timezone
from pathlib import Path

import cv2
import numpy as np
import pytest

from edgeagent.errors import SimError
from edgeagent.sim import conditions as C
from edgeagent.sim.render import Intrinsics
from tests.fixtures.sim import TINY_CONDITIONS

SHANGHAI = (31.2304, 121.4737)
CST = timezone(timedelta(hours=8))


# ------------------------------------------------------------------------------------- pure models


def test_solar_noon_elevation_is_ninety_minus_latitude_plus_declination():
    # June solstice: declination +23.44 deg; solar noon in Shanghai is about 11:54 CST.
    el = max(C.solar_position(*SHANGHAI, datetime(2026, 6, 21, 11, m, tzinfo=CST))[1] for m in range(40, 60))
    assert el == pytest.approx(90.0 - SHANGHAI[0] + 23.44, abs=0.3)
    # December solstice: declination -23.44.
    el = max(C.solar_position(*SHANGHAI, datetime(2026, 12, 21, 11, m, tzinfo=CST))[1] for m in range(30, 60))
    assert el == pytest.approx(90.0 - SHANGHAI[0] - 23.44, abs=0.3)


def test_sun_rises_in_the_east_and_sets_in_the_west_at_the_equinox():
    morning = [C.solar_position(*SHANGHAI, datetime(2026, 3, 20, 5, 0, tzinfo=CST) + timedelta(minutes=m)) for m in range(180)]
    rise = next(p for p in morning if p[1] > 0)
    assert rise[0] == pytest.approx(90.0, abs=2.0)
    evening = [C.solar_position(*SHANGHAI, datetime(2026, 3, 20, 17, 0, tzinfo=CST) + timedelta(minutes=m)) for m in range(180)]
    sets = next(p for p in evening if p[1] < 0)
    assert sets[0] == pytest.approx(270.0, abs=2.0)
    # The site-frame vector: azimuth 90 (east) is +x.
    assert C.sun_vector(90.0, 0.0) == pytest.approx([1.0, 0.0, 0.0], abs=1e-12)


def test_daylight_and_twilight_levels():
    sun, sky = C.daylight(90.0, "clear")
    assert sun == pytest.approx(127_500 * math.exp(-0.21))
    assert sky == pytest.approx(16_300.0)
    sun, sky = C.daylight(30.0, "overcast")
    assert sun == 0.0 and sky == pytest.approx(300.0 + 21_000.0 * 0.5)
    assert C.twilight_illuminance(-6.0) == pytest.approx(3.4)
    assert C.twilight_illuminance(-40.0) == C.CITY_SKYGLOW_LX
    assert C.twilight_illuminance(0.0) == pytest.approx(800.0)


def test_koschmieder_transmission_is_five_percent_at_the_optical_range():
    assert float(C.fog_transmission(np.array([300.0]), 300.0)[0]) == pytest.approx(0.05, rel=1e-5)
    assert float(C.fog_transmission(np.array([np.inf]), 300.0)[0]) == 0.0
    # Contrast between two surfaces falls as t; both tend to the airlight.
    j = np.array([[[100.0] * 3, [300.0] * 3]], np.float32)
    rng_m = np.array([[50.0, 50.0]])
    out = C.apply_fog(j, rng_m, 100.0, airlight=1000.0)
    t = math.exp(-C.KOSCHMIEDER * 0.5)
    assert float(out[0, 1, 0] - out[0, 0, 0]) == pytest.approx(200.0 * t, rel=1e-5)
    assert float(out[0, 0, 0]) == pytest.approx(100.0 * t + 1000.0 * (1 - t), rel=1e-5)


def test_sensor_noise_is_shot_plus_read_noise():
    rng = np.random.default_rng(0)
    s = C.SENSOR
    flat = np.full((400, 400), 1000.0, np.float32)  # lux-equivalent
    t, gain = 1e-3, 4.0
    out = C.sensor_response(flat, t, gain, rng)
    e = 1000.0 * t * s.electrons_per_lux_s()
    assert float(out.mean()) == pytest.approx(e * gain / s.full_well_e, rel=0.01)
    assert float(out.std()) == pytest.approx(math.sqrt(e + s.read_noise(gain) ** 2) * gain / s.full_well_e, rel=0.03)


def test_auto_exposure_shutter_first_then_gain_to_its_limit():
    s = C.SENSOR
    t, g = C.auto_exposure(20_000.0, 0.0)
    assert g == 1.0 and s.t_min_s < t < s.t_max_s
    t, g = C.auto_exposure(5.0, 0.0)
    assert t == s.t_max_s and 1.0 < g < s.max_gain
    t, g = C.auto_exposure(1e-4, 0.0)
    assert t == s.t_max_s and g == s.max_gain
    # The gain limit reproduces the datasheet: 0.01 lux on the white chart at F1.2, 1/30 s -> 30 IRE.
    e = s.spec_reflectance * s.spec_lux * s.spec_t_s * s.electrons_per_lux_s(s.spec_f_number)
    assert e * s.max_gain / s.full_well_e == pytest.approx(0.30)


def test_parse_conditions():
    assert C.parse_conditions("all") == list(C.CONDITIONS)
    assert C.parse_conditions("fog, night") == ["fog", "night"]
    with pytest.raises(ValueError, match="snow"):
        C.parse_conditions("fog,snow")


def test_wide_lens_within_the_published_calibrations_and_per_camera():
    ks = [C.wide_lens(0, ci) for ci in range(3)]
    assert len(set(ks)) == 3
    for k1, k2 in ks:
        assert C.WIDE_K1[0] <= k1 <= C.WIDE_K1[1] and C.WIDE_K2[0] <= k2 <= C.WIDE_K2[1]
        Intrinsics.from_hfov(1920, 1080, 68.0, k1, k2)  # does not fold inside the image


def test_lens_wide_and_distortion_are_exclusive(tmp_path):
    from edgeagent.sim import generate

    with pytest.raises(SimError, match="--distortion"):
        generate(tmp_path / "x", "tiny", lens="wide", distortion=-0.1, progress=False)
    with pytest.raises(SimError, match="snow"):
        generate(tmp_path / "y", "tiny", conditions="snow", progress=False)
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


# -------------------------------------------------------------------------- a generated tiny site


def _hashes(root: Path, sub: str) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted((root / sub).rglob("*")) if p.is_file()}


def test_the_survey_and_gt_clouds_do_not_change_with_conditions(sim_tiny, sim_tiny_conditions):
    assert _hashes(sim_tiny, "survey") == _hashes(sim_tiny_conditions, "survey")
    a, b = (json.loads((d / "sim.json").read_text()) for d in (sim_tiny, sim_tiny_conditions))
    assert a["survey"] == b["survey"] and a["sun"] == b["sun"]
    for st in a["stages"]:
        assert hashlib.sha1((sim_tiny / st["cloud"]).read_bytes()).digest() == \
            hashlib.sha1((sim_tiny_conditions / st["cloud"]).read_bytes()).digest()
    assert "conditions" not in a and "condition" not in a["cameras"][0]["frames"][0]


def test_every_frame_records_its_condition(sim_tiny_conditions):
    meta = json.loads((sim_tiny_conditions / "sim.json").read_text())
    assert meta["conditions"]["names"] == TINY_CONDITIONS and meta["conditions"]["lens"] == "pinhole"
    cam = meta["cameras"][0]
    gt = json.loads((sim_tiny_conditions / cam["conditions_gt"]).read_text())["frames"]
    assert [f["condition"]["name"] for f in cam["frames"]] == TINY_CONDITIONS
    for f, g in zip(cam["frames"], gt, strict=True):
        c = f["condition"]
        assert g == {"file": Path(f["file"]).name, **c}
        when = datetime.fromisoformat(c["local_time"])
        az, el = C.solar_position(*SHANGHAI, when)
        assert (c["sun_azimuth_deg"], c["sun_elevation_deg"]) == pytest.approx((az, el), abs=1e-3)
        assert c["exposure"]["t_s"] > 0 and c["exposure"]["gain"] >= 1.0
        if c["name"] in ("clear", "overcast"):
            assert 8 <= when.hour < 17 and el > 0
        if c["name"] == "low-sun":
            assert 2.0 <= el <= 12.0 + 0.1
        if c["name"].startswith("night"):
            assert el < -18.0 and c["sky_lx"] == C.CITY_SKYGLOW_LX
        assert bool(c["lamps"]) == (c["name"] == "night")
        assert (c["fog_mor_m"] is not None) == (c["name"] == "fog")
        assert (c["sun_lx"] > 0) == (c["name"] in ("clear", "low-sun"))


def _green(site: Path, index: int) -> np.ndarray:
    return cv2.imread(str(site / "cameras" / "jib" / "frames" / f"{index:06d}.png"))[:, :, 1].astype(np.float64)


def test_fog_lowers_contrast_with_distance_as_koschmieder_says(sim_tiny_conditions):
    # Frames 0 (overcast) and 1 (fog) share a pose and the same kind of sky light: their texture contrast
    # differs by the fog's transmission t(range) times one exposure factor.
    meta = json.loads((sim_tiny_conditions / "sim.json").read_text())
    cam = meta["cameras"][0]
    mor = cam["frames"][1]["condition"]["fog_mor_m"]
    depth = np.load(sim_tiny_conditions / cam["gt_dir"] / "depth" / "000000.npy")
    from edgeagent.sim.colmap_text import read_model

    K = read_model(sim_tiny_conditions / cam["gt_dir"])[0][1]
    h, w = depth.shape
    ray = np.linalg.norm(K.backproject(np.arange(w)[None, :] + 0.5, np.arange(h)[:, None] + 0.5, 1.0), axis=-1)
    rng_m = depth * ray
    hp = [np.abs(g - cv2.GaussianBlur(g, (0, 0), 3.0)) for g in (_green(sim_tiny_conditions, 0), _green(sim_tiny_conditions, 1))]
    edges = np.percentile(rng_m[depth > 0], [5, 35, 65, 95])
    ratios, trans = [], []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        band = (depth > 0) & (rng_m >= lo) & (rng_m < hi)
        ratios.append(hp[1][band].mean() / hp[0][band].mean())
        trans.append(float(C.fog_transmission(np.array([0.5 * (lo + hi)]), mor)[0]))
    assert ratios[0] > ratios[1] > ratios[2], ratios
    per_t = np.array(ratios) / np.array(trans)
    assert per_t.max() / per_t.min() < 1.25, (ratios, trans)


def test_night_without_site_lights_is_noise_and_floodlit_night_is_not(sim_tiny_conditions):
    dark, lit = _green(sim_tiny_conditions, 2), _green(sim_tiny_conditions, 5)
    noise = [float(np.abs(cv2.Laplacian(g, cv2.CV_64F)).mean()) for g in (dark, lit)]
    assert noise[0] > 5 * noise[1]
