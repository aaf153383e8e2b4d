"""GCP check points: OpenDroneMap's gcp_list.txt, the accuracy figures, and that the fit never sees them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from edgeagent.errors import BadInputError
from edgeagent.survey.bundle import ReferenceBundle
from edgeagent.survey.crs import crs_label, parse_crs
from edgeagent.survey.georef import is_odm_gcp_list, read_odm_gcp_list
from edgeagent.survey.georef_apply import check_point_errors


def test_parse_crs_reads_odm_headers_and_any_crs_pyproj_knows():
    assert crs_label(parse_crs("WGS84 UTM 33N")) == "EPSG:32633"
    assert crs_label(parse_crs("WGS84 UTM 51S")) == "EPSG:32751"
    assert crs_label(parse_crs("EPSG:32632")) == "EPSG:32632"
    assert crs_label(parse_crs("+proj=utm +zone=10 +south +datum=WGS84 +units=m +no_defs")) == "EPSG:32710"
    assert parse_crs("EPSG:4326").is_geographic
    assert parse_crs("+proj=longlat +datum=WGS84 +no_defs").is_geographic
    # Other projections (Swiss LV95, a custom transverse Mercator) are pyproj's to handle now.
    assert crs_label(parse_crs("EPSG:2056")) == "EPSG:2056"
    assert parse_crs("+proj=tmerc +lat_0=0 +lon_0=15 +k=0.9996 +x_0=500000 +ellps=GRS80").is_projected
    assert parse_crs("local") is None
    with pytest.raises(BadInputError, match=r"gcp_list.txt: CRS line: 'WGS84 UTM 99Q' is not a CRS pyproj knows"):
        parse_crs("WGS84 UTM 99Q", "gcp_list.txt: CRS line")


def test_odm_gcp_list_reader(tmp_path):
    p = tmp_path / "gcp_list.txt"
    p.write_text("WGS84 UTM 33N\n374000.5 6172000.25 12.0 1203.5 877 DJI_0001.JPG gcp1\n"
                 "374000.5 6172000.25 12.0 400 300.5 DJI_0002.JPG gcp1\n# comment\n374010 6172010 11 5 6 DJI_0003.JPG\n")
    assert is_odm_gcp_list(p)
    crs, rows = read_odm_gcp_list(p)
    assert crs == "WGS84 UTM 33N" and len(rows) == 3
    assert rows[0] == (374000.5, 6172000.25, 12.0, 1203.5, 877.0, "DJI_0001.JPG", "gcp1")
    assert rows[2][6] == "374010_6172010_11"  # unnamed rows are named by their coordinates
    p.write_text("EPSG:4326\n13.1 55.7 30 10 DJI_0001.JPG\n")
    with pytest.raises(BadInputError, match=r"gcp_list\.txt:2: expected geo_x geo_y geo_z im_x im_y image_name"):
        read_odm_gcp_list(p)
    csv = tmp_path / "obs.csv"
    csv.write_text("image,gcp,u,v\na.jpg,G1,1,2\n")
    assert not is_odm_gcp_list(csv)


def test_check_point_errors_hand_case():
    known = np.zeros((2, 3))
    measured = np.array([[3.0, 4.0, 1.0], [0.0, 0.0, -1.0]])
    c = check_point_errors(["a", "b"], measured, known)
    assert c["count"] == 2 and c["rmse_xy_m"] == pytest.approx(np.sqrt(12.5), abs=1e-4)
    assert c["rmse_z_m"] == pytest.approx(1.0) and c["le90_m"] == pytest.approx(1.6449)
    assert c["ce90_m"] == pytest.approx(2.1460 / np.sqrt(2) * np.sqrt(12.5), abs=1e-3)
    assert c["points"]["a"] == [3.0, 4.0, 1.0]


def _gcps_from_tie_points(ref: Path, k: int, seed: int):
    """``k`` long-track tie points of the GT-centred bundle as surveyed GCPs: site positions (good to about
    a centimetre there) and their track observations (pixel-centre convention)."""
    import pycolmap

    b = ReferenceBundle.load(ref)
    rec = pycolmap.Reconstruction(str(ref / "sparse"))
    long_tracks = [pid for pid in b.point_ids if rec.point3D(int(pid)).track.length() >= 4]
    chosen = np.random.default_rng(seed).choice(long_tracks, k, replace=False)
    pos, obs = {}, []
    for j, pid in enumerate(chosen):
        p = rec.point3D(int(pid))
        pos[f"G{j}"] = np.asarray(p.xyz)
        for el in p.track.elements:
            im = rec.image(el.image_id)
            u, v = np.asarray(im.points2D[el.point2D_idx].xy) - 0.5
            obs.append((im.name, f"G{j}", float(u), float(v)))
    return rec, pos, obs


def test_marked_gcps_are_check_points_outside_the_fit(reference_tiny, tmp_path):
    from edgeagent.geometry import rotation_from_axis_angle, sim3_matrix
    from edgeagent.survey.build import BuildOptions, Progress
    from edgeagent.survey.georef_apply import apply_sim3, georeference_model

    rec, pos, obs = _gcps_from_tie_points(reference_tiny, 8, seed=5)
    gcp_list = ["local"] + [f"{pos[g][0]:.4f} {pos[g][1]:.4f} {pos[g][2]:.4f} {u:.3f} {v:.3f} {im} {g}" for im, g, u, v in obs]
    (tmp_path / "gcp_list.txt").write_text("\n".join(gcp_list) + "\n")
    apply_sim3(rec, sim3_matrix(0.3, rotation_from_axis_angle([0.2, 1.0, -0.4], 2.0), [4.0, -7.0, 11.0]))
    opts = BuildOptions(gcp_observations=str(tmp_path / "gcp_list.txt"), check_points=("G1", "G6"))
    g, frame = georeference_model(rec, Path("."), opts, progress=Progress(quiet=True))
    assert g["method"] == "gcp" and frame["crs"] == "local"
    assert g["items_used"] == 6 and not {"G1", "G6"} & set(g["items"])
    c = g["check_points"]
    assert c["count"] == 2 and set(c["points"]) == {"G1", "G6"}
    assert c["rmse_xy_m"] < 0.05 and c["rmse_z_m"] < 0.05
    with pytest.raises(BadInputError, match="--check-points: G9 not in"):
        georeference_model(rec, Path("."), BuildOptions(gcp_observations=str(tmp_path / "gcp_list.txt"),
                                                        check_points=("G9",)), progress=Progress(quiet=True))


def test_check_points_beside_gps_report_its_offset_and_change_nothing(reference_tiny_report, reference_tiny, sim_tiny,
                                                                     tmp_path):
    """--gps on the consumer model (common offset included) with an ODM gcp_list.txt in EPSG:4326: the
    check points see the offset GPS cannot, and the model is the same as without them."""
    from edgeagent.sim.generate import GEO_ORIGIN, rewrite_survey_gps
    from edgeagent.sim.gps import CONSUMER
    from edgeagent.survey.build import BuildOptions, Progress, build_survey
    from edgeagent.survey.georef import enu_to_lla, read_centres_csv

    site = Path(sim_tiny)
    images = rewrite_survey_gps(site, tmp_path / "gps" / "images", CONSUMER, seed=0)
    _, pos, obs = _gcps_from_tie_points(reference_tiny, 6, seed=2)
    o = [GEO_ORIGIN["lat"], GEO_ORIGIN["lon"], GEO_ORIGIN["alt_m"]]
    lla = {g: enu_to_lla(x, o)[0] for g, x in pos.items()}
    rows = ["EPSG:4326"] + [f"{lla[g][1]:.9f} {lla[g][0]:.9f} {lla[g][2]:.4f} {u:.3f} {v:.3f} {im} {g}" for im, g, u, v in obs]
    (tmp_path / "gcp_list.txt").write_text("\n".join(rows) + "\n")
    keep = {k: reference_tiny_report["options"][k] for k in ("max_features", "max_image_size", "sift_first_octave", "mapper")}
    common = dict(**keep, work=reference_tiny_report["work_dir"], describe=None, gps=True)
    with_cp = build_survey(images, tmp_path / "ref_cp", BuildOptions(**common, gcp_observations=str(tmp_path / "gcp_list.txt")),
                           progress=Progress(quiet=True))
    without = build_survey(images, tmp_path / "ref", BuildOptions(**common), progress=Progress(quiet=True))
    a, b = ReferenceBundle.load(tmp_path / "ref_cp"), ReferenceBundle.load(tmp_path / "ref")
    ga, gb = a.manifest["georeference"], b.manifest["georeference"]
    assert ga["model_to_site"] == gb["model_to_site"] and ga["items"] == gb["items"]
    assert np.allclose([a.camera(n).centre for n in a.image_names], [b.camera(n).centre for n in b.image_names], atol=1e-9)
    c = ga["check_points"]
    assert c["count"] == 6 and with_cp["georeference"]["check_points"]["count"] == 6 and "check_points" not in without["georeference"]
    # The check points' mean error is the GPS's own mean error over the fixes the fit kept (the common
    # offset of the flight), up to the fit's tilt and scale from the GPS noise, carried to the ground 30-50 m
    # below the cameras (measured: 0.71 m apart horizontally, 0.14 m vertically, on a 3.2 m offset).
    gt = read_centres_csv(site / "survey" / "gt" / "centres.csv")
    gps_rows = [r.split(",") for r in (images.parent / "gps.csv").read_text().splitlines()[1:]]
    kept = [r for r in gps_rows if not ga["items"][r[0]].get("rejected")]
    gps_offset = np.mean([np.array([float(v) for v in r[1:4]]) - gt[r[0]] for r in kept], axis=0)
    cp_offset = np.mean(list(c["points"].values()), axis=0)
    # (The bundle's ENU about origin_lla and the sim's about geo_origin differ by a shift: vectors agree.)
    assert np.linalg.norm(cp_offset[:2] - gps_offset[:2]) < 1.0 and abs(cp_offset[2] - gps_offset[2]) < 1.0, (
        cp_offset, gps_offset)
    assert c["rmse_xy_m"] > 0.5  # the consumer model's offset is metres: the check points do see it
