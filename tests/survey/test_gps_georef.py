"""`survey build --gps` on the tiny sim with realistic, drifting GPS and a stretch of bad fixes.

The photos are the fixture's with their EXIF GPS rewritten by the simulator's own error model
(``edgeagent.sim.generate.rewrite_survey_gps``); the build resumes the fixture's SfM (real pycolmap), so
only the georeference, the bundle adjustment with position priors and the write run.
"""

from __future__ import annotations

import io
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


def _centre_errors(site: Path, ref: Path, offset: np.ndarray) -> np.ndarray:
    """Bundle camera centres against the GT centres moved by ``offset`` (site metres), in the bundle's
    frame (ENU about its origin_lla; a shift of the sim's frame, so vectors carry over), metres."""
    b = ReferenceBundle.load(ref)
    geo = json.loads((site / "sim.json").read_text())["geo_origin"]
    gt = read_centres_csv(site / "survey" / "gt" / "centres.csv")
    lla = enu_to_lla(np.array([gt[n] + offset for n in b.image_names]), [geo["lat"], geo["lon"], geo["alt_m"]])
    expected = lla_to_enu(lla, b.manifest["origin_lla"])
    return np.linalg.norm(np.array([b.camera(n).centre for n in b.image_names]) - expected, axis=1)


def _common_offset(site: Path, images: Path, bad: dict[str, str]) -> np.ndarray:
    """The mean error of the good fixes (site metres): the part of the GPS error shared by the whole
    flight (its offset, and the wander that a short flight cannot average out)."""
    gt = read_centres_csv(site / "survey" / "gt" / "centres.csv")
    rows = [r.split(",") for r in (images.parent / "gps.csv").read_text().splitlines()[1:]]
    return np.mean([np.array([float(v) for v in r[1:4]]) - gt[r[0]] for r in rows if r[0] not in bad], axis=0)


def test_bad_fixes_are_named_and_the_rest_hold_the_frame(reference_tiny_report, sim_tiny, tmp_path):
    from edgeagent.commands.survey import georef_summary
    from edgeagent.sim.generate import rewrite_survey_gps
    from edgeagent.survey.build import Progress, build_survey

    site = Path(sim_tiny)
    images = rewrite_survey_gps(site, tmp_path / "noisy" / "images", CONSUMER, seed=0)
    bad = _faults(images)
    assert sorted(set(bad.values())) == ["jump", "stale"]
    log = io.StringIO()
    report = build_survey(images, tmp_path / "ref", _same_build(reference_tiny_report, gps=True),
                          progress=Progress(stream=log))
    g = report["georeference"]
    assert report["resumed"] == ["extract", "match", "map"]
    assert sorted(g["rejected"]) == sorted(bad), g["rejected"]  # every bad fix, and no good one
    for name, fault in bad.items():
        assert g["rejected"][name].startswith("stale fix" if fault == "stale" else "jump"), g["rejected"][name]
    n = report["images_registered"]
    assert g["inliers"] == n - len(bad) and g["items_used"] == n
    assert f"{n - len(bad)}/{n} support it" in georef_summary(g)
    assert g["position_priors"]["priors"] == n - len(bad)
    # Between --min-georef-inliers (0.6) and 0.9 of the fixes: a loud warning naming the rejected ones.
    warning = next(line for line in log.getvalue().splitlines() if "WARNING" in line)
    assert f"only {n - len(bad)} of {n} GPS positions" in warning and all(name in warning for name in bad)
    # survey info shows the same: the support, the rejected fixes with reasons, the GPS check.
    from edgeagent.survey.info import bundle_info, format_info

    info = bundle_info(tmp_path / "ref")
    assert info["georeference"]["rejected"] == g["rejected"] and info["georeference"]["inliers"] == n - len(bad)
    text = format_info(info)
    assert all(f"rejected    {name}:" in text for name in bad) and "stale fix(es)" in text
    # An error shared by every good fix is indistinguishable from a shifted site: no GPS-only
    # georeference sees it (check points do, test_check_points.py). "Within 0.5 m of truth" is asked of
    # what the build controls: truth moved by that common offset (measured: median 0.25 m, max 0.38 m;
    # without the move the centres are off by the offset itself, ~3.2 m here).
    offset = _common_offset(site, images, bad)
    err = _centre_errors(site, tmp_path / "ref", offset)
    assert np.median(err) <= 0.5 and err.max() <= 0.5, err
    assert np.median(_centre_errors(site, tmp_path / "ref", np.zeros(3))) > np.linalg.norm(offset) - 0.5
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
