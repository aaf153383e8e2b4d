"""The survey JPEGs' EXIF: GPS = the GT camera centre (site frame = local ENU about geo_origin), focal
length and 35 mm equivalent consistent with the GT intrinsics, as `survey build` (pycolmap) reads them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from edgeagent.survey.exif import read_exif
from edgeagent.survey.georef import lla_to_enu, read_centres_csv


def _meta(site: Path) -> dict:
    return json.loads((site / "sim.json").read_text())


def test_gps_exif_is_the_gt_centre_in_local_enu(sim_tiny: Path):
    meta = _meta(sim_tiny)
    geo = meta["geo_origin"]
    origin = np.array([geo["lat"], geo["lon"], geo["alt_m"]])
    gt = read_centres_csv(sim_tiny / "survey" / "gt" / "centres.csv")
    assert meta["survey"]["exif"]["gps"] is True
    worst = 0.0
    for rec in meta["survey"]["images"]:
        info = read_exif(sim_tiny / "survey" / "images" / rec["name"])
        assert info.has_gps and info.altitude is not None, rec["name"]
        enu = lla_to_enu(np.array([[info.latitude, info.longitude, info.altitude]]), origin)[0]
        worst = max(worst, float(np.linalg.norm(enu - gt[rec["name"]])))
    # EXIF keeps 1e-6 arc second (0.03 mm) and 0.1 mm of altitude; centres.csv 1 micrometre.
    assert worst < 1e-3, worst


def test_focal_exif_gives_survey_build_a_prior_within_one_percent(sim_tiny: Path, tmp_path: Path):
    """pycolmap's import (what `survey build` runs) turns the EXIF into the camera's focal prior."""
    import pycolmap

    meta = _meta(sim_tiny)
    s = meta["survey"]
    fx = s["params"][0]
    exif = s["exif"]
    info = read_exif(sim_tiny / "survey" / "images" / s["images"][0]["name"])
    assert (info.focal_mm, info.focal_35mm) == (exif["focal_mm"], exif["focal_35mm"])
    assert (info.make, info.model) == (exif["make"], exif["model"])
    # FocalLength on the recorded sensor width is the GT focal to the written 1e-6 mm ...
    assert info.focal_mm / exif["sensor_width_mm"] * s["width"] == pytest.approx(fx, rel=1e-6)
    # ... and the 35 mm equivalent (by the diagonal, rounded to whole mm as EXIF stores it) within 1 %.
    assert info.focal_35mm / np.hypot(36, 24) * np.hypot(s["width"], s["height"]) == pytest.approx(
        fx, rel=0.01
    )
    db = tmp_path / "database.db"
    pycolmap.Database.open(db).close()
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "SIMPLE_RADIAL"  # as survey build
    pycolmap.import_images(
        db, sim_tiny / "survey" / "images", camera_mode=pycolmap.CameraMode.SINGLE, options=reader
    )
    d = pycolmap.Database.open(db)
    try:
        (cam,) = d.read_all_cameras()
        priors = d.read_all_pose_priors()
    finally:
        d.close()
    assert cam.has_prior_focal_length
    assert cam.params[0] == pytest.approx(fx, rel=0.01), (cam.params[0], fx)
    assert len(priors) == len(s["images"])
