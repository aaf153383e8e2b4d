"""Layout, formats and determinism of a generated site (the session's tiny preset)."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pycolmap
import pytest

from edgeagent.errors import SimError
from edgeagent.sim import generate
from edgeagent.sim.colmap_text import read_model
from edgeagent.sim.scene import build_site


def _digest(root: Path, patterns: tuple[str, ...]) -> dict[str, str]:
    out = {}
    for pat in patterns:
        for f in sorted(p for p in root.glob(pat) if p.is_file()):
            out[str(f.relative_to(root))] = hashlib.sha256(f.read_bytes()).hexdigest()
    return out


_DETERMINISTIC = ("survey/images/*.jpg", "survey/gt/*", "survey/gt/depth/*.npy", "cameras/*/frames/*.png",
                  "cameras/*/gt/*.txt", "cameras/*/gt/depth/*.npy", "gt/*.ply", "gt/plan.ifc", "sim.json")  # fmt: skip


def test_layout_matches_the_documented_one(sim_tiny: Path):
    meta = json.loads((sim_tiny / "sim.json").read_text())
    assert meta["format"] == "edgeagent-sim/1" and meta["preset"] == "tiny" and meta["seed"] == 0
    for key in ("geo_origin", "site", "crane", "sun", "stages", "survey", "cameras", "pointmap_model"):
        assert key in meta, key
    images = sorted(p.name for p in (sim_tiny / "survey" / "images").glob("*.jpg"))
    assert len(images) == len(meta["survey"]["images"]) >= 10
    assert {p.stem for p in (sim_tiny / "survey" / "gt" / "depth").glob("*.npy")} == {Path(n).stem for n in images}
    assert (sim_tiny / "survey" / "gt" / "points3D.txt").read_text().count("\n") == 3  # header only
    kinds = {im["kind"] for im in meta["survey"]["images"]}
    assert kinds == {"orbit30", "orbit50", "nadir"}
    for cam in meta["cameras"]:
        cdir = sim_tiny / "cameras" / cam["name"]
        frames = sorted(p.name for p in (cdir / "frames").glob("*.png"))
        assert len(frames) == cam["n_frames"] == len(cam["frames"])
        assert sorted(p.stem for p in (cdir / "gt" / "depth").glob("*.npy")) == [Path(f).stem for f in frames]
        assert (cdir / "video.mp4").stat().st_size > 0
        shift = cam["unplanned_shift"]
        assert shift is not None and cam["frames"][shift["frame"]]["shifted"]
        assert not cam["frames"][shift["frame"] - 1]["shifted"]
        assert shift["deviation_from_circle_m"] > 0.3
        assert cam["slewing_circle"]["radius_m"] == cam["radius_m"]
    for st in meta["stages"]:
        assert (sim_tiny / st["cloud"]).exists()
        # The exact surface: every box of the stage, 12 triangles each, read back by open3d.
        import open3d as o3d

        from edgeagent.sim.scene import build_site

        mesh = o3d.io.read_triangle_mesh(str(sim_tiny / st["mesh"]))
        present = build_site(meta["seed"]).stage_boxes(st["index"])
        assert len(mesh.triangles) == 12 * len(present) and len(mesh.vertices) == 8 * len(present)
    assert not (sim_tiny / ".sim-incomplete").exists()


def test_ground_truth_is_a_colmap_text_model_in_the_site_frame(sim_tiny: Path):
    rec = pycolmap.Reconstruction(str(sim_tiny / "survey" / "gt"))
    meta = json.loads((sim_tiny / "sim.json").read_text())
    assert rec.num_images() == len(meta["survey"]["images"]) and rec.num_points3D() == 0
    cams, images = read_model(sim_tiny / "survey" / "gt")
    centres = {}
    for line in (sim_tiny / "survey" / "gt" / "centres.csv").read_text().splitlines()[1:]:
        name, *xyz = line.split(",")
        centres[name] = np.array(list(map(float, xyz)))
    for im in images:
        pim = next(i for i in rec.images.values() if i.name == im.name)
        # pycolmap reads the same cam_from_world we wrote; the centre matches centres.csv.
        np.testing.assert_allclose(pim.cam_from_world().matrix(), im.pose.matrix, atol=1e-9)
        np.testing.assert_allclose(centres[im.name], im.pose.centre, atol=1e-5)
    alts = {im["kind"]: im["centre"][2] for im in meta["survey"]["images"]}
    assert alts["orbit30"] == pytest.approx(30.0) and alts["orbit50"] == pytest.approx(50.0)
    cam = meta["cameras"][0]
    crec = pycolmap.Reconstruction(str(sim_tiny / "cameras" / cam["name"] / "gt"))
    assert crec.num_images() == cam["n_frames"]
    assert {i.name for i in crec.images.values()} == {Path(f["file"]).name for f in cam["frames"]}
    # Before the shift the camera centre is on the slewing circle at the paper's height.
    c = np.array(cam["frames"][0]["centre"])
    mx, my = cam["mast_xy"]
    assert np.hypot(c[0] - mx, c[1] - my) == pytest.approx(cam["radius_m"], abs=1e-6)
    assert c[2] == pytest.approx(cam["height_m"]) and cam["height_m"] in (30.2, 28.2, 14.3)


def test_cli_regenerates_the_same_site_for_the_same_seed(sim_tiny: Path, tmp_path: Path):
    out = tmp_path / "again"
    proc = subprocess.run(
        [sys.executable, "-m", "edgeagent", "sim", "generate", "--out", str(out), "--preset", "tiny", "--seed", "0",
         "--json", "--quiet"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["survey_images"] == len(list((out / "survey" / "images").glob("*.jpg")))
    assert _digest(out, _DETERMINISTIC) == _digest(sim_tiny, _DETERMINISTIC)


def test_another_seed_gives_another_site():
    a, b = build_site(0), build_site(1)
    assert [x.lo for x in a.boxes] != [x.lo for x in b.boxes]
    assert [x.lo for x in a.boxes] == [x.lo for x in build_site(0).boxes]


def test_refuses_to_overwrite_a_folder_that_is_not_a_site(tmp_path: Path):
    (tmp_path / "precious.txt").write_text("keep me")
    with pytest.raises(SimError, match="refusing to overwrite"):
        generate(tmp_path, "tiny", 0, progress=False)
    assert (tmp_path / "precious.txt").read_text() == "keep me"
    with pytest.raises(SimError, match="unknown preset"):
        generate(tmp_path / "x", "huge", 0, progress=False)


def test_progress_goes_to_stderr(capsys):
    from edgeagent.sim.generate import _Progress

    prog = _Progress(4, enabled=True)
    for k in range(4):
        prog.step(f"item {k}")
    cap = capsys.readouterr()
    assert cap.out == ""
    assert "4/4" in cap.err and "item 3" in cap.err and "#" * 20 in cap.err and "\r" not in cap.err
    quiet = _Progress(2, enabled=False)
    quiet.step("x")
    assert capsys.readouterr().err == ""


def test_small_removal_takes_things_away_at_stage_1_and_keeps_stage_0():
    from edgeagent.sim.presets import PRESETS
    from edgeagent.sim.scene import build_site

    plain, rm = build_site(0), build_site(0, removals=True)
    assert PRESETS["small-removal"]["removals"] and not PRESETS["small"].get("removals")
    assert [b.label for b in plain.boxes] == [b.label for b in rm.boxes]
    assert plain.stage_boxes(0) == rm.stage_boxes(0)  # the survey's stage is the same
    gone = {rm.boxes[i].label for i in set(rm.stage_boxes(0)) - set(rm.stage_boxes(1))}
    assert {"cabin_upper", "wall_2"} <= gone and sum(label.startswith("stack_11_") for label in gone) == 1 and len({g for g in gone if not g.startswith("column_formwork")}) == 3
    assert not {plain.boxes[i].label for i in set(plain.stage_boxes(0)) - set(plain.stage_boxes(1))} - {
        b.label for b in plain.boxes if b.label.startswith("column_formwork")}
