"""survey build on the simulator's tiny site against its ground truth (real pycolmap SfM)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from edgeagent.errors import BadInputError, SurveyError
from edgeagent.survey.bundle import ReferenceBundle
from edgeagent.survey.evaluate import evaluate_against_sim, mesh_distances, surface_distances
from edgeagent.survey.georef import read_centres_csv


def _gt_cloud(site: Path) -> np.ndarray:
    import open3d as o3d

    return np.asarray(o3d.io.read_point_cloud(str(site / "gt" / "cloud_0.ply")).points)


def _same_build(report: dict, **changes):
    """Options of the fixture's build (so its work folder is reused) with ``changes``, no descriptors."""
    from edgeagent.survey.build import BuildOptions

    keep = {k: report["options"][k] for k in ("max_features", "max_image_size", "sift_first_octave", "mapper")}
    return BuildOptions(**keep, work=report["work_dir"], describe=None, **changes)


def test_tiny_survey_registers_its_images(reference_tiny_report, reference_tiny):
    r = reference_tiny_report
    assert r["images_usable"] >= 10
    assert r["registered_fraction"] >= 0.9, r["left_out"]
    assert r["georeference"]["method"] == "centres" and r["georeference"]["fit"] == "sim3"
    b = ReferenceBundle.load(reference_tiny)
    assert len(b) == r["images_registered"]
    assert all(len(b.tie_points(n).xy) > 100 for n in b.image_names)


def test_camera_centres_match_ground_truth(reference_tiny, sim_tiny):
    gt = read_centres_csv(Path(sim_tiny) / "survey" / "gt" / "centres.csv")
    b = ReferenceBundle.load(reference_tiny)
    err = np.array([np.linalg.norm(b.camera(n).centre - gt[n]) for n in b.image_names])
    assert np.median(err) <= 0.10, err
    assert evaluate_against_sim(reference_tiny, sim_tiny)["centre_error_median_m"] == pytest.approx(np.median(err), abs=1e-4)
    # The manifest's residuals are the same quantity, measured at fit time.
    assert b.manifest["georeference"]["residuals"]["median_m"] == pytest.approx(np.median(err), abs=1e-3)


def test_tie_points_lie_on_the_ground_truth_surface(reference_tiny, sim_tiny):
    b = ReferenceBundle.load(reference_tiny)
    d = mesh_distances(b.points_xyz, Path(sim_tiny) / "gt" / "mesh_0.ply")
    assert np.median(d) <= 0.05, np.percentile(d, [50, 90])
    assert np.percentile(d, 90) <= 0.5
    figures = evaluate_against_sim(reference_tiny, sim_tiny)
    assert figures["scored_against"] == "gt/mesh_0.ply" and figures["points_scored"] == len(d)
    assert figures["tie_point_error_median_m"] == pytest.approx(np.median(d), abs=1e-4)
    # The cloud-based measure (sites from before the mesh) agrees where the cloud covers the surface.
    cloud = _gt_cloud(Path(sim_tiny))
    near = cKDTree(cloud).query(b.points_xyz, distance_upper_bound=0.05)[0] < 0.05
    assert near.mean() > 0.2
    assert np.median(surface_distances(b.points_xyz[near], cloud)) == pytest.approx(np.median(d[near]), abs=0.01)


def test_mesh_distance_hand_case(sim_tiny):
    from edgeagent.sim.scene import build_site

    site = build_site(json.loads((Path(sim_tiny) / "sim.json").read_text())["seed"])
    boxes = [b for b in site.boxes[1:] if b.present(0)]
    # A spot of open ground at least 4 m from every box: there the ground (z = 0) is the nearest surface.
    spot = next(
        (x, y)
        for x in np.arange(-38.0, 38.0, 1.0)
        for y in np.arange(-28.0, 28.0, 1.0)
        if all(max(b.lo[0] - x, x - b.hi[0], b.lo[1] - y, y - b.hi[1]) > 4.0 for b in boxes)
    )
    pts = np.array([[*spot, 1.0], [*spot, 0.0], [*spot, 3.5]])
    np.testing.assert_allclose(mesh_distances(pts, Path(sim_tiny) / "gt" / "mesh_0.ply"), [1.0, 0.0, 3.5], atol=1e-5)


def test_camera_frame_convention_matches_gt_projection(reference_tiny):
    """Tie points reproject onto their keypoints through SurveyCamera (K, dist, cam_from_world)."""
    import cv2

    b = ReferenceBundle.load(reference_tiny)
    name = b.image_names[0]
    cam, tp = b.camera(name), b.tie_points(name)
    rvec, _ = cv2.Rodrigues(cam.cam_from_world[:, :3])
    uv, _ = cv2.projectPoints(tp.xyz, rvec, cam.cam_from_world[:, 3], cam.K, cam.dist)
    err = np.linalg.norm(uv.reshape(-1, 2) - tp.xy, axis=1)
    assert np.median(err) < 1.0


