"""Georeferencing: geodetic conversions, robust similarity fits, CSV readers, EXIF."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.errors import BadInputError, SurveyError
from edgeagent.geometry import apply_transform, rotation_from_axis_angle, sim3_matrix
from edgeagent.survey.crs import geodetic_to, utm_epsg
from edgeagent.survey.exif import read_exif
from edgeagent.survey.georef import (
    collinearity,
    enu_to_lla,
    lla_to_enu,
    read_centres_csv,
    read_gcp_observations_csv,
    robust_similarity,
    triangulate_rays,
    upright_similarity,
)

#: WGS 84 ellipsoid, for the hand-computed expectations (the code itself uses pyproj).
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563

LUND = "/work/shared/data/lund/images"


def test_enu_of_small_offsets_matches_the_local_radius():
    origin = np.array([55.7, 13.2, 30.0])
    pts = np.array([[55.7 + 1e-3, 13.2, 30.0], [55.7, 13.2 + 1e-3, 30.0], [55.7, 13.2, 40.0]])
    enu = lla_to_enu(pts, origin)
    # 1e-3 deg of latitude ~ 111.3 m; of longitude ~ 111.3 cos(lat) km/deg; height goes to up.
    assert enu[0, 1] == pytest.approx(111.33, abs=0.2) and abs(enu[0, 0]) < 1e-6
    assert enu[1, 0] == pytest.approx(111.32 * np.cos(np.radians(55.7)), abs=0.2)
    assert enu[2] == pytest.approx([0.0, 0.0, 10.0], abs=1e-6)


def test_enu_to_lla_inverts_lla_to_enu_over_ten_kilometres():
    rng = np.random.default_rng(3)
    enu = rng.uniform(-10_000, 10_000, (500, 3)) * np.array([1, 1, 0.1])
    for origin in ([31.2304, 121.4737, 4.0], [-33.9, 151.2, -20.0], [69.6, -18.9, 300.0], [0.0, 180.0, 0.0]):
        assert np.abs(lla_to_enu(enu_to_lla(enu, origin), origin) - enu).max() < 1e-6


def test_enu_to_lla_hand_cases():
    origin = np.array([31.2304, 121.4737, 4.0])
    same = enu_to_lla(np.zeros(3), origin)[0]
    assert same[:2] == pytest.approx(origin[:2], abs=1e-12) and same[2] == pytest.approx(origin[2], abs=1e-8)
    # 100 m east is perpendicular to the meridian plane, at (N + h) cos(lat) from the polar axis: the
    # longitude turns by atan(100 / that). The tangent plane rises above the ellipsoid by ~100^2 / 2N.
    lat = np.radians(origin[0])
    n = WGS84_A / np.sqrt(1 - WGS84_F * (2 - WGS84_F) * np.sin(lat) ** 2)
    east = enu_to_lla(np.array([100.0, 0.0, 0.0]), origin)[0]
    dlon = np.degrees(np.arctan(100.0 / ((n + origin[2]) * np.cos(lat))))
    assert east[1] - origin[1] == pytest.approx(dlon, abs=1e-12)
    assert east[0] == pytest.approx(origin[0], abs=1e-8)
    assert east[2] - origin[2] == pytest.approx(100.0**2 / (2 * n), abs=1e-5)  # 0.78 mm
    up = enu_to_lla(np.array([0.0, 0.0, 50.0]), origin)[0]
    assert up[:2] == pytest.approx(origin[:2], abs=1e-12) and up[2] == pytest.approx(54.0, abs=1e-8)


def test_utm_on_the_central_meridian_is_the_scaled_meridian_arc():
    assert utm_epsg(55.7, 13.2) == 32633
    assert utm_epsg(-33.9, 151.2) == 32756
    en = geodetic_to("EPSG:32633", np.array([[45.0, 15.0, 12.0]]))[0]
    assert en[0] == pytest.approx(500000.0, abs=1e-6)
    assert en[1] == pytest.approx(0.9996 * 4984944.378, abs=0.01)  # WGS84 meridian arc to 45 deg
    assert en[2] == 12.0
    south = geodetic_to("EPSG:32733", np.array([[-45.0, 15.0, 0.0]]))[0]
    assert south[1] == pytest.approx(10_000_000.0 - 0.9996 * 4984944.378, abs=0.01)


def _grid(n: int = 20, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(-20, 20, (n, 3)) * np.array([1, 1, 0.3])


def test_robust_similarity_recovers_the_transform_despite_outliers():
    src = _grid()
    truth = sim3_matrix(2.5, rotation_from_axis_angle([0.3, -0.2, 1.0], 1.1), [100.0, -40.0, 7.0])
    dst = apply_transform(truth, src)
    dst[[3, 11]] += np.array([30.0, -12.0, 5.0])  # two wrong centres
    fit = robust_similarity(src, dst, threshold=0.5)
    assert fit.kind == "sim3"
    assert list(np.flatnonzero(~fit.inliers)) == [3, 11]
    assert np.allclose(fit.matrix, truth, atol=1e-8)
    assert fit.median < 1e-8 and fit.residuals[3] > 10


def test_robust_similarity_needs_three_items():
    with pytest.raises(SurveyError, match="2 usable item"):
        robust_similarity(np.zeros((2, 3)), np.zeros((2, 3)), 1.0)


def test_upright_fit_on_a_street_recovers_heading_scale_and_level():
    # Cameras along a nearly straight street; model frame = site rotated, scaled, shifted.
    t = np.linspace(0, 150, 25)
    site = np.column_stack([t * 0.4, t, 1.6 + 0.05 * np.sin(t)])
    assert collinearity(site) < 0.12
    truth = sim3_matrix(3.0, rotation_from_axis_angle([1.0, 0.4, 0.2], 0.9), [5.0, 1.0, -2.0])
    model = apply_transform(np.linalg.inv(truth), site)
    up_model = np.linalg.inv(truth)[:3, :3] @ np.array([0.0, 0.0, 1.0])
    up_model /= np.linalg.norm(up_model)
    noisy = site + np.random.default_rng(0).normal(0, [2.0, 2.0, 3.0], site.shape)
    fit = upright_similarity(model, noisy, up_model, threshold=15.0)
    assert fit.kind == "upright" and fit.inliers.all()
    s = np.cbrt(np.linalg.det(fit.matrix[:3, :3]))
    assert s == pytest.approx(3.0, rel=0.05)
    # z up is kept exactly: the fitted rotation maps model-up to site +z.
    up_fitted = fit.matrix[:3, :3] @ up_model / s
    assert up_fitted == pytest.approx([0, 0, 1], abs=1e-9)
    assert np.median(np.linalg.norm(apply_transform(fit.matrix, model) - site, axis=1)) < 1.5


def test_triangulate_rays_meets_at_the_point():
    x = np.array([1.0, 2.0, 0.5])
    poses, rays = [], []
    for c in ([0, 0, 10], [5, 0, 10], [0, 6, 12]):
        r = np.diag([1.0, -1.0, -1.0])
        t = -r @ np.array(c, dtype=float)
        poses.append(np.column_stack([r, t]))
        rays.append(r @ x + t)
    assert triangulate_rays(poses, rays) == pytest.approx(x, abs=1e-9)


def test_centres_csv_accepts_the_simulator_header_and_names_bad_lines(tmp_path):
    p = tmp_path / "centres.csv"
    p.write_text("name,x,y,z\nshot_a.jpg,1,2,3\n\n# comment\nshot_b.jpg, 4.5 ,5,6\n")
    got = read_centres_csv(p)
    assert list(got) == ["shot_a.jpg", "shot_b.jpg"] and got["shot_b.jpg"] == pytest.approx([4.5, 5, 6])
    p.write_text("image,x,y,z\na.jpg,1,2\n")
    with pytest.raises(BadInputError, match=r"centres\.csv:2: expected image,x,y,z"):
        read_centres_csv(p)
    p.write_text("a.jpg,1,two,3\n")
    with pytest.raises(BadInputError, match=r"centres\.csv:1: x, y, z must be numbers"):
        read_centres_csv(p)
    p.write_text("image,x,y,z\n")
    with pytest.raises(BadInputError, match="no camera centres"):
        read_centres_csv(p)
    with pytest.raises(BadInputError, match="missing.csv: cannot read"):
        read_centres_csv(tmp_path / "missing.csv")
    o = tmp_path / "obs.csv"
    o.write_text("image,gcp,u,v\na.jpg,G1,10.5,20\n")
    assert read_gcp_observations_csv(o) == [("a.jpg", "G1", 10.5, 20.0)]


def test_exif_reader_finds_gps_and_focal_in_the_lund_photos(tmp_path):
    info = read_exif(f"{LUND}/01.jpg")
    assert info.has_gps and info.has_focal
    assert info.latitude == pytest.approx(55.6982, abs=1e-3)
    assert info.longitude == pytest.approx(13.1954, abs=1e-3)
    assert info.focal_mm == pytest.approx(4.3)
    import cv2

    png = tmp_path / "x.png"
    cv2.imwrite(str(png), np.zeros((8, 8, 3), np.uint8))
    jpg = tmp_path / "x.jpg"
    cv2.imwrite(str(jpg), np.zeros((8, 8, 3), np.uint8))
    assert not read_exif(png).has_gps and not read_exif(jpg).has_focal
    assert read_exif(tmp_path / "absent.jpg") == read_exif(png)
