"""LAS 1.4 / LAZ as the specification asks (WKT bit and VLR, scale, offset, bounds, counts), per-camera
provenance (point_source_id, gps_time), the stale-cloud policy, PLY header comments and the preview."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from edgeagent.config import load_config
from edgeagent.errors import BadInputError, ExportError
from edgeagent.export import (
    LOCAL_WKT,
    SOURCE_VLR,
    SiteOrigin,
    camera_ids,
    export_site_cloud,
    gps_time_to_unix,
    read_cloud,
    read_ply_fields,
    unix_to_gps_time,
    write_las,
)
from edgeagent.store.reader import StoreReader
from tests.tui.sample_db import NOW, make_sample_db, write_config

laspy = pytest.importorskip("laspy")


def clock() -> float:
    return NOW


def _site(tmp_path: Path, manifest: dict | None = None, extra: str = "", now: float = NOW):
    sample = make_sample_db(tmp_path / "edgeagent.db", now=now)
    ref = ""
    if manifest is not None:
        (tmp_path / "REF").mkdir()
        (tmp_path / "REF" / "reference.json").write_text(json.dumps(manifest))
        ref = str(tmp_path / "REF")
    return sample, load_config(write_config(tmp_path, sample.path, reference=ref, cameras=extra))


def test_gps_time_is_adjusted_standard_gps_time_with_leap_seconds():
    # 2017-01-01T00:00:00Z: GPS is 18 s ahead of UTC from then on; GPS epoch 1980-01-06 is unix 315964800.
    assert float(unix_to_gps_time(1483228800.0)) == 1483228800.0 - 315964800.0 + 18 - 1e9
    # The second before that leap second: 17 s.
    assert float(unix_to_gps_time(1483228799.0)) == 1483228799.0 - 315964800.0 + 17 - 1e9
    t = np.array([1.2e9, 1483228800.0, NOW, NOW + 0.25])
    np.testing.assert_array_equal(gps_time_to_unix(unix_to_gps_time(t)), t)


def test_camera_ids_are_one_based_by_name():
    assert camera_ids(["tower-east", "crane-north", "gate-ptz"]) == {"crane-north": 1, "gate-ptz": 2, "tower-east": 3}


def test_las_format_7_passes_the_specification_checks(tmp_path):
    """Formats 6-10 need the global-encoding WKT bit and a WKT VLR; offsets, scales, bounds and point
    counts must describe the points; legacy counts are 0 for these formats."""
    origin = [500000.1234, 6200000.5678, 50.25]
    sample, cfg = _site(tmp_path, {"origin": origin, "crs": "EPSG:32632"})  # an old bundle: label, no WKT
    out = tmp_path / "site.las"
    result = export_site_cloud(cfg, out, clock=clock)
    with laspy.open(out) as f:
        h = f.header
        assert str(h.version) == "1.4" and h.point_format.id == 7 == result.point_format
        assert h.global_encoding.wkt is True
        assert h.global_encoding.gps_time_type == laspy.header.GpsTimeType.STANDARD
        wkt = [v for v in h.vlrs if isinstance(v, laspy.vlrs.known.WktCoordinateSystemVlr)]
        assert len(wkt) == 1 and not [v for v in h.vlrs if v.record_id == 34735]  # no GeoTIFF keys
        assert h.parse_crs().to_epsg() == 32632
        assert h.point_count == result.point_count
        assert list(h.number_of_points_by_return[:2]) == [result.point_count, 0]
        las = f.read()
    # The same facts from the raw header bytes (LAS 1.4 R15, table 3), not through laspy.
    import struct

    raw = out.read_bytes()[:375]
    assert struct.unpack_from("<H", raw, 6)[0] & 0b10001 == 0b10001  # bit 0 GPS time type, bit 4 WKT
    assert raw[104] & 0x3F == 7 and struct.unpack_from("<H", raw, 105)[0] == 36  # format 7 records are 36 bytes
    assert struct.unpack_from("<I", raw, 107)[0] == 0  # legacy point count: 0 for formats 6-10
    assert struct.unpack_from("<5I", raw, 111) == (0,) * 5
    assert struct.unpack_from("<Q", raw, 247)[0] == result.point_count
    assert struct.unpack_from("<Q", raw, 255)[0] == result.point_count
    assert struct.unpack_from("<3d", raw, 131) == (0.001, 0.001, 0.001)
    assert struct.unpack_from("<3d", raw, 155) == tuple(origin)
    np.testing.assert_array_equal(h.offsets, origin)
    np.testing.assert_allclose(h.scales, 0.001)
    xyz = np.stack([las.x, las.y, las.z], axis=1)
    np.testing.assert_allclose(h.mins, xyz.min(axis=0), atol=1e-9)
    np.testing.assert_allclose(h.maxs, xyz.max(axis=0), atol=1e-9)
    # The header bounds are the local bounds plus the origin.
    np.testing.assert_allclose(h.mins, np.asarray(result.bounds[:3]) + origin, atol=6e-4)


def test_local_frame_las_still_carries_a_wkt(tmp_path):
    _, cfg = _site(tmp_path)
    out = tmp_path / "site.las"
    export_site_cloud(cfg, out, clock=clock)
    with laspy.open(out) as f:
        assert f.header.global_encoding.wkt is True
        (vlr,) = [v for v in f.header.vlrs if isinstance(v, laspy.vlrs.known.WktCoordinateSystemVlr)]
        crs = f.header.parse_crs()
    assert vlr.string == LOCAL_WKT and crs is not None and crs.type_name.startswith("Engineering")


def test_point_source_id_and_gps_time_match_the_database(tmp_path):
    _, cfg = _site(tmp_path, {"origin": [0.0, 0.0, 0.0], "crs": "local"})
    out = tmp_path / "site.las"
    result = export_site_cloud(cfg, out, clock=clock)
    las = laspy.read(out)
    (vlr,) = [v for v in las.header.vlrs if (v.user_id, v.record_id) == SOURCE_VLR]
    names = {int(k): n for k, n in json.loads(bytes(vlr.record_data))["point_source_id"].items()}
    assert names == {1: "crane-north", 2: "gate-ptz", 3: "tower-east"} == result.camera_ids
    with StoreReader(cfg.database_path, clock=clock) as reader:
        clouds = {c.camera: c for c in reader.newest_clouds()}
    sid = np.asarray(las.point_source_id)
    t = gps_time_to_unix(np.asarray(las.gps_time))
    local = np.stack([las.X, las.Y, las.Z], axis=1) * 0.001
    for i, name in names.items():
        mine = sid == i
        assert mine.sum() == clouds[name].point_count
        np.testing.assert_allclose(t[mine], clouds[name].time, rtol=0, atol=1e-6)
        np.testing.assert_allclose(local[mine], clouds[name].xyz, atol=0.0005 + 1e-6)
    # read_cloud gives the same ids and names back (what the preview uses).
    back = read_cloud(out)
    np.testing.assert_array_equal(back["source_id"], sid)
    assert back["sources"] == names


def test_laz_round_trips_bit_exact(tmp_path):
    _, cfg = _site(tmp_path, {"origin": [412345.678, 5312345.432, 120.0], "crs": "EPSG:25832"})
    las_path, laz_path = tmp_path / "site.las", tmp_path / "site.laz"
    export_site_cloud(cfg, las_path, clock=clock)
    result = export_site_cloud(cfg, laz_path, clock=clock)
    assert result.format == "laz" and laz_path.read_bytes()[:4] == b"LASF"
    a, b = laspy.read(las_path), laspy.read(laz_path)
    assert b.header.are_points_compressed and not a.header.are_points_compressed
    assert laz_path.stat().st_size < las_path.stat().st_size
    assert a.points.array.tobytes() == b.points.array.tobytes()
    assert b.header.parse_crs().to_epsg() == 25832 and b.header.global_encoding.wkt
    # Writing what was read gives the same points again.
    again = tmp_path / "again.laz"
    b.write(again, do_compress=True, laz_backend=laspy.LazBackend.Lazrs)
    assert laspy.read(again).points.array.tobytes() == a.points.array.tobytes()


def test_stale_camera_is_skipped_or_included_and_named(tmp_path):
    # gate-ptz's only cloud is 3000 s old; the config's [export] max_age_s = 600 is the default.
    _, cfg = _site(tmp_path, extra="[export]\nmax_age_s = 600\n")
    r = export_site_cloud(cfg, tmp_path / "a.ply", clock=clock)
    assert r.cameras == ("crane-north", "tower-east")
    assert r.stale == (("gate-ptz", 3000.0, "skipped"),)
    assert r.warnings == ("camera gate-ptz: newest cloud is 3000 s old (> max age 600 s), skipped",)
    r = export_site_cloud(cfg, tmp_path / "b.ply", stale="include", clock=clock)
    assert r.cameras == ("crane-north", "gate-ptz", "tower-east") and r.stale[0][2] == "included"
    assert "gate-ptz" in r.warnings[0] and "included" in r.warnings[0]
    # --max-age overrides the config; 0 means no limit.
    r = export_site_cloud(cfg, tmp_path / "c.ply", max_age_s=0, clock=clock)
    assert len(r.cameras) == 3 and r.warnings == ()
    with pytest.raises(BadInputError, match="--max-age must be a finite number of seconds >= 0"):
        export_site_cloud(cfg, tmp_path / "d.ply", max_age_s=-1, clock=clock)
    with pytest.raises(ExportError, match="camera gate-ptz: newest cloud is 3000 s old"):
        export_site_cloud(cfg, tmp_path / "e.ply", cameras=["gate-ptz"], clock=clock)


def test_ply_keeps_the_local_frame_with_origin_crs_and_cameras_in_its_header(tmp_path):
    origin = [412345.678, 5312345.432, 120.0]
    sample, cfg = _site(tmp_path, {"origin": origin, "crs": "EPSG:25832"})
    out = tmp_path / "site.ply"
    export_site_cloud(cfg, out, clock=clock)
    rec, comments = read_ply_fields(out)
    assert f"site_origin {origin[0]!r} {origin[1]!r} {origin[2]!r}" in comments and "crs EPSG:25832" in comments
    (wkt,) = [c[len("crs_wkt "):] for c in comments if c.startswith("crs_wkt ")]
    import pyproj

    assert pyproj.CRS.from_wkt(wkt).to_epsg() == 25832
    assert [c for c in comments if c.startswith("camera ")] == ["camera 1 crane-north", "camera 2 gate-ptz", "camera 3 tower-east"]
    # Local frame (small float32 numbers), the source id and the registration time per vertex.
    xyz = np.stack([rec["x"], rec["y"], rec["z"]], axis=1)
    assert rec["x"].dtype == np.float32 and np.abs(xyz).max() < 1000
    assert set(np.unique(rec["point_source_id"])) == {1, 2, 3}
    assert rec["time"].max() <= NOW and rec["time"].min() > NOW - 4000


def test_unknown_crs_in_the_bundle_fails_before_writing(tmp_path):
    _, cfg = _site(tmp_path, {"origin": [0, 0, 0], "crs": "EPSG:999999"})
    out = tmp_path / "site.las"
    with pytest.raises(ExportError, match="EPSG:999999"):
        export_site_cloud(cfg, out, clock=clock)
    assert not out.exists()


def test_write_las_uses_the_wkt_of_a_topocentric_crs(tmp_path):
    from edgeagent.survey.crs import crs_wkt, topocentric_crs

    topo = topocentric_crs(61.0, 5.0, 40.0)
    origin = SiteOrigin((0.0, 0.0, 0.0), topo.name, crs_wkt(topo))
    out = tmp_path / "topo.las"
    write_las(out, np.array([[1.0, 2.0, 3.0]], np.float32), np.array([[10, 20, 30]], np.uint8), origin)
    crs = laspy.read(out).header.parse_crs()
    assert crs == topo


def test_cli_exports_laz_with_a_preview(tmp_path):
    import time

    # The CLI reads the real clock: a sample database made "now".
    _, cfg = _site(tmp_path, {"origin": [412345.678, 5312345.432, 120.0], "crs": "EPSG:25832"},
                   extra="[export]\nmax_age_s = 600\n", now=time.time())
    out, png = tmp_path / "site.laz", tmp_path / "site.png"
    run = subprocess.run([sys.executable, "-m", "edgeagent", "export", "--config", cfg.source, "--out", str(out),
                          "--preview", str(png), "--max-age", "4000", "--json"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    doc = json.loads(run.stdout)
    assert doc["format"] == "laz" and doc["preview"] == str(png) and doc["stale"] == []
    import cv2

    img = cv2.imread(str(png))
    # A printable map (issue 32): plan and side elevation side by side on white paper, points drawn.
    assert img is not None and img.shape[1] > img.shape[0] and (img > 245).all(axis=2).mean() > 0.3
    assert ((np.abs(img.astype(int) - 255).sum(axis=2) > 120).mean()) > 0.002
    from edgeagent.commands.export import draw_export_preview
    from edgeagent.export import read_cloud

    class _Result:  # what the export reported, as draw_export_preview reads it
        path, point_count, clouds = out, doc["point_count"], [("crane-north", 1, 1800000000.0, 10)]
        camera_ids, origin = {}, type("O", (), {"origin": (412345.678, 5312345.432, 120.0), "crs": "EPSG:25832"})()

    svg = draw_export_preview(tmp_path / "p.svg", read_cloud(out), _Result())
    text = svg.read_text()
    assert "easting (m, EPSG:25832)" in text and "side elevation" in text and "2027-01-15" in text
    assert f"site.laz: {doc['point_count']:,} points, CRS EPSG:25832" in text
    # The stale camera is named on stderr with the config's limit.
    run = subprocess.run([sys.executable, "-m", "edgeagent", "export", "--config", cfg.source, "--out",
                          str(tmp_path / "b.las")], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert re.search(r"export: warning: camera gate-ptz: newest cloud is 30\d\d s old \(> max age 600 s\), skipped",
                     run.stderr), run.stderr
    assert "points from 2 camera(s)" in run.stderr
