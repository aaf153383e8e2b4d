"""Bad survey inputs: clear errors that name the file, and never a half-written bundle."""

from __future__ import annotations

import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest

from edgeagent.errors import BadInputError, SurveyError
from edgeagent.survey.build import BuildOptions, Progress, build_survey, scan_images

LUND = "/work/shared/data/lund/images"


def _run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "edgeagent", "survey", *args], capture_output=True, text=True)


def test_empty_folder_exits_2_and_names_it(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    r = _run_cli("build", "--images", str(empty), "--out", str(tmp_path / "ref"))
    assert r.returncode == 2
    assert f"{empty}: 0 usable survey image(s)" in r.stderr
    assert not (tmp_path / "ref").exists()
    r = _run_cli("build", "--images", str(tmp_path / "absent"), "--out", str(tmp_path / "ref"))
    assert r.returncode == 2 and "absent: survey image folder does not exist" in r.stderr


def test_scan_skips_and_lists_non_images_and_corrupt_files(tmp_path):
    d = tmp_path / "imgs"
    d.mkdir()
    shutil.copy(f"{LUND}/01.jpg", d / "good.jpg")
    (d / "notes.txt").write_text("flight log")
    (d / "garbage.jpg").write_bytes(b"this is not a jpeg at all")
    data = (d / "good.jpg").read_bytes()
    (d / "truncated.jpg").write_bytes(data[: len(data) // 2])
    (d / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 40)
    (d / ".hidden.jpg").write_bytes(b"")
    usable, skipped = scan_images(d)
    assert usable == ["good.jpg"]
    reasons = {s["name"]: s["reason"] for s in skipped}
    assert set(reasons) == {"notes.txt", "garbage.jpg", "truncated.jpg", "broken.png"}
    assert "not an image" in reasons["notes.txt"]
    assert "truncated" in reasons["truncated.jpg"]
    assert "not a JPEG" in reasons["garbage.jpg"]
    assert "corrupt" in reasons["broken.png"]
    # One usable image is not a survey: the error names the folder and the skipped files.
    with pytest.raises(BadInputError, match=r"imgs: 1 usable survey image\(s\), at least 2 .*skipped: broken\.png"):
        build_survey(d, tmp_path / "ref", progress=Progress(quiet=True))
    assert not (tmp_path / "ref").exists()


def test_unrelated_images_do_not_reconstruct_and_exit_1(tmp_path):
    d = tmp_path / "noise"
    d.mkdir()
    rng = np.random.default_rng(3)
    for i in range(3):
        tex = cv2.resize(rng.integers(0, 256, (60, 80), dtype=np.uint8), (320, 240), interpolation=cv2.INTER_CUBIC)
        cv2.imwrite(str(d / f"n{i}.jpg"), tex)
    out = tmp_path / "ref"
    with pytest.raises(SurveyError, match="does not reconstruct: too few matches"):
        build_survey(d, out, BuildOptions(describe=None, max_features=1000), progress=Progress(quiet=True))
    assert not out.exists()
    assert not any(p.name.startswith(".ref.tmp") for p in tmp_path.iterdir())
    r = _run_cli("build", "--images", str(d), "--out", str(out), "--max-features", "1000", "--describe", "none")
    assert r.returncode == 1 and "too few matches" in r.stderr and not out.exists()
    # The second run resumed from the work folder of the first.
    assert (tmp_path / "ref.work" / "database.db").is_file()


def test_argument_conflicts(tmp_path):
    with pytest.raises(BadInputError, match="choose one georeference"):
        build_survey(LUND, tmp_path / "ref", BuildOptions(gps=True, georef="x.csv"), progress=Progress(quiet=True))
    with pytest.raises(BadInputError, match="nope.csv: georeference CSV does not exist"):
        build_survey(LUND, tmp_path / "ref", BuildOptions(georef=str(tmp_path / "nope.csv")), progress=Progress(quiet=True))
    obs = tmp_path / "obs.csv"
    obs.write_text("image,gcp,u,v\n01.jpg,G1,10,20\n")
    with pytest.raises(BadInputError, match="--gcp-observations image,gcp,u,v CSV needs --georef"):
        build_survey(LUND, tmp_path / "ref", BuildOptions(gcp_observations=str(obs)), progress=Progress(quiet=True))
    with pytest.raises(BadInputError, match="gcp_list.txt: GCP observations file does not exist"):
        build_survey(LUND, tmp_path / "ref", BuildOptions(gcp_observations=str(tmp_path / "gcp_list.txt")),
                     progress=Progress(quiet=True))
    with pytest.raises(BadInputError, match="--check-points needs --gcp-observations"):
        build_survey(LUND, tmp_path / "ref", BuildOptions(gps=True, check_points=("G1",)), progress=Progress(quiet=True))
    (tmp_path / "ref").mkdir()
    with pytest.raises(BadInputError, match="already exists"):
        build_survey(LUND, tmp_path / "ref", progress=Progress(quiet=True))


def test_info_on_a_non_bundle_names_the_file(tmp_path):
    r = _run_cli("info", str(tmp_path), "--json")
    assert r.returncode == 2 and f"{tmp_path / 'reference.json'}: missing" in r.stderr and r.stdout == ""


def test_import_errors_name_the_folder(tmp_path):
    from edgeagent.survey.importer import import_colmap

    with pytest.raises(BadInputError, match="model folder does not exist"):
        import_colmap(tmp_path / "sparse", LUND, tmp_path / "ref")
    (tmp_path / "sparse").mkdir()
    with pytest.raises(BadInputError, match="sparse: no COLMAP model here"):
        import_colmap(tmp_path / "sparse", LUND, tmp_path / "ref")
