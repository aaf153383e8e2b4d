"""CRSs through pyproj: --crs parsing, the UTM zone rule (Norway/Svalbard), frames from items in a CRS,
--gps --utm in Norway's exception zone, ODM headers in any CRS, and old bundles still loading."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from edgeagent.errors import BadInputError
from edgeagent.survey.crs import (
    crs_label,
    frame_crs,
    frame_fields,
    geodetic_to,
    parse_crs,
    to_geodetic,
    topocentric_crs,
    transform,
    utm_epsg,
    utm_zone,
)
from edgeagent.survey.georef_apply import into_frame, site_frame_for


def test_utm_zone_follows_the_grid_rule_with_both_exceptions():
    # Ordinary zones: 6 degrees from 180 W.
    assert utm_epsg(55.7, 13.2) == 32633 and utm_epsg(-33.9, 151.2) == 32756 and utm_zone(0.0, -180.0) == 1
    assert utm_zone(10.0, 179.99) == 60
    # South-west Norway, 56-64 N: zone 32 (32V) widened west to 3 E.
    assert utm_epsg(61.0, 5.0) == 32632  # Bergen: 31V by the plain rule
    assert utm_zone(56.0, 3.0) == 32 and utm_zone(63.99, 11.99) == 32
    assert utm_zone(61.0, 2.99) == 31 and utm_zone(55.99, 5.0) == 31 and utm_zone(64.0, 5.0) == 31
    # Svalbard, 72-84 N: 31X 0-9 E, 33X 9-21 E, 35X 21-33 E, 37X 33-42 E.
    assert [utm_zone(78.0, lon) for lon in (1.0, 8.9, 9.0, 15.0, 20.9, 21.0, 32.9, 33.0, 41.9, 42.0)] == [
        31, 31, 33, 33, 33, 35, 35, 37, 37, 38]
    assert utm_zone(71.99, 8.0) == 32


def test_pyproj_alone_would_pick_the_plain_zone_in_norway():
    """Why the zone rule is ours: PROJ's UTM query matches areas of use, which ignore the exceptions."""
    from pyproj.aoi import AreaOfInterest
    from pyproj.database import query_utm_crs_info

    found = query_utm_crs_info(datum_name="WGS 84", area_of_interest=AreaOfInterest(5.0, 61.0, 5.0, 61.0))
    assert [c.code for c in found] == ["32631"]
    # Zone 32 is still a valid projection there (the widened zone): 1.5 degrees west of its 9 E meridian.
    e, n, _ = geodetic_to("EPSG:32632", np.array([[61.0, 5.0, 0.0]]))[0]
    assert 280_000 < e < 290_000 and 6_760_000 < n < 6_780_000


def test_parse_crs_forms_and_errors(tmp_path):
    assert crs_label(parse_crs("EPSG:25832")) == "EPSG:25832"
    wkt = parse_crs("EPSG:2056").to_wkt()
    assert crs_label(parse_crs(wkt)) == "EPSG:2056"
    prj = tmp_path / "site.prj"
    prj.write_text(parse_crs("EPSG:3857").to_wkt("WKT1_ESRI"))
    assert parse_crs(str(prj)).is_projected
    assert parse_crs("") is None and parse_crs("local") is None and parse_crs(None) is None
    assert crs_label(None) == "local"
    with pytest.raises(BadInputError, match=r"--crs: 'EPSG:99999' is not a CRS pyproj knows"):
        parse_crs("EPSG:99999")
    with pytest.raises(BadInputError, match="geocentric"):
        parse_crs("EPSG:4978")


