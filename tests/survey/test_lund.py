"""Real photos: the 29 lund iPhone images with GPS EXIF, built through the CLI with --gps."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from edgeagent.survey.bundle import ReferenceBundle
from edgeagent.survey.exif import read_exif
from edgeagent.survey.georef import lla_to_enu

LUND = Path("/work/shared/data/lund/images")

pytestmark = [
    pytest.mark.slow,
    # About 2 minutes on a quiet 2-core box; allow for a loaded one.
    pytest.mark.timeout(1800),
    pytest.mark.skipif(not LUND.is_dir(), reason="lund photos not present"),
]


@pytest.fixture(scope="module")
def lund_ref(tmp_path_factory) -> tuple[Path, dict, dict]:
    out = tmp_path_factory.mktemp("lund") / "ref"
    # 4096 SIFT features without upsampling keep extraction and the exhaustive matching of 406 pairs
    # short on 2 cores (the figures in docs/survey.md use the defaults).
    build = subprocess.run(
        [sys.executable, "-m", "edgeagent", "survey", "build", "--images", str(LUND), "--out", str(out), "--gps",
         "--max-features", "4096", "--sift-first-octave", "0", "--json"],
        capture_output=True, text=True,
    )
    assert build.returncode == 0, build.stderr[-3000:]
    info = subprocess.run(
        [sys.executable, "-m", "edgeagent", "survey", "info", str(out), "--json"],
        capture_output=True, text=True, check=True,
    )
    return out, json.loads(build.stdout), json.loads(info.stdout)


def test_lund_registers_at_least_25_images(lund_ref):
    _, report, info = lund_ref
    assert report["images_usable"] == 29
    assert report["images_registered"] >= 25, report["left_out"]
    assert info["registered_images"] == report["images_registered"]
    assert info["points"] > 500 and info["mean_reprojection_error_px"] < 2.0


def test_lund_gps_georeference_is_metric_and_level(lund_ref):
    out, report, info = lund_ref
    g = info["georeference"]
    assert g["method"] == "gps" and g["inliers"] >= 20
    # Phone GPS is good to a few metres.
    assert g["residuals"]["median_m"] < 8.0
    assert info["crs"].startswith("WGS 84 / topocentric ENU") and info["crs_wkt"] and len(info["origin_lla"]) == 3
    b = ReferenceBundle.load(out)
    # Camera centres follow the GPS track in ENU metres (the walk is ~180 m long).
    names = b.image_names
    lla = np.array([[e.latitude, e.longitude, e.altitude] for e in (read_exif(LUND / n) for n in names)])
    enu = lla_to_enu(lla, np.asarray(info["origin_lla"]))
    centres = np.array([b.camera(n).centre for n in names])
    horizontal = np.linalg.norm(centres[:, :2] - enu[:, :2], axis=1)
    assert np.median(horizontal) < 8.0
    # z up: photos taken at eye level, so every camera looks roughly horizontally.
    pitch = [np.degrees(np.arcsin(b.camera(n).cam_from_world[2, 2])) for n in names]
    assert np.median(np.abs(pitch)) < 25.0
    # Street-level scene: points lie around the cameras' height band, not kilometres away.
    assert np.percentile(np.abs(b.points_xyz[:, 2] - np.median(centres[:, 2])), 50) < 15.0


def test_lund_utm_frame(lund_ref):
    """--utm: the same model re-georeferenced into UTM zone 33N minus a rounded origin."""
    import pycolmap

    from edgeagent.survey.build import BuildOptions, Progress
    from edgeagent.survey.georef_apply import georeference_model

    out, _, _ = lund_ref
    rec = pycolmap.Reconstruction(str(out / "sparse"))
    georef, frame = georeference_model(rec, LUND, BuildOptions(gps=True, utm=True), progress=Progress(quiet=True))
    assert frame["crs"] == "EPSG:32633"
    east, north, _ = frame["origin"]
    # Lund is ~1.8 deg west of zone 33's central meridian (15 E) at 55.7 N.
    assert 380_000 < east < 395_000 and 6_160_000 < north < 6_190_000
    assert east == round(east) and georef["residuals"]["median_m"] < 8.0
    # Site coordinates stay small (float32-safe): the cameras are within a few hundred metres of the origin.
    centres = np.array([rec.image(i).projection_center() for i in rec.reg_image_ids()])
    assert np.abs(centres).max() < 500.0
