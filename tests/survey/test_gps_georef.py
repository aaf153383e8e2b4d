"""`survey build --gps` on the tiny sim with realistic, drifting GPS and a stretch of bad fixes.

The photos are the fixture's with their EXIF GPS rewritten by the simulator's own error model
(``edgeagent.sim.generate.rewrite_survey_gps``); the build resumes the fixture's SfM (real pycolmap), so
only the georeference, the bundle adjustment with position priors and the write run.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from edgeagent.errors import SurveyError
from edgeagent.sim.gps import CONSUMER
from edgeagent.survey.bundle import ReferenceBundle
from edgeagent.survey.georef import enu_to_lla, lla_to_enu, read_centres_csv


def _same_build(report: dict, **changes):
    from edgeagent.survey.build import BuildOptions

    keep = {k: report["options"][k] for k in ("max_features", "max_image_size", "sift_first_octave", "mapper")}
    return BuildOptions(**keep, work=report["work_dir"], describe=None, **changes)


def _faults(images: Path) -> dict[str, str]:
    rows = [r.split(",") for r in (images.parent / "gps.csv").read_text().splitlines()[1:]]
    return {r[0]: r[4] for r in rows if r[4]}


def _centre_errors(site: Path, ref: Path) -> np.ndarray:
    """Bundle camera centres against the GT centres in the bundle's frame (ENU about its origin_lla), m."""
    b = ReferenceBundle.load(ref)
    geo = json.loads((site / "sim.json").read_text())["geo_origin"]
    gt = read_centres_csv(site / "survey" / "gt" / "centres.csv")
    lla = enu_to_lla(np.array([gt[n] for n in b.image_names]), [geo["lat"], geo["lon"], geo["alt_m"]])
    expected = lla_to_enu(lla, b.manifest["origin_lla"])
    return np.linalg.norm(np.array([b.camera(n).centre for n in b.image_names]) - expected, axis=1)


def test_bad_fixes_are_named_and_the_rest_hold_the_frame(reference_tiny_report, sim_tiny, tmp_path):
    from edgeagent.commands.survey import georef_summary
    from edgeagent.sim.generate import rewrite_survey_gps
    from edgeagent.survey.build import Progress, build_survey

    site = Path(sim_tiny)
    # The consumer model without its common offset of the whole flight: a shift shared by every fix is
    # indistinguishable from a shifted site (only GCPs or check points see it, docs/sim.md), so "within
    # 0.5 m of truth" is asked of what the build can control: noise, wander, drift and the bad fixes.
    model = replace(CONSUMER, bias_xy=0.0, bias_z=0.0)
    images = rewrite_survey_gps(site, tmp_path / "noisy" / "images", model, seed=0)
    bad = _faults(images)
    assert sorted(set(bad.values())) == ["jump", "stale"]
    report = build_survey(images, tmp_path / "ref", _same_build(reference_tiny_report, gps=True),
                          progress=Progress(quiet=True))
    g = report["georeference"]
    assert report["resumed"] == ["extract", "match", "map"]
    assert sorted(g["rejected"]) == sorted(bad), g["rejected"]  # every bad fix, and no good one
    for name, fault in bad.items():
        assert g["rejected"][name].startswith("stale fix" if fault == "stale" else "jump"), g["rejected"][name]
    n = report["images_registered"]
    assert g["inliers"] == n - len(bad) and g["items_used"] == n
    assert f"{n - len(bad)}/{n} support it" in georef_summary(g)
    assert g["position_priors"]["priors"] == n - len(bad)
    err = _centre_errors(site, tmp_path / "ref")
    assert np.median(err) <= 0.5 and err.max() <= 0.5, err
    # The rejected fixes are far off; the residuals of all images say so, the inliers' do not.
    assert g["residuals"]["all"]["max_m"] > 10.0 > 2.0 > g["residuals"]["max_m"]


def test_gps_bad_in_most_photos_fails_naming_them(reference_tiny_report, sim_tiny, tmp_path):
    from edgeagent.sim.generate import rewrite_survey_gps
    from edgeagent.survey.build import Progress, build_survey

    site = Path(sim_tiny)
    model = replace(CONSUMER, jumps=3, jump_len=2, jump_m=(20.0, 40.0), stale=1)
    images = rewrite_survey_gps(site, tmp_path / "bad" / "images", model, seed=1)
    bad = _faults(images)
    assert len(bad) >= 5, bad
    out = tmp_path / "ref"
    with pytest.raises(SurveyError, match=r"only \d+ of 12 GPS positions .*--min-georef-inliers 0\.6") as exc:
        build_survey(images, out, _same_build(reference_tiny_report, gps=True), progress=Progress(quiet=True))
    for name in bad:
        assert name in str(exc.value), (name, str(exc.value))
    assert not out.exists()