def test_topocentric_crs_is_east_north_up_about_its_origin():
    topo = topocentric_crs(61.0, 5.0, 40.0)
    assert topo.is_projected and "topocentric" in topo.name
    np.testing.assert_allclose(geodetic_to(topo, np.array([[61.0, 5.0, 40.0]])), 0.0, atol=1e-6)
    enu = geodetic_to(topo, np.array([[61.0 + 1e-3, 5.0, 40.0], [61.0, 5.0, 50.0]]))
    assert enu[0, 1] == pytest.approx(111.4, abs=0.2) and abs(enu[0, 0]) < 1e-6
    np.testing.assert_allclose(enu[1], [0.0, 0.0, 10.0], atol=1e-6)
    # Its WKT survives a round trip (what reference.json and the LAS VLR store).
    again = parse_crs(topo.to_wkt())
    np.testing.assert_allclose(to_geodetic(again, enu), [[61.001, 5.0, 40.0], [61.0, 5.0, 50.0]], atol=1e-9)


def test_site_frame_for_items_in_a_crs():
    rng = np.random.default_rng(0)
    local = rng.uniform(-50, 50, (6, 3))
    utm = local + [412345.678, 5312345.432, 120.0]
    site, frame = site_frame_for(utm, parse_crs("EPSG:25832"))
    assert frame["crs"] == "EPSG:25832" and frame["origin"] == np.round(utm.mean(axis=0)).tolist()
    assert parse_crs(frame["crs_wkt"]).to_epsg() == 25832
    np.testing.assert_allclose(site + frame["origin"], utm, atol=1e-9)
    assert np.abs(site).max() < 200  # float32-safe
    # Geographic items (x = lon, y = lat) give a topocentric frame about their mean.
    lla = to_geodetic("EPSG:25832", utm)
    site_g, frame_g = site_frame_for(lla[:, [1, 0, 2]], parse_crs("EPSG:4326"))
    assert frame_g["origin"] == [0.0, 0.0, 0.0] and "topocentric" in frame_g["crs"]
    # Distances agree to the UTM scale factor there (k ~ 0.9996 + distortion, well under 0.2 %).
    d_utm, d_enu = np.linalg.norm(utm[0] - utm[1]), np.linalg.norm(site_g[0] - site_g[1])
    assert abs(d_utm / d_enu - 1) < 2e-3
    # GCPs in another CRS are converted into the frame; plain site metres are not convertible.
    in_frame = into_frame(lla[:, [1, 0, 2]], parse_crs("EPSG:4326"), frame, "gcps.csv")
    np.testing.assert_allclose(in_frame, site, atol=1e-3)
    with pytest.raises(BadInputError, match="gcps.csv: coordinates in local but the site frame is EPSG:25832"):
        into_frame(local, None, frame, "gcps.csv")
    np.testing.assert_allclose(transform(utm, "EPSG:25832", "EPSG:25832"), utm)


def test_old_bundle_frames_still_resolve():
    assert frame_crs({"crs": "local", "origin": [0, 0, 0]}) is None
    assert frame_crs({"crs": "EPSG:32633"}).to_epsg() == 32633  # written before crs_wkt existed
    assert frame_crs({"crs": 32633}).to_epsg() == 32633
    f = frame_fields(parse_crs("EPSG:25832"), [1, 2, 3])
    assert f["crs"] == "EPSG:25832" and frame_crs(f).to_epsg() == 25832 and f["origin"] == [1.0, 2.0, 3.0]


def test_an_old_local_bundle_loads_with_no_wkt(fabricated_reference, tmp_path):
    from edgeagent.survey.bundle import ReferenceBundle

    ref = tmp_path / "old"
    shutil.copytree(fabricated_reference, ref)
    doc = json.loads((ref / "reference.json").read_text())
    doc.pop("crs_wkt", None)
    doc["crs"] = "EPSG:32633"
    (ref / "reference.json").write_text(json.dumps(doc))
    (ref / "checksums.json").unlink(missing_ok=True)  # an old bundle, made before checksums too
    b = ReferenceBundle.load(ref)
    assert b.crs == "EPSG:32633" and parse_crs(b.crs_wkt).to_epsg() == 32633
    b2 = ReferenceBundle.load(fabricated_reference)
    assert b2.crs == "local" and b2.crs_wkt is None


