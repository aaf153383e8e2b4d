"""What pnp and dfm_ransac share: the stage timer and the acceptance thresholds."""

from __future__ import annotations

import time

from edgeagent.config import RegistrationConfig
from edgeagent.registration.common import StageTimer, check_thresholds


def test_stage_timer_books_each_lap_and_adds_repeats():
    timings = {"a": 1.0}
    lap = StageTimer(timings).lap
    time.sleep(0.01)
    lap("a")
    lap("b")
    time.sleep(0.01)
    lap("b")
    assert timings["a"] >= 1.0 + 9.0
    assert 9.0 <= timings["b"] < 1000.0
    assert set(timings) == {"a", "b"}


def test_check_thresholds_names_the_first_failing_key():
    reg = RegistrationConfig()
    assert check_thresholds(reg.min_inliers, 1.0, 0.0, 0.0, reg) == ""
    assert "registration.min_inliers" in check_thresholds(reg.min_inliers - 1, 1.0, 0.0, 0.0, reg)
    assert "registration.min_inlier_ratio" in check_thresholds(reg.min_inliers, 0.0, 0.0, 0.0, reg)
    assert "registration.max_inlier_rmse_m" in check_thresholds(reg.min_inliers, 1.0, float("nan"), 0.0, reg)
    assert "registration.max_scale_spread" in check_thresholds(reg.min_inliers, 1.0, 0.0, 9.0, reg)


def test_depth_consistency_mask_drops_confident_outliers_and_flying_pixels_keeps_the_surface():
    import numpy as np

    from edgeagent.registration.common import depth_consistency_mask

    # A 128x96 pointmap of two fronto-parallel planes (40 and 55 units) split at column 64, 0.5 % depth noise;
    # every pixel "confident". Gross outliers: 3 % of pixels with depth x (1 +- U(0.15, 0.8)); flying pixels:
    # the edge columns blended U(0, 1) of the way to the other side. The mask sees only the pointmap.
    rng = np.random.default_rng(0)
    h, w = 96, 128
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    z = np.where(uu < 64, 40.0, 55.0) * (1 + rng.normal(0, 0.005, (h, w)))
    out = rng.random((h, w)) < 0.03
    out[:, 63:65] = False
    z[out] *= 1 + rng.choice([-1, 1], out.sum()) * rng.uniform(0.15, 0.8, out.sum())
    flying = np.zeros((h, w), bool)
    flying[:, 63:65] = rng.random((h, 2)) < 0.5  # half the edge pixels, as the site profile
    z[flying] = 40.0 + rng.uniform(0.2, 0.8, flying.sum()) * 15.0
    bad = out | flying
    f = 100.0
    pts = np.stack([(uu - w / 2) * z / f, (vv - h / 2) * z / f, z], -1).astype(np.float32)
    valid = np.ones((h, w), bool)
    mask, info = depth_consistency_mask(pts, valid)
    assert (~mask[out]).mean() > 0.95  # random gross outliers removed
    assert (~mask[flying]).mean() > 0.9  # flying pixels removed
    assert mask[~bad].mean() > 0.95  # the true surface kept
    assert 0.002 < info["noise_rel"] < 0.01  # the map's own noise, estimated from the map
    # Invalid pixels are never kept.
    valid[:10] = False
    mask2, _ = depth_consistency_mask(pts, valid)
    assert not mask2[:10].any()
