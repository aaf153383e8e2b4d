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


def _georef(scale=1.01, yaw_deg=10.0, shift=(3.0, -2.0, 42.0)):
    from edgeagent.bench.georef import Georef

    a = np.deg2rad(yaw_deg)
    m = np.eye(4)
    m[:3, :3] = scale * np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    m[:3, 3] = shift
    return Georef(m, {"identity": False, "fit": "test"})


def test_the_error_of_a_cloud_in_another_frame_is_taken_after_carrying_it_back(tmp_path):
    (tmp_path / "gt").mkdir()
    rgb = np.zeros((2, 3), np.uint8)
    gt = np.array([[0.0, 0, 0], [1, 0, 0]])
    write_ply(tmp_path / "gt" / "cloud_0.ply", gt, rgb)
    g = _georef()
    m = g.site_from_bundle
    # The same points, 0.1 m and 0.3 m above the GT, written in the bundle's frame.
    site = gt + [[0, 0, 0.1], [0, 0, 0.3]]
    in_bundle = np.linalg.solve(m[:3, :3], (site - m[:3, 3]).T).T
    write_ply(tmp_path / "site.ply", in_bundle, rgb)
    assert cloud_error_vs_gt(tmp_path / "site.ply", tmp_path)["median_m"] > 40  # as the bundle's frame has it
    assert cloud_error_vs_gt(tmp_path / "site.ply", tmp_path, g)["median_m"] == pytest.approx(0.2, abs=1e-6)


def test_the_masts_and_the_aoi_are_written_in_the_bundles_frame(tmp_path):
    import json
    import tomllib

    from edgeagent.demo import render_config

    (tmp_path / "sim.json").write_text(json.dumps({"site": {"aoi": [-40.0, -30.0, 40.0, 30.0]}}))
    cams = [{"name": "jib", "url": "rtsp://127.0.0.1:8554/jib", "mount": "crane", "interval_s": 8.0,
             "mast_xy": [24.0, -20.0], "jib_radius_m": 16.0, "_height_m": 30.2},
            {"name": "mast", "url": "rtsp://127.0.0.1:8554/mast", "mount": "ptz", "interval_s": 8.0}]
    g = _georef()
    same = tomllib.loads(render_config({}, state_dir=tmp_path, reference=tmp_path, sim_dir=tmp_path, cameras=cams,
                                       pointmap="none"))
    moved = tomllib.loads(render_config({}, state_dir=tmp_path, reference=tmp_path, sim_dir=tmp_path, cameras=cams,
                                        pointmap="none", georef=g))
    assert same["cameras"][0]["mast_xy"] == [24.0, -20.0] and same["cameras"][0]["jib_radius_m"] == 16.0
    assert "_height_m" not in same["cameras"][0] and "_height_m" not in moved["cameras"][0]
    jib = moved["cameras"][0]
    # Carried back by the similarity, the bundle-frame mast at the camera's height is the simulator's.
    back = g.points(np.array([*jib["mast_xy"], 30.2 - 42.0]))[0]
    assert back[:2] == pytest.approx([24.0, -20.0], abs=1e-3)
    assert jib["jib_radius_m"] == pytest.approx(16.0 / 1.01, abs=1e-3)
    assert "mast_xy" not in moved["cameras"][1]
    x0, y0, x1, y1 = moved["site"]["aoi"]
    m = g.site_from_bundle
    corners = np.array([[x, y, 0.0] for x in (-40.0, 40.0) for y in (-30.0, 30.0)])
    in_bundle = np.linalg.solve(m[:3, :3], (corners - m[:3, 3]).T).T
    # The bundle-frame box holds every corner of the simulator's AOI, and no more than a rotated box needs.
    assert np.all(in_bundle[:, 0] >= x0 - 1e-3) and np.all(in_bundle[:, 0] <= x1 + 1e-3)
    assert np.all(in_bundle[:, 1] >= y0 - 1e-3) and np.all(in_bundle[:, 1] <= y1 + 1e-3)
    assert (x1 - x0) < 80.0 / 1.01 * 1.2 and (x0, y0, x1, y1) != (-40.0, -30.0, 40.0, 30.0)