def _norway_images(sim_tiny: Path, out: Path, origin_lla: tuple[float, float, float]) -> Path:
    """The tiny site's survey JPEGs with exact EXIF GPS as if the site sat at ``origin_lla``."""
    from edgeagent.sim.generate import SURVEY_SENSOR_WIDTH_MM
    from edgeagent.survey.exif import exif_app1, insert_exif, read_exif
    from edgeagent.survey.georef import enu_to_lla

    meta = json.loads((sim_tiny / "sim.json").read_text())
    src = sim_tiny / meta["survey"]["images_dir"]
    out.mkdir(parents=True)
    for r in meta["survey"]["images"]:
        lat, lon, h = enu_to_lla(np.asarray(r["centre"], np.float64), origin_lla)[0]
        info = replace(read_exif(src / r["name"]), latitude=float(lat), longitude=float(lon), altitude=float(h))
        app1 = exif_app1(info, meta["survey"]["width"], meta["survey"]["height"], sensor_width_mm=SURVEY_SENSOR_WIDTH_MM)
        (out / r["name"]).write_bytes(insert_exif((src / r["name"]).read_bytes(), app1))
    return out


def test_gps_utm_in_norways_exception_zone_picks_32v(reference_tiny, sim_tiny, tmp_path):
    """--gps --utm on photos taken at 61 N 5 E (south-west Norway): the site frame is EPSG:32632 (32V), and
    the cameras sit at their GPS positions in that zone's coordinates."""
    import pycolmap

    from edgeagent.survey.build import BuildOptions, Progress
    from edgeagent.survey.georef_apply import georeference_model

    origin_lla = (61.0, 5.0, 40.0)
    images = _norway_images(Path(sim_tiny), tmp_path / "images", origin_lla)
    rec = pycolmap.Reconstruction(str(reference_tiny / "sparse"))
    opts = BuildOptions(gps=True, utm=True, gps_std=(0.05, 0.05))
    georef, frame = georeference_model(rec, images, opts, progress=Progress(quiet=True))
    assert frame["crs"] == "EPSG:32632" and parse_crs(frame["crs_wkt"]).to_epsg() == 32632
    east, north, _ = frame["origin"]
    assert 280_000 < east < 290_000 and east == round(east)
    # Each camera's centre plus the origin is its EXIF position projected into zone 32 (exact GPS).
    from edgeagent.survey.exif import read_exif

    names = sorted(georef["items"])
    lla = np.array([[e.latitude, e.longitude, e.altitude] for e in (read_exif(images / n) for n in names)])
    want = geodetic_to("EPSG:32632", lla)
    got = np.array([rec.find_image_with_name(n).projection_center() for n in names]) + frame["origin"]
    assert np.median(np.linalg.norm(got - want, axis=1)) < 0.1
    # --crs names the frame's CRS with --gps too; a geographic one is refused.
    _, frame2 = georeference_model(pycolmap.Reconstruction(str(reference_tiny / "sparse")), images,
                                   replace(opts, utm=False, crs="EPSG:25832"), progress=Progress(quiet=True))
    assert frame2["crs"] == "EPSG:25832"
    with pytest.raises(BadInputError, match="needs a projected CRS"):
        georeference_model(rec, images, replace(opts, crs="EPSG:4326"), progress=Progress(quiet=True))
    # Without --utm: a topocentric CRS with a WKT about the GPS centroid.
    _, frame3 = georeference_model(pycolmap.Reconstruction(str(reference_tiny / "sparse")), images,
                                   replace(opts, utm=False), progress=Progress(quiet=True))
    assert "topocentric" in frame3["crs"] and parse_crs(frame3["crs_wkt"]).is_projected


def spread_points(xyz: np.ndarray, k: int) -> list[int]:
    """Indices of ``k`` well-spread rows of ``xyz`` (N,3), as a surveyor places GCPs: the one nearest the
    centroid, then each time the one farthest from those chosen (farthest-point order; deterministic)."""
    chosen = [int(np.argmin(np.linalg.norm(xyz - xyz.mean(axis=0), axis=1)))]
    dist = np.linalg.norm(xyz - xyz[chosen[0]], axis=1)
    while len(chosen) < k:
        chosen.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(xyz - xyz[chosen[-1]], axis=1))
    return chosen


