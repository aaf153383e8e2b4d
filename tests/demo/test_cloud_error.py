"""The demo's cloud error against the ground truth, on two hand-made PLY files (no demo run)."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.demo import cloud_error_vs_gt
from edgeagent.export import write_ply


def test_distances_from_the_exported_points_to_the_densest_gt_cloud(tmp_path):
    (tmp_path / "gt").mkdir()
    rgb = np.zeros((2, 3), np.uint8)
    write_ply(tmp_path / "gt" / "cloud_0.ply", np.array([[5.0, 5, 5], [6, 5, 5]]), rgb)  # not the last: unused
    write_ply(tmp_path / "gt" / "cloud_1.ply", np.array([[0.0, 0, 0], [1, 0, 0]]), rgb)
    write_ply(tmp_path / "site.ply", np.array([[0.0, 0, 0.1], [1, 0, 0.3]]), rgb)
    err = cloud_error_vs_gt(tmp_path / "site.ply", tmp_path)
    assert err["points"] == 2
    assert err["median_m"] == pytest.approx(0.2, abs=1e-6) and err["mean_m"] == pytest.approx(0.2, abs=1e-6)
    assert err["rmse_m"] == pytest.approx(np.sqrt(0.05), abs=1e-6)
    assert cloud_error_vs_gt(tmp_path / "site.ply", tmp_path / "nothing") == {}