def test_rebuild_resumes_from_the_work_folder(reference_tiny_report, sim_tiny, tmp_path):
    from edgeagent.survey.build import Progress, build_survey

    site = Path(sim_tiny)
    opts = _same_build(reference_tiny_report, georef=str(site / "survey" / "gt" / "centres.csv"))
    r = build_survey(site / "survey" / "images", tmp_path / "ref2", opts, progress=Progress(quiet=True))
    assert r["resumed"] == ["extract", "match", "map"]
    assert r["images_registered"] == reference_tiny_report["images_registered"]


def test_gps_build_puts_the_cameras_at_their_gt_centres(reference_tiny_report, sim_tiny, tmp_path):
    """`survey build --gps` on exact EXIF GPS (the sim's photos rewritten with the ``exact`` GPS model,
    resuming the fixture's SfM): the bundle's frame is ENU about the mean GPS position, i.e. the GT site
    frame (ENU about geo_origin) moved to that origin."""
    from edgeagent.sim.generate import rewrite_survey_gps
    from edgeagent.sim.gps import EXACT
    from edgeagent.survey.georef import enu_to_lla, lla_to_enu

    site = Path(sim_tiny)
    images = rewrite_survey_gps(site, tmp_path / "exact" / "images", EXACT)
    opts = reference_tiny_report["options"]
    cmd = [sys.executable, "-m", "edgeagent", "survey", "build", "--images", str(images),
           "--out", str(tmp_path / "ref"), "--gps", "--work", reference_tiny_report["work_dir"], "--describe", "none",
           "--max-features", str(opts["max_features"]), "--sift-first-octave", str(opts["sift_first_octave"]),
           "--json"]  # fmt: skip
    run = subprocess.run(cmd, capture_output=True, text=True, check=True)
    report = json.loads(run.stdout)
    assert report["resumed"] == ["extract", "match", "map"] and report["no_exif_focal"] == [], run.stderr[-2000:]
    assert report["images_registered"] == reference_tiny_report["images_registered"]
    b = ReferenceBundle.load(tmp_path / "ref")
    assert b.manifest["georeference"]["method"] == "gps" and b.crs.startswith("WGS 84 / topocentric ENU about")
    # A real CRS: the topocentric ENU frame about the GPS centroid, as a WKT pyproj reads back.
    import pyproj

    topo = pyproj.CRS.from_wkt(b.crs_wkt)
    assert topo.is_projected and b.origin.tolist() == [0.0, 0.0, 0.0]
    geo = json.loads((site / "sim.json").read_text())["geo_origin"]
    gt = read_centres_csv(site / "survey" / "gt" / "centres.csv")
    names = b.image_names
    gt_lla = enu_to_lla(np.array([gt[n] for n in names]), [geo["lat"], geo["lon"], geo["alt_m"]])
    expected = lla_to_enu(gt_lla, b.manifest["origin_lla"])
    err = np.linalg.norm(np.array([b.camera(n).centre for n in names]) - expected, axis=1)
    assert np.median(err) <= 0.05 and err.max() <= 0.10, err  # measured: 0.0095 m, 0.023 m
    # The two tangent planes are 1e-5 rad apart: a shift by the origin's ENU position is the same to 1 mm.
    shift = lla_to_enu(np.array([[geo["lat"], geo["lon"], geo["alt_m"]]]), b.manifest["origin_lla"])[0]
    assert np.abs(np.array([gt[n] for n in names]) + shift - expected).max() < 1e-3


def test_too_few_georef_items_leave_no_bundle(reference_tiny_report, sim_tiny, tmp_path):
    from edgeagent.survey.build import Progress, build_survey

    site = Path(sim_tiny)
    lines = (site / "survey" / "gt" / "centres.csv").read_text().splitlines()
    few = tmp_path / "two.csv"
    few.write_text("\n".join(lines[:3]) + "\n")
    out = tmp_path / "ref"
    with pytest.raises(BadInputError, match=r"two\.csv: 2 usable camera centres .* at least 3"):
        build_survey(site / "survey" / "images", out, _same_build(reference_tiny_report, georef=str(few)),
                     progress=Progress(quiet=True))
    # Centres shuffled between images: no similarity explains them.
    rows = [r.split(",") for r in lines[1:]]
    xyz = [r[1:] for r in rows]
    shuffled = tmp_path / "shuffled.csv"
    shuffled.write_text("\n".join(",".join([r[0], *xyz[(i * 5 + 3) % len(xyz)]]) for i, r in enumerate(rows)) + "\n")
    with pytest.raises(SurveyError, match=r"shuffled\.csv: .*(agree within|residuals too large)"):
        build_survey(site / "survey" / "images", out, _same_build(reference_tiny_report, georef=str(shuffled)),
                     progress=Progress(quiet=True))
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["shuffled.csv", "two.csv"]