def test_spread_points_takes_the_centre_then_the_corners():
    corners = np.array([[x, y, 0.0] for x in (-10.0, 10.0) for y in (-5.0, 5.0)])
    inner = np.array([[x, y, 0.0] for x in (-4.0, -2.0, 2.0, 4.0) for y in (-2.0, -1.0, 1.0, 2.0)])
    xyz = np.vstack([inner, corners, [[0.0, 0.0, 0.0]]])
    got = spread_points(xyz, 5)
    assert got[0] == 20 and sorted(got[1:]) == [16, 17, 18, 19]


def _odm_gcp_list(ref: Path, path: Path, header: str, offset: np.ndarray, k: int = 8) -> None:
    """An ODM gcp_list.txt of ``k`` long-track tie points of ``ref`` shifted by ``offset`` into ``header``'s CRS,
    placed as a surveyor places GCPs: inside the site's hoarding (``SITE_HALF``; not the ground 70 m out that
    few oblique photos see, its rays triangulate 6-9 cm off) and spread over it (:func:`spread_points`). A
    random draw can bunch them, and a similarity fitted to bunched GCPs tilts the cameras 30-50 m above them:
    over 30 random draws of 8 from all long-track points of the tiny site (open column forms) the worst camera
    was 0.028 m off at the median, 0.06 m at p90 and 0.24 m at worst; the draw this helper used to make, 0.053 m
    (CI); this choice, 0.015 m."""
    import pycolmap

    from edgeagent.sim.scene import SITE_HALF

    rec = pycolmap.Reconstruction(str(ref / "sparse"))
    pids = [pid for pid, p in sorted(rec.points3D.items()) if p.track.length() >= 4
            and abs(p.xyz[0]) < SITE_HALF[0] and abs(p.xyz[1]) < SITE_HALF[1]]
    xyz = np.array([rec.point3D(pid).xyz for pid in pids])
    chosen = [pids[i] for i in spread_points(xyz, k)]
    rows = [header]
    for j, pid in enumerate(chosen):
        p = rec.point3D(int(pid))
        x = np.asarray(p.xyz) + offset
        for el in p.track.elements:
            im = rec.image(el.image_id)
            u, v = np.asarray(im.points2D[el.point2D_idx].xy) - 0.5
            rows.append(f"{x[0]:.4f} {x[1]:.4f} {x[2]:.4f} {u:.3f} {v:.3f} {im.name} G{j}")
    path.write_text("\n".join(rows) + "\n")


def test_odm_gcp_list_in_any_crs_sets_the_frame(reference_tiny, tmp_path):
    import pycolmap

    from edgeagent.survey.build import BuildOptions, Progress
    from edgeagent.survey.georef_apply import georeference_model

    offset = np.array([512345.678, 5403210.987, 245.25])
    gl = tmp_path / "gcp_list.txt"
    _odm_gcp_list(reference_tiny, gl, "EPSG:25832", offset)
    rec = pycolmap.Reconstruction(str(reference_tiny / "sparse"))
    before = {im.name: np.asarray(im.projection_center()) for im in rec.images.values()}
    g, frame = georeference_model(rec, Path("."), BuildOptions(gcp_observations=str(gl)), progress=Progress(quiet=True))
    assert g["method"] == "gcp" and frame["crs"] == "EPSG:25832" and frame["origin"][0] > 500_000
    after = {im.name: np.asarray(im.projection_center()) + frame["origin"] for im in rec.images.values()}
    # Rays through noisy keypoints: the triangulated GCPs are good to a few centimetres, the cameras after the
    # fit too (measured 0.015 m at the worst camera on the tiny site with the open column forms).
    assert max(np.linalg.norm(after[n] - before[n] - offset) for n in before) < 0.05
    with pytest.raises(BadInputError, match=r"gcp_list.txt: the GCP list is in EPSG:25832 .* but --crs is EPSG:32632"):
        georeference_model(rec, Path("."), BuildOptions(gcp_observations=str(gl), crs="EPSG:32632"), progress=Progress(quiet=True))
    with pytest.raises(BadInputError, match="--crs EPSG:25832: names the CRS of --georef / GCP coordinates, and none is given"):
        georeference_model(rec, Path("."), BuildOptions(crs="EPSG:25832"), progress=Progress(quiet=True))


