"""Site-cloud export against a real SQLite file: round trip, LAS precision, crop, voxel, errors, CLI."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from edgeagent.cli import main
from edgeagent.cloudops import crop_aoi, voxel_downsample
from edgeagent.config import load_config
from edgeagent.errors import BadInputError, ExportError, StoreError
from edgeagent.export import (
    SiteOrigin,
    export_site_cloud,
    read_ply,
    write_las,
)
from tests.tui.sample_db import NOW, make_sample_db, make_schema_db, write_config


def clock() -> float:
    return NOW


@pytest.fixture
def site(tmp_path):
    sample = make_sample_db(tmp_path / "edgeagent.db")
    return sample, load_config(write_config(tmp_path, sample.path))


def _stored(sample, names=("crane-north", "gate-ptz", "tower-east")):
    xyz = np.concatenate([sample.newest[n][0] for n in names])
    rgb = np.concatenate([sample.newest[n][1] for n in names])
    return xyz, rgb


def test_ply_round_trip_equals_the_stored_clouds(site, tmp_path):
    sample, cfg = site
    out = tmp_path / "out" / "site.ply"
    result = export_site_cloud(cfg, out, parents=True, clock=clock)
    xyz, rgb = read_ply(out)
    want_xyz, want_rgb = _stored(sample)
    assert result.point_count == len(want_xyz) == len(xyz)
    assert result.cameras == ("crane-north", "gate-ptz", "tower-east")
    assert xyz.dtype == np.float32
    np.testing.assert_array_equal(xyz, want_xyz)
    np.testing.assert_array_equal(rgb, want_rgb)
    # Atomic write: nothing but the result is left in the folder.
    assert sorted(p.name for p in out.parent.iterdir()) == ["site.ply"]
    assert out.read_bytes().startswith(b"ply\nformat binary_little_endian 1.0\n")


def test_camera_and_max_age_select_clouds(site, tmp_path):
    sample, cfg = site
    r = export_site_cloud(cfg, tmp_path / "a.ply", cameras=["tower-east"], clock=clock)
    assert r.cameras == ("tower-east",) and r.point_count == len(sample.newest["tower-east"][0])
    # gate-ptz's only cloud is 3000 s old.
    r = export_site_cloud(cfg, tmp_path / "b.ply", max_age_s=600, clock=clock)
    assert r.cameras == ("crane-north", "tower-east")
    with pytest.raises(BadInputError, match="unknown camera.*'nope'.*known: crane-north, gate-ptz, tower-east"):
        export_site_cloud(cfg, tmp_path / "c.ply", cameras=["nope"], clock=clock)
    with pytest.raises(ExportError, match="newer than 1 s"):
        export_site_cloud(cfg, tmp_path / "d.ply", max_age_s=1, clock=clock)


def test_las_keeps_a_utm_origin_to_the_millimetre(tmp_path):
    import laspy

    sample = make_sample_db(tmp_path / "edgeagent.db")
    ref = tmp_path / "REF"
    ref.mkdir()
    origin = [500000.1234, 6200000.5678, 50.25]
    (ref / "reference.json").write_text(json.dumps({"origin": origin, "crs": "EPSG:32632"}))
    cfg = load_config(write_config(tmp_path, sample.path, reference=str(ref)))
    out = tmp_path / "site.las"
    result = export_site_cloud(cfg, out, clock=clock)
    las = laspy.read(out)
    assert str(las.header.version) == "1.4"
    assert las.header.point_format.id in (2, 7)
    np.testing.assert_allclose(las.header.offsets, origin, rtol=0, atol=0)
    np.testing.assert_allclose(las.header.scales, 0.001)
    local, rgb = _stored(sample)
    want = local.astype(np.float64) + np.asarray(origin)
    got = np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)], axis=1)
    assert result.point_count == len(got) == len(want)
    # 0.5 mm rounding to the 1 mm grid, plus float64 noise: millimetre precision at 6.2e6 m.
    assert np.abs(got - want).max() <= 0.0005 + 1e-6
    # float32 could not have done it: its spacing at 6.2e6 m is 0.5 m.
    assert np.spacing(np.float32(6.2e6)) == 0.5
    np.testing.assert_array_equal(np.asarray(las.red) // 257, rgb[:, 0])
    # The CRS travels with the file (GeoTIFF keys without pyproj, WKT with it).
    geokeys = [v for v in las.header.vlrs if v.record_id == 34735]
    wkt = [v for v in las.header.vlrs if v.record_id == 2112]
    assert geokeys or wkt
    if geokeys:
        assert 32632 in [k.value_offset for k in geokeys[0].geo_keys if k.id == 3072]


def test_missing_laspy_is_a_clear_error(site, tmp_path, monkeypatch):
    _, cfg = site
    monkeypatch.setitem(sys.modules, "laspy", None)  # makes `import laspy` raise ImportError
    out = tmp_path / "site.las"
    with pytest.raises(ExportError, match=r"LAS export needs the optional dependency laspy.*edgeagent\[las\]"):
        export_site_cloud(cfg, out, clock=clock)
    assert not out.exists()
    with pytest.raises(ExportError, match="laspy"):
        write_las(out, np.zeros((1, 3), np.float32), np.zeros((1, 3), np.uint8), SiteOrigin())


def test_empty_and_missing_database(tmp_path):
    db = tmp_path / "edgeagent.db"
    cfg = load_config(write_config(tmp_path, db))
    with pytest.raises(StoreError, match=rf"{db}: database not found: the daemon has not run yet"):
        export_site_cloud(cfg, tmp_path / "x.ply")
    make_schema_db(db).close()
    out = tmp_path / "x.ply"
    out.write_bytes(b"previous export")
    with pytest.raises(ExportError, match="no cloud of an ok registration in the database; nothing to export"):
        export_site_cloud(cfg, out, force=True)
    assert out.read_bytes() == b"previous export"  # a failed export leaves an earlier file alone


def test_aoi_crop_from_the_config(tmp_path):
    sample = make_sample_db(tmp_path / "edgeagent.db")
    cfg = load_config(write_config(tmp_path, sample.path, aoi=(-15.0, -15.0, 15.0, 15.0)))
    r = export_site_cloud(cfg, tmp_path / "x.ply", clock=clock)
    xyz, _ = read_ply(tmp_path / "x.ply")
    assert np.all(np.abs(xyz[:, :2]) <= 15.0)
    # crane-north's cloud spans [-10, 10] around the origin; the other two lie outside the AOI.
    assert r.point_count == len(sample.newest["crane-north"][0])
    assert r.cropped_to == (-15.0, -15.0, 15.0, 15.0)


def test_crop_aoi_is_inclusive():
    xyz = np.array([[0, 0, 0], [1, 1, 9], [1.01, 0, 0], [0, -0.01, 0]], np.float32)
    rgb = np.arange(12, dtype=np.uint8).reshape(4, 3)
    keep = crop_aoi(xyz, (0, 0, 1, 1))
    np.testing.assert_array_equal(xyz[keep], xyz[:2])
    np.testing.assert_array_equal(rgb[keep], rgb[:2])
    assert crop_aoi(xyz, ()).all()


def test_voxel_downsample_averages_per_voxel():
    xyz = np.array([[0.1, 0.1, 0.1], [0.3, 0.3, 0.3], [1.5, 0.2, 0.2], [-0.1, 0.0, 0.0]], np.float32)
    rgb = np.array([[0, 0, 0], [10, 20, 30], [255, 255, 255], [1, 1, 1]], np.uint8)
    vx, vr = voxel_downsample(xyz, rgb, 0.5)
    # voxels (-1,0,0), (0,0,0) holding two points, (3,0,0), sorted by index.
    np.testing.assert_allclose(vx, [[-0.1, 0, 0], [0.2, 0.2, 0.2], [1.5, 0.2, 0.2]], atol=1e-6)
    np.testing.assert_array_equal(vr, [[1, 1, 1], [5, 10, 15], [255, 255, 255]])
    with pytest.raises(BadInputError, match="positive"):
        voxel_downsample(xyz, rgb, 0.0)


def test_voxel_export_reduces_points(site, tmp_path):
    _, cfg = site
    full = export_site_cloud(cfg, tmp_path / "a.ply", clock=clock).point_count
    r = export_site_cloud(cfg, tmp_path / "b.ply", voxel=4.0, clock=clock)
    assert 0 < r.point_count < full and r.voxel_m == 4.0


def test_format_from_the_file_name(site, tmp_path):
    _, cfg = site
    with pytest.raises(BadInputError, match=r"x\.xyz: cannot tell the format"):
        export_site_cloud(cfg, tmp_path / "x.xyz")
    r = export_site_cloud(cfg, tmp_path / "x.xyz", fmt="ply", clock=clock)
    assert r.format == "ply" and read_ply(r.path)[0].shape == (r.point_count, 3)


def test_cli_json(site, tmp_path, capsys):
    sample, cfg = site
    out = tmp_path / "cli.ply"
    code = main(["export", "--config", cfg.source, "--out", str(out), "--camera", "crane-north",
                 "--camera", "tower-east", "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    doc = json.loads(captured.out)
    assert doc["path"] == str(out)
    assert doc["point_count"] == len(_stored(sample, ("crane-north", "tower-east"))[0])
    assert doc["cameras"] == ["crane-north", "tower-east"]
    assert read_ply(out)[0].shape == (doc["point_count"], 3)


def test_cli_errors_exit_codes(tmp_path, capsys):
    cfg = write_config(tmp_path, tmp_path / "none.db")
    assert main(["export", "--config", str(cfg), "--out", str(tmp_path / "x.ply")]) == 1
    assert "the daemon has not run yet" in capsys.readouterr().err
    assert main(["export", "--config", str(cfg), "--out", str(tmp_path / "x.xyz")]) == 2
    assert "cannot tell the format" in capsys.readouterr().err


def test_reference_manifest_errors_name_the_file(site, tmp_path):
    sample, _ = site
    ref = tmp_path / "REF"
    ref.mkdir()
    cfg = load_config(write_config(tmp_path, sample.path, reference=str(ref)))
    with pytest.raises(ExportError, match=rf"{ref / 'reference.json'}: reference manifest not found"):
        export_site_cloud(cfg, tmp_path / "x.ply", clock=clock)
    (ref / "reference.json").write_text(json.dumps({"origin": [1, 2], "crs": "local"}))
    with pytest.raises(ExportError, match="'origin' must be three numbers"):
        export_site_cloud(cfg, tmp_path / "x.ply", clock=clock)


def test_ply_header_names_origin_and_crs(tmp_path):
    sample = make_sample_db(tmp_path / "edgeagent.db")
    ref = tmp_path / "REF"
    ref.mkdir()
    (ref / "reference.json").write_text(json.dumps({"origin": [500000.0, 6200000.0, 50.0], "crs": 32632}))
    cfg = load_config(write_config(tmp_path, sample.path, reference=str(ref)))
    r = export_site_cloud(cfg, tmp_path / "x.ply", clock=clock)
    head = Path(r.path).read_bytes()[:400].decode("ascii", "replace")
    assert "comment site_origin 500000.0 6200000.0 50.0" in head and "comment crs EPSG:32632" in head


def test_with_reference_adds_the_survey_cloud(tmp_path):
    import edgeagent.survey.fabricate as fabricate
    from edgeagent.survey.bundle import ReferenceBundle, update_manifest

    ref = fabricate.fabricate_bundle(tmp_path / "REF", n_images=4, keypoints_per_image=120, n_points=300,
                                     width=320, height=240, focal=300.0, altitude=20.0)
    update_manifest(ref, origin=[500000.0, 6200000.0, 50.0], crs="EPSG:32632")
    bundle = ReferenceBundle.load(ref)
    sample = make_sample_db(tmp_path / "edgeagent.db")
    cfg = load_config(write_config(tmp_path, sample.path, reference=str(ref)))
    r = export_site_cloud(cfg, tmp_path / "x.ply", with_reference=True, clock=clock)
    stored, _ = _stored(sample)
    assert r.reference_points == len(bundle.points_xyz) > 0
    assert r.point_count == len(stored) + r.reference_points
    assert r.origin == SiteOrigin((500000.0, 6200000.0, 50.0), "EPSG:32632")
    xyz, rgb = read_ply(r.path)
    np.testing.assert_allclose(xyz[len(stored):], bundle.points_xyz.astype(np.float32), atol=1e-5)
    np.testing.assert_array_equal(rgb[len(stored):], bundle.points_rgb)


def test_with_reference_needs_a_reference(site, tmp_path):
    _, cfg = site
    with pytest.raises(ExportError, match="site.reference is empty"):
        export_site_cloud(cfg, tmp_path / "x.ply", with_reference=True, clock=clock)


# ------------------------------------------------------------------ argument edges (issue 17)


@pytest.mark.parametrize("value", ["inf", "-inf", "nan", "0", "-1"])
def test_cli_voxel_must_be_finite_and_positive(site, tmp_path, capsys, value):
    _, cfg = site
    out = tmp_path / "v.ply"
    assert main(["export", "--config", cfg.source, "--out", str(out), f"--voxel={value}"]) == 2
    err = capsys.readouterr().err
    assert "--voxel must be a finite positive size" in err and str(float(value)) in err
    assert not out.exists()
    with pytest.raises(BadInputError, match="finite positive"):
        voxel_downsample(np.zeros((3, 3), np.float32), np.zeros((3, 3), np.uint8), float("inf"))


def test_cli_existing_file_needs_force(site, tmp_path, capsys):
    _, cfg = site
    out = tmp_path / "site.ply"
    out.write_bytes(b"an earlier export")
    out.chmod(0o444)  # even a read-only one
    assert main(["export", "--config", cfg.source, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{out}: file exists; use --force" in err
    assert out.read_bytes() == b"an earlier export"
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # no temp file left
    assert main(["export", "--config", cfg.source, "--out", str(out), "--force"]) == 0, capsys.readouterr().err
    assert read_ply(out)[0].shape == (800, 3)


def test_a_file_made_while_exporting_is_not_replaced(tmp_path):
    """The no-overwrite rule holds at the rename too (a hard link fails on an existing name)."""
    from edgeagent.export import write_ply

    (tmp_path / "race").mkdir()
    out = tmp_path / "race" / "race.ply"
    out.write_bytes(b"someone else's")
    with pytest.raises(BadInputError, match="file exists"):
        write_ply(out, np.zeros((2, 3), np.float32), np.zeros((2, 3), np.uint8), overwrite=False)
    assert out.read_bytes() == b"someone else's"
    assert [p.name for p in out.parent.iterdir()] == ["race.ply"]  # no temp file left


def test_cli_missing_folder_is_an_error_unless_parents(site, tmp_path, capsys):
    _, cfg = site
    out = tmp_path / "no" / "such" / "site.ply"
    assert main(["export", "--config", cfg.source, "--out", str(out)]) == 2
    assert f"{out.parent}: folder does not exist; create it or use --parents" in capsys.readouterr().err
    assert not (tmp_path / "no").exists()
    assert main(["export", "--config", cfg.source, "--out", str(out), "--parents"]) == 0
    assert read_ply(out)[0].shape == (800, 3)


def test_cli_out_onto_a_folder_and_unknown_camera_exit_2(site, tmp_path, capsys):
    _, cfg = site
    folder = tmp_path / "exports.ply"
    folder.mkdir()
    assert main(["export", "--config", cfg.source, "--out", str(folder)]) == 2
    assert f"{folder}: is a folder" in capsys.readouterr().err
    assert main(["export", "--config", cfg.source, "--out", str(tmp_path / "c.ply"), "--camera", "nosuch"]) == 2
    err = capsys.readouterr().err
    assert "unknown camera(s) 'nosuch'" in err and "known: crane-north, gate-ptz, tower-east" in err


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_export_mode_follows_the_umask(site, tmp_path, umask):
    import os
    import stat

    _, cfg = site
    old = os.umask(umask)
    try:
        r = export_site_cloud(cfg, tmp_path / f"m{umask:o}.ply", clock=clock)
    finally:
        os.umask(old)
    assert stat.S_IMODE(r.path.stat().st_mode) == 0o666 & ~umask
