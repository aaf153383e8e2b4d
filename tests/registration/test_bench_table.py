"""The registration benchmark's pure parts: the Table 1 layout and the ground-truth scale."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.bench.registration import PAPER, ROWS, format_table, gt_scale
from edgeagent.pointmap.base import ImageMapping, PairPointmaps


def test_table_lists_every_row_with_the_papers_figures():
    stats = {"time_s": 1.0, "mean_m": 0.1, "std_m": 0.2, "median_m": 0.3, "rmse_m": 0.4, "frames_ok": 2, "frames": 3,
             "centre_err_m": 0.5, "rot_err_deg": 0.6}
    methods = {key: dict(stats) for key, _, _ in ROWS}
    methods["pnp"].update(centre_err_m=0.02, rot_err_deg=0.03, cpu_s=0.5, n_points=100)
    doc = {"preset": "tiny", "frames": 3, "survey_choice": "retrieval", "notes": ["n1"], "methods": methods}
    text = format_table(doc)
    for _, label, _ in ROWS:
        assert label in text
    assert f"{PAPER['2dfm-ransac-sim3'][4]:5.3f}" in text and "2/3" in text
    assert "camera-centre error median 0.020 m" in text and "note: n1" in text


def test_gt_scale_recovers_the_pointmap_units():
    h, w = 24, 32
    vv, uu = np.mgrid[0:h, 0:w]
    depth_full = (20.0 + uu / 10.0).repeat(2, axis=0).repeat(2, axis=1)  # original image 2x the network
    m = ImageMapping(orig_w=2 * w, orig_h=2 * h, net_w=w, net_h=h, scale=0.5)
    xy = m.to_original(np.stack([uu.ravel(), vv.ravel()], 1))
    z = depth_full[np.rint(xy[:, 1]).astype(int), np.rint(xy[:, 0]).astype(int)].reshape(h, w)
    pts = np.stack([uu * 0.0, vv * 0.0, z], -1).astype(np.float32) / 7.0
    conf = np.full((h, w), 5.0, np.float32)
    pair = PairPointmaps(pts, pts, conf, conf, m, m, source="simulated")
    assert gt_scale(pair, depth_full, 3.0) == pytest.approx(7.0, rel=1e-5)