def test_info_cli_reports_the_bundle(reference_tiny):
    out = subprocess.run(
        [sys.executable, "-m", "edgeagent", "survey", "info", str(reference_tiny), "--json"],
        capture_output=True, text=True, check=True,
    )
    info = json.loads(out.stdout)
    b = ReferenceBundle.load(reference_tiny)
    assert info["registered_images"] == len(b) and info["points"] == len(b.point_ids)
    assert info["mean_track_length"] > 2.0 and 0 < info["mean_reprojection_error_px"] < 2.0
    assert info["georeference"]["method"] == "centres"
    assert info["georeference"]["residuals"]["median_m"] <= 0.10
    assert len(info["bounds_m"]["min"]) == 3
    human = subprocess.run([sys.executable, "-m", "edgeagent", "survey", "info", str(reference_tiny)],
                           capture_output=True, text=True, check=True)
    assert "registered" in human.stderr and human.stdout == ""


def test_import_of_the_colmap_model_reproduces_the_bundle(reference_tiny, sim_tiny, tmp_path):
    from edgeagent.survey.build import BuildOptions, Progress
    from edgeagent.survey.importer import import_colmap

    site = Path(sim_tiny)
    r = import_colmap(reference_tiny / "sparse", site / "survey" / "images", tmp_path / "imp",
                      BuildOptions(georef=str(site / "survey" / "gt" / "centres.csv"), describe=None),
                      progress=Progress(quiet=True))
    a, b = ReferenceBundle.load(reference_tiny), ReferenceBundle.load(tmp_path / "imp")
    assert a.image_names == b.image_names
    # Already in the site frame: the fitted similarity is the identity.
    assert np.allclose(np.asarray(b.manifest["georeference"]["model_to_site"]), np.eye(4), atol=1e-3)
    assert r["snapped_keypoints"] > 0.5 * r["keypoints"]
    name = a.image_names[0]
    ka, kb = a.keypoints(name), b.keypoints(name)
    assert np.allclose(ka.xy, kb.xy, atol=1e-3) and np.array_equal(ka.point3d_ids, kb.point3d_ids)
    # OpenCV descriptors at the keypoints agree with pycolmap's for most keypoints.
    da, db = ka.descriptors.astype(np.float32), kb.descriptors.astype(np.float32)
    cos = (da * db).sum(1) / (np.linalg.norm(da, axis=1) * np.linalg.norm(db, axis=1) + 1e-9)
    assert np.median(cos) > 0.8


def test_gcp_georeference_recovers_a_known_similarity(reference_tiny, tmp_path):
    """GCPs (name,x,y,z + image,gcp,u,v) triangulated in a model moved by a known Sim3 bring it back."""
    import pycolmap

    from edgeagent.geometry import rotation_from_axis_angle, sim3_matrix
    from edgeagent.survey.build import BuildOptions, Progress
    from edgeagent.survey.georef_apply import apply_sim3, georeference_model

    b = ReferenceBundle.load(reference_tiny)
    rec = pycolmap.Reconstruction(str(reference_tiny / "sparse"))
    rng = np.random.default_rng(5)
    long_tracks = [pid for pid in b.point_ids if rec.point3D(int(pid)).track.length() >= 4]
    chosen = rng.choice(long_tracks, 8, replace=False)
    gcps, obs = ["name,x,y,z"], ["image,gcp,u,v"]
    for k, pid in enumerate(chosen):
        p = rec.point3D(int(pid))
        gcps.append(f"G{k},{p.xyz[0]:.4f},{p.xyz[1]:.4f},{p.xyz[2]:.4f}")
        for el in p.track.elements:
            im = rec.image(el.image_id)
            u, v = np.asarray(im.points2D[el.point2D_idx].xy) - 0.5
            obs.append(f"{im.name},G{k},{u:.3f},{v:.3f}")
    (tmp_path / "gcps.csv").write_text("\n".join(gcps) + "\n")
    (tmp_path / "obs.csv").write_text("\n".join(obs) + "\n")
    moved = sim3_matrix(0.3, rotation_from_axis_angle([0.2, 1.0, -0.4], 2.0), [4.0, -7.0, 11.0])
    apply_sim3(rec, moved)
    opts = BuildOptions(georef=str(tmp_path / "gcps.csv"), gcp_observations=str(tmp_path / "obs.csv"))
    georef, frame = georeference_model(rec, Path("."), opts, progress=Progress(quiet=True))
    assert georef["method"] == "gcp" and georef["inliers"] == 8 and frame["crs"] == "local"
    assert georef["residuals"]["max_m"] < 0.05
    # Rays through noisy keypoints: the triangulated GCPs are good to about a centimetre.
    back_to_site = np.asarray(georef["model_to_site"]) @ moved
    assert np.allclose(back_to_site[:3, :3], np.eye(3), atol=2e-3)
    assert np.linalg.norm(back_to_site[:3, 3]) < 0.05
    name = b.image_names[0]
    back = rec.find_image_with_name(name).projection_center()
    assert np.linalg.norm(back - b.camera(name).centre) < 0.05
