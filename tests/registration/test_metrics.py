"""Accuracy metrics (paper eqs. 11-15, plain distances) and pose errors, against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.geometry import rotation_from_axis_angle
from edgeagent.registration.metrics import GroundTruthCloud, cloud_errors, pose_errors, summarise


def test_cloud_errors_by_hand():
    gt = GroundTruthCloud(np.array([[0.0, 0, 0], [10, 0, 0], [50, 50, 0]]), aoi=(-1, -1, 20, 20))
    # Points 0.3 and 0.4 m from the GT; one outside the AOI is not counted; (50, 50) is cropped from the GT.
    d = gt.distances(np.array([[0.3, 0, 0], [10, 0.4, 0], [49.9, 50, 0]]))
    assert np.allclose(sorted(d), [0.3, 0.4])
    e = cloud_errors(d)
    assert e["mean_m"] == pytest.approx(0.35) and e["median_m"] == pytest.approx(0.35)
    assert e["std_m"] == pytest.approx(0.05) and e["rmse_m"] == pytest.approx(np.sqrt((0.09 + 0.16) / 2))
    assert e["points"] == 2
    assert np.isnan(cloud_errors(np.zeros(0))["rmse_m"])


def test_pose_errors():
    r_wc = rotation_from_axis_angle([0, 0, 1], 0.5)
    centre = np.array([1.0, 2.0, 30.0])
    cfw = np.column_stack([r_wc.T, -r_wc.T @ centre])
    e = pose_errors(centre + [0.03, 0.04, 0], r_wc @ rotation_from_axis_angle([1, 0, 0], np.radians(0.2)), cfw)
    assert e["centre_err_m"] == pytest.approx(0.05) and e["rotation_err_deg"] == pytest.approx(0.2)


def test_summarise_medians_skip_nan():
    rows = [{"rmse_m": 1.0}, {"rmse_m": float("nan")}, {"rmse_m": 3.0}, {"rmse_m": 2.0}]
    s = summarise(rows, ["rmse_m"])
    assert s["rmse_m"] == 2.0 and s["frames"] == 3


def test_far_points_measured_on_the_coarse_copy_within_its_bound():
    g = np.stack(np.meshgrid(np.arange(0, 10, 0.02), np.arange(0, 10, 0.02)), -1).reshape(-1, 2)
    gt = GroundTruthCloud(np.c_[g, np.zeros(len(g))])
    d = gt.distances(np.array([[5.01, 5.01, 0.5], [5.0, 5.0, 12.0]]))
    assert d[0] == pytest.approx(np.hypot(0.5, np.hypot(0.01, 0.01)), abs=1e-9)  # exact when near
    assert abs(d[1] - 12.0) < 0.13
