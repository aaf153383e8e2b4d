"""The survey JPEGs' EXIF: GPS = the GT camera centre plus the modelled GPS error (survey/gt/gps.csv; site
frame = local ENU about geo_origin), exactly the GT centre with the ``exact`` model; focal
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


def _exif_enu(images: Path, names: list[str], origin: np.ndarray) -> dict[str, np.ndarray]:
    out = {}
    for n in names:
        info = read_exif(images / n)
        assert info.has_gps and info.altitude is not None, n
        out[n] = lla_to_enu(np.array([[info.latitude, info.longitude, info.altitude]]), origin)[0]
    return out


def test_gps_exif_is_the_gt_centre_plus_the_recorded_error(sim_tiny: Path, tmp_path: Path):
    from edgeagent.sim.generate import rewrite_survey_gps
    from edgeagent.sim.gps import EXACT

    meta = _meta(sim_tiny)
    geo = meta["geo_origin"]
    origin = np.array([geo["lat"], geo["lon"], geo["alt_m"]])
    gt = read_centres_csv(sim_tiny / "survey" / "gt" / "centres.csv")
    assert meta["survey"]["exif"]["gps"] is True
    names = [r["name"] for r in meta["survey"]["images"]]
    rows = [line.split(",") for line in (sim_tiny / "survey" / "gt" / "gps.csv").read_text().splitlines()[1:]]
    written = {r[0]: np.array([float(v) for v in r[1:4]]) for r in rows}
    faults = {r[0]: r[4] for r in rows if r[4]}
    assert faults == meta["survey"]["exif"]["gps_faults"] and sorted(set(faults.values())) == ["jump", "stale"]
    enu = _exif_enu(sim_tiny / "survey" / "images", names, origin)
    # EXIF keeps 1e-6 arc second (0.03 mm) and 0.1 mm of altitude; the CSVs 1 micrometre.
    assert max(np.linalg.norm(enu[n] - written[n]) for n in names) < 1e-3
    # The default (consumer) error is metres, not millimetres.
    assert np.median([np.linalg.norm(enu[n] - gt[n]) for n in names]) > 0.5
    exact = rewrite_survey_gps(sim_tiny, tmp_path / "images", EXACT)
    enu = _exif_enu(exact, names, origin)
    assert max(np.linalg.norm(enu[n] - gt[n]) for n in names) < 1e-3
    assert (exact / names[0]).stat().st_size > 0.9 * (sim_tiny / "survey" / "images" / names[0]).stat().st_size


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