def test_import_keeps_a_models_crs_and_odm_offset(reference_tiny, sim_tiny, tmp_path):
    """`survey import --crs` without --georef: the model is already georeferenced (COLMAP in a known CRS,
    or OpenDroneMap's model with odm_georeferencing_model_geo.txt's offset); nobody georeferences twice."""
    import pycolmap

    from edgeagent.survey.build import BuildOptions, Progress
    from edgeagent.survey.georef_apply import apply_sim3
    from edgeagent.survey.importer import import_colmap, keep_model_crs

    offset = np.array([512000.0, 5403000.0, 0.0])
    shift = np.eye(4)
    shift[:3, 3] = [345.678, 210.987, 245.25]  # ODM's model coordinates: relative to the offset
    rec = pycolmap.Reconstruction(str(reference_tiny / "sparse"))
    site = {im.name: np.asarray(im.projection_center()) for im in rec.images.values()}
    apply_sim3(rec, shift)
    (tmp_path / "sparse").mkdir()
    rec.write(str(tmp_path / "sparse"))
    geo = tmp_path / "odm_georeferencing_model_geo.txt"
    geo.write_text("WGS84 UTM 32N\n512000 5403000\n")
    report = import_colmap(tmp_path / "sparse", Path(sim_tiny) / "survey" / "images", tmp_path / "ref",
                           BuildOptions(crs=str(geo), describe=None), progress=Progress(quiet=True))
    assert report["georeference"]["method"] == "model"
    from edgeagent.survey.bundle import ReferenceBundle

    b = ReferenceBundle.load(tmp_path / "ref")
    assert b.crs == "EPSG:32632" and parse_crs(b.crs_wkt).to_epsg() == 32632
    want = {n: c + shift[:3, 3] + offset for n, c in site.items()}
    got = {n: b.camera(n).centre + b.origin for n in b.image_names}
    assert max(np.linalg.norm(got[n] - want[n]) for n in got) < 1e-6
    assert np.abs(b.points_xyz).max() < 1000  # small site coordinates
    # A plain --crs: the model's coordinates are in it; a geographic one is refused.
    rec2 = pycolmap.Reconstruction(str(tmp_path / "sparse"))
    record, frame = keep_model_crs(rec2, "EPSG:25832")
    assert frame["crs"] == "EPSG:25832" and record["model_offset"] == [0.0, 0.0, 0.0]
    with pytest.raises(BadInputError, match="give its projected CRS"):
        keep_model_crs(rec2, "EPSG:4326")


def test_odm_headers_of_any_length_are_recognised(tmp_path):
    from edgeagent.survey.georef import is_odm_gcp_list, read_odm_gcp_list

    p = tmp_path / "gcp_list.txt"
    header = "+proj=utm +zone=32 +ellps=GRS80 +towgs84=0,0,0,0,0,0,0 +units=m +no_defs +type=crs"
    p.write_text(header + "\n512345.1 5403210.2 245.3 100.5 200.5 a.jpg G1\n")
    assert is_odm_gcp_list(p)
    crs_line, rows = read_odm_gcp_list(p)
    assert parse_crs(crs_line).is_projected and rows[0][5:] == ("a.jpg", "G1")
    wkt = tmp_path / "wkt_list.txt"
    wkt.write_text(parse_crs("EPSG:25832").to_wkt() + "\n512345.1 5403210.2 245.3 100.5 200.5 a.jpg G1\n")
    assert is_odm_gcp_list(wkt) and crs_label(parse_crs(read_odm_gcp_list(wkt)[0])) == "EPSG:25832"
    csv = tmp_path / "obs.csv"
    csv.write_text("image,gcp,u,v\na.jpg,G1,1,2\n")
    assert not is_odm_gcp_list(csv)
