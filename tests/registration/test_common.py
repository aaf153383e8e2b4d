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
