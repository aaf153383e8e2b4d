"""End to end on the tiny simulated site: real SfM bundle (``reference_tiny``), real frames, GT poses.

pnp: SIFT on the rendered frame -> the bundle's tie points -> pycolmap P4Pf. 2dfm-ransac: the simulated
pointmap model (GT geometry through its documented error model) -> mutual NN -> tie points -> Sim3.
Tolerances are honest for the tiny preset (960x540 frames, 800x600 survey photos, SfM tie points): the
measured errors are a few centimetres; the bounds leave room for seeds and the SfM build.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from edgeagent.config import Config, RegistrationConfig, SiteConfig
from edgeagent.oneshot import read_rgb
from edgeagent.registration import register_frame
from edgeagent.registration.metrics import GroundTruthCloud, cloud_errors, pose_errors


@pytest.fixture(scope="module")
def site(sim_tiny):
    from edgeagent.bench.registration import Site

    return Site(Path(sim_tiny))


@pytest.fixture(scope="module")
def bundle(reference_tiny):
    from edgeagent.survey.bundle import ReferenceBundle

    return ReferenceBundle.load(reference_tiny)


@pytest.fixture(scope="module")
def candidates(site, bundle):
    """Retrieved survey images (best first) for the first and the last frame."""
    from edgeagent.retrieval.retriever import Retriever

    retriever = Retriever(bundle, top_k=3)
    frames = [site.frames[0], site.frames[-1]]
    return [(f, [c.name for c in retriever.query(read_rgb(f["file"]))]) for f in frames]


def test_pnp_pose_against_ground_truth(site, bundle, candidates):
    cfg = Config(site=SiteConfig(aoi=site.aoi))
    for frame, names in candidates:
        res = register_frame(read_rgb(frame["file"]), bundle, names, cfg, method="pnp")
        assert res.ok, res.reason
        err = pose_errors(res.camera_centre, res.camera_rotation, frame["cam_from_world"])
        assert err["centre_err_m"] < 0.15, err
        assert err["rotation_err_deg"] < 0.3, err
        assert res.extras["focal_px"] == pytest.approx(frame["params"][0], rel=0.02)
        assert res.extras["reproj_rmse_px"] < 2.0
        # The sparse cloud of the current scene lies on the GT surfaces (triangulated, filtered).
        if len(res.cloud_xyz) >= 20:
            gt = site.gt_cloud(frame["stage"])
            assert np.median(gt.distances(res.cloud_xyz)) < 0.25


def test_register_cli_pnp_json_and_ply(site, reference_tiny, candidates, tmp_path, capsys):
    from edgeagent.cli import main

    frame, names = candidates[0]
    out = tmp_path / "cloud.ply"
    rc = main(["register", "--reference", str(reference_tiny), "--image", str(frame["file"]),
               "--method", "pnp", "--survey-image", names[0], "--out", str(out), "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert rc == 0, doc["reason"]
    assert {"status", "reason", "method", "survey_image", "camera_centre", "world_from_camera", "metrics"} <= set(doc)
    assert doc["status"] == "ok" and doc["method"] == "pnp" and doc["survey_image"] == names[0]
    err = pose_errors(np.array(doc["camera_centre"]), np.array(doc["world_from_camera"])[:3, :3], frame["cam_from_world"])
    assert err["centre_err_m"] < 0.15
    if doc["metrics"]["cloud_points"]:
        from edgeagent.export import read_ply

        xyz, _ = read_ply(out)
        assert len(xyz) == doc["metrics"]["cloud_points"]


def test_register_cli_bad_inputs(reference_tiny, tmp_path, capsys):
    from edgeagent.cli import main

    assert main(["register", "--reference", str(reference_tiny), "--image", str(tmp_path / "none.png")]) == 2
    assert "none.png" in capsys.readouterr().err
    img = tmp_path / "grey.png"
    import cv2

    cv2.imwrite(str(img), np.full((120, 160, 3), 90, np.uint8))
    assert main(["register", "--reference", str(reference_tiny), "--image", str(img), "--survey-image", "nope.jpg"]) == 2
    assert "nope.jpg" in capsys.readouterr().err
    # A featureless frame is a rejection (exit 1), never a pose.
    rc = main(["register", "--reference", str(reference_tiny), "--image", str(img), "--method", "pnp",
               "--survey-image", "orbit30_000.jpg", "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert rc == 1 and doc["status"] == "rejected" and doc["world_from_camera"] is None
    assert main(["register", "--reference", str(reference_tiny), "--image", str(img), "--method", "2dfm-ransac",
                 "--survey-image", "orbit30_000.jpg"]) == 2
    assert "--model" in capsys.readouterr().err


def _simulated(sim_tiny):
    from edgeagent.sim.pointmap_model import SimulatedPointmap

    return SimulatedPointmap(sim_tiny)


def test_2dfm_ransac_against_ground_truth(sim_tiny, site, bundle, candidates):
    source = _simulated(sim_tiny)
    cfg = Config(site=SiteConfig(aoi=site.aoi),
                 registration=RegistrationConfig(method="2dfm-ransac", cross_check=True))
    for frame, names in candidates:
        res = register_frame(read_rgb(frame["file"]), bundle, names, cfg, source)
        assert res.ok, res.reason
        assert res.simulated
        err = pose_errors(res.camera_centre, res.camera_rotation, frame["cam_from_world"])
        assert err["centre_err_m"] < 0.5, err
        assert err["rotation_err_deg"] < 1.0, err
        gt = GroundTruthCloud(*_gt(site, frame))
        d = gt.distances(res.cloud_xyz)
        stats = cloud_errors(d)
        # Under the honest pointmap model (issue 15) a few percent of the cloud are gross outliers the
        # confidence threshold lets through (flying pixels, random ones in easy-looking places): they set
        # the RMSE (~2 m here), whatever the registration does. The bulk is what the registration decides.
        assert stats["median_m"] < 0.35, stats
        assert np.mean(d < 0.5) > 0.85, stats
        assert 0 < len(res.cloud_xyz) <= cfg.registration.max_points
        cc = res.extras["cross_check"]
        assert "centre_m" in cc and cc["centre_m"] < 0.6, cc


def _gt(site, frame):
    from edgeagent.sim.cloud import read_ply

    pts, _, _ = read_ply(site.dir / "gt" / f"cloud_{frame['stage']}.ply")
    return pts, site.aoi


def test_register_cli_2dfm_with_simulated_model(sim_tiny, reference_tiny, candidates, tmp_path, capsys):
    _simulated(sim_tiny)
    from edgeagent.cli import main

    frame, names = candidates[0]
    out = tmp_path / "dense.ply"
    rc = main(["register", "--reference", str(reference_tiny), "--image", str(frame["file"]), "--method",
               "2dfm-ransac", "--sim", str(sim_tiny), "--survey-image", names[0], "--out", str(out), "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert rc == 0, doc["reason"]
    assert doc["simulated"] is True and doc["method"] == "2dfm-ransac"
    assert doc["metrics"]["n_inliers"] >= 30 and doc["metrics"]["scale"] > 0
    from edgeagent.export import read_ply

    xyz, rgb = read_ply(out)
    assert len(xyz) == doc["metrics"]["cloud_points"] > 1000 and rgb.std() > 0  # coloured from the frame


def test_tie_point_index_built_once_per_bundle(bundle):
    from edgeagent.registration.dfm_ransac import tie_point_index

    name = bundle.image_names[0]
    a = tie_point_index(bundle, name)
    assert tie_point_index(bundle, name) is a
    assert len(a) == len(bundle.tie_points(name).xy) > 0


def _accepted_at(centre, rotation):
    from edgeagent.records import RegistrationResult

    wfc = np.eye(4)
    wfc[:3, :3], wfc[:3, 3] = rotation, centre
    return RegistrationResult(status="ok", method="pnp", world_from_camera=wfc, camera_centre=np.asarray(centre, float),
                              camera_rotation=np.asarray(rotation, float), extras={"focal_px": 1000.0})


def test_a_sim3_alone_where_pnp_refused_is_held_against_the_cameras_recent_poses(sim_tiny, site, bundle, candidates):
    """2dfm-ransac with pose_refine = pnp: where pnp refused the frame the Sim3 stands alone, and it is refused
    when it is not a pose the camera's mount allows from its recent accepted poses (the crane's slewing circle,
    a fixed camera's pose, a PTZ camera's centre); a Sim3 that agrees with them is kept."""
    from edgeagent.records import RegistrationResult
    from edgeagent.registration.camera_history import CameraHistory

    source = _simulated(sim_tiny)
    cfg = Config(site=SiteConfig(aoi=site.aoi), registration=RegistrationConfig(method="2dfm-ransac", pose_refine="pnp"))
    frame, names = candidates[0]
    rgb = read_rgb(frame["file"])
    refused = RegistrationResult(status="rejected", method="pnp", reason="too few inliers: 24 < registration.min_inliers = 30")
    alone = register_frame(rgb, bundle, names, cfg, source, pnp_result=refused)
    assert alone.ok and alone.gate == "sim3", alone.reason
    centre, rotation = alone.camera_pose()
    mast = json.loads((Path(sim_tiny) / "sim.json").read_text())["crane"]["mast_xy"]

    def history(mount, shift, n=3):
        hist = CameraHistory(mount, 10, mast if mount == "crane" else ())
        for _ in range(n):
            hist.accept(_accepted_at(centre + np.asarray(shift, float), rotation))
        return hist

    # Recent poses where the Sim3 puts the camera: kept, the same pose and cloud.
    for mount in ("crane", "fixed", "ptz"):
        same = register_frame(rgb, bundle, names, cfg, source, pnp_result=refused, history=history(mount, [0, 0, 0]))
        assert same.ok, (mount, same.reason)
        assert np.allclose(same.camera_centre, centre) and len(same.cloud_xyz) == len(alone.cloud_xyz)
    # A crane camera 1 m below the height it keeps: refused, naming the slewing circle and pnp's refusal.
    low = register_frame(rgb, bundle, names, cfg, source, pnp_result=refused, history=history("crane", [0, 0, 1.0]))
    assert low.status == "rejected" and low.camera_centre is None and len(low.cloud_xyz) == 0
    assert "Sim3 alone (too few inliers: 24" in low.reason and "off its slewing circle" in low.reason, low.reason
    assert "height -1.00 m" in low.reason and "registration.max_pose_jump_m = 0.5" in low.reason
    from edgeagent.bench.conditions import reason_kind

    assert reason_kind(low.reason) == "Sim3 alone: pose jump"  # the conditions bench's rejected column
    # A slew moves a crane camera along its circle: a history elsewhere on the circle is no jump.
    d = centre[:2] - np.asarray(mast, float)
    turn = _turn2d(0.5)
    along = np.array([*(turn @ d - d), 0.0])
    assert register_frame(rgb, bundle, names, cfg, source, pnp_result=refused, history=history("crane", along)).ok
    # Fixed and PTZ cameras do not move: 1 m off their recent centre is refused; a fewer-than-3 history decides nothing.
    for mount in ("fixed", "ptz"):
        moved = register_frame(rgb, bundle, names, cfg, source, pnp_result=refused, history=history(mount, [1.0, 0, 0]))
        assert moved.status == "rejected" and f"({mount} mount)" in moved.reason, moved.reason
        young = register_frame(rgb, bundle, names, cfg, source, pnp_result=refused, history=history(mount, [1.0, 0, 0], n=2))
        assert young.ok
    # The Sim3 alone by choice (pose_refine = none, the paper's method) is not held against the history.
    paper = Config(site=cfg.site, registration=RegistrationConfig(method="2dfm-ransac", pose_refine="none"))
    assert register_frame(rgb, bundle, names, paper, source, history=history("fixed", [1.0, 0, 0])).ok


def _turn2d(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])
