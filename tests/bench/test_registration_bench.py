"""edgeagent bench registration: the pointmap options (--profile, --size, --set) and the JSON they produce,
on the tiny simulated site with the oracle reference (one frame, the cheap methods)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from edgeagent.bench.registration import parse_overrides, parse_size
from edgeagent.cli import main
from edgeagent.errors import BadInputError

METHOD_KEYS = {"rmse_m", "median_m", "mean_m", "std_m", "centre_err_m", "rot_err_deg", "frames_ok", "frames", "time_s"}


def test_size_and_set_parse_and_name_what_is_wrong():
    assert parse_size("512x384") == (512, 384) and parse_size("320X240") == (320, 240)
    for bad in ("512", "500x384", "axb", "0x16"):
        with pytest.raises(BadInputError, match="--size"):
            parse_size(bad)
    assert parse_overrides(["conf_slope=0", "focal_rel=0.05"], "site") == {"conf_slope": 0.0, "focal_rel": 0.05}
    with pytest.raises(BadInputError, match="'bogus'"):
        parse_overrides(["bogus=1"], "site")
    with pytest.raises(BadInputError, match="'x'.*conf_slope"):
        parse_overrides(["conf_slope=x"], "site")
    with pytest.raises(BadInputError, match="KEY=VALUE"):
        parse_overrides(["conf_slope"], "site")


def test_bad_options_exit_2_naming_them(sim_tiny: Path, tmp_path: Path, capsys):
    base = ["bench", "registration", "--sim", str(sim_tiny), "--reference", "gt", "--cache", str(tmp_path)]
    assert main([*base, "--set", "no_such_key=1"]) == 2
    assert "no_such_key" in capsys.readouterr().err
    assert main([*base, "--set", "conf_slope=steep"]) == 2
    assert "steep" in capsys.readouterr().err
    assert main([*base, "--size", "500x300"]) == 2
    assert "500x300" in capsys.readouterr().err
    assert main([*base, "--reg", "max_inlier_rmse_m=5"]) == 2  # a check that could never fail
    assert "max_inlier_rmse_m" in capsys.readouterr().err
    # A label that meant something else before (the Sim3 on pnp's pose) names what to ask for now.
    assert main([*base, "--methods", "2dfm-ransac+pnp"]) == 2
    assert "2dfm-ransac+pnp is now 2dfm-ransac" in capsys.readouterr().err


def test_profile_size_and_set_reach_the_json(sim_tiny: Path, tmp_path: Path, capsys):
    out = tmp_path / "b.json"
    rc = main(["bench", "registration", "--sim", str(sim_tiny), "--reference", "gt", "--cache", str(tmp_path),
               "--frames", "1", "--methods", "2dfm-ransac-sim3,icp-p2p-0.25,pnp", "--profile", "zero-shot",
               "--size", "320x240", "--set", "conf_slope=0", "--set", "focal_rel=0.05", "--json", str(out)])
    assert rc == 0
    doc = json.loads(out.read_text())
    assert doc["profile"] == "zero-shot" and doc["size"] == "320x240"
    pm = doc["pointmap"]
    assert pm["overrides"] == {"conf_slope": 0.0, "focal_rel": 0.05}
    assert pm["params"]["noise_rel"] == 0.025 and pm["params"]["conf_slope"] == 0.0
    # conf_slope = 0: the confidence ignores the image, so (almost) every gross outlier passes.
    assert 0.95 < pm["outliers_above_threshold"] <= 1.0
    assert {"random", "flying", "repetition"} == set(pm["by_kind"])
    assert {"2dfm-ransac-sim3", "2dfm-ransac-sim3-unfiltered", "icp-p2p-0.25", "icp-p2p-0.25-dense", "gt-pose",
            "gt-pose-filtered", "pnp"} == set(doc["methods"])
    # The cloud filter is scored (with the truth, in the bench only): shares in [0, 1].
    assert 0.0 <= pm["filter"]["surface_kept"] <= 1.0 and 0.0 <= pm["filter"]["outliers_removed"] <= 1.0
    for name, row in doc["methods"].items():
        assert set(row) >= METHOD_KEYS, name
        assert row["frames"] == 1 and 0 <= row["frames_ok"] <= 1
    assert doc["methods"]["gt-pose"]["centre_err_m"] == 0.0 and math.isfinite(doc["methods"]["gt-pose"]["rmse_m"])
    # Rows that use the simulator's ground truth say so, in the summary and per frame (the GT-pose floors, and
    # the baselines: GT scale, ICP a start near the GT pose); the reference too.
    assert {m for m, row in doc["methods"].items() if row["uses_ground_truth"]} == {
        "gt-pose", "gt-pose-filtered", "icp-p2p-0.25", "icp-p2p-0.25-dense"}
    assert all(row["uses_ground_truth"] == (m.startswith(("gt-pose", "icp")))
               for m, row in doc["per_frame"][0]["methods"].items())
    assert doc["labels"]["2dfm-ransac-sim3"].startswith("2DFM-RANSAC, the pointmap's Sim3 alone")
    assert doc["scored_through"]["identity"] is True  # an exact reference is used as it is
    assert doc["reference_georef"]["uses_ground_truth"] is True  # the GT oracle bundle
    assert doc["per_frame"][0]["pointmap"]["gross"] > 0
    text = capsys.readouterr().out
    assert "profile zero-shot at 320x240" in text and "dense GT" in text and "above conf_threshold 3" in text


def test_georef_gps_reference_is_scored_through_the_survey_similarity(sim_tiny: Path, tmp_path: Path):
    """A bundle georeferenced by the survey's simulated consumer GPS (its ENU origin the fixes' centroid, metres
    off the simulator's frame): the methods run in its frame and are scored through the survey similarity,
    so pnp's camera lands centimetres from the truth, not metres."""
    from edgeagent.bench.registration import run_bench
    from edgeagent.survey.build import BuildOptions, Progress, build_survey

    ref = tmp_path / "ref-gps"
    build_survey(Path(sim_tiny) / "survey" / "images", ref, BuildOptions(gps=True, max_features=4000, sift_first_octave=0),
                 progress=Progress(quiet=True))
    doc = run_bench(Path(sim_tiny), ref, 1, ["pnp"], progress=False)
    assert doc["reference_georef"]["method"] == "gps" and doc["reference_georef"]["uses_ground_truth"] is False
    via = doc["scored_through"]
    assert via["identity"] is False and via["shift_m"] > 5.0 and via["residual_median_m"] < 0.05
    row = doc["methods"]["pnp"]
    assert row["frames_ok"] == 1 and row["centre_err_m"] < 0.15 and row["uses_ground_truth"] is False
