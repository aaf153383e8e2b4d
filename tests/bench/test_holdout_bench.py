"""bench holdout: photos held out of a real pycolmap survey, registered as one self-calibrating camera.

The real-photo run (fountain-P11) is in docs/registration.md; here the tiny site plays the calibrated
scene: its survey photos and its crane camera's frames written as Strecha ``.camera`` files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from edgeagent.bench.holdout import read_camera, run_bench, split, write_camera
from edgeagent.errors import BadInputError


def _rot(yaw: float, pitch: float) -> np.ndarray:
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    return np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]]) @ np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])


def test_camera_file_round_trip_projects_as_strecha(tmp_path):
    K = np.array([[2759.48, 0, 1520.69], [0, 2764.16, 1006.81], [0, 0, 1]])
    R, C = _rot(0.4, 1.9), np.array([-7.3, -7.6, 0.2])  # R: camera to world
    cfw = np.eye(4)
    cfw[:3, :3], cfw[:3, 3] = R.T, -R.T @ C
    cam = read_camera(write_camera(tmp_path / "a.jpg.camera", K, cfw, (3072, 2048)))
    assert cam["size"] == (3072, 2048)
    np.testing.assert_allclose(cam["C"], C, atol=1e-8)
    X = C + R @ np.array([0.3, -0.2, 6.0])  # 6 m in front of the camera
    x_strecha = K @ R.T @ (X - C)
    x_ours = K @ (cam["cam_from_world"][:3, :3] @ X + cam["cam_from_world"][:3, 3])
    np.testing.assert_allclose(x_ours / x_ours[2], x_strecha / x_strecha[2], atol=1e-6)


def test_camera_file_errors_name_the_file_and_the_line(tmp_path):
    bad = tmp_path / "b.jpg.camera"
    bad.write_text("1 0 0\n0 1 0\n0 0 1\n0 0 0\n")
    with pytest.raises(BadInputError, match=r"b\.jpg\.camera: expected 3 lines of K.*got 4 lines"):
        read_camera(bad)
    K, R = "1 0 5\n0 1 5\n0 0 1\n", "1 0 0\n0 1 0\n0 0 1\n"
    bad.write_text(K + "0.1 0 0\n" + R + "0 0 0\n10 10\n")
    with pytest.raises(BadInputError, match=r"line 4 \(distortion\)"):
        read_camera(bad)
    bad.write_text(K + "0 0 0\n" + R.replace("1 0 0", "2 0 0") + "0 0 0\n10 10\n")
    with pytest.raises(BadInputError, match="not a rotation matrix"):
        read_camera(bad)
    bad.write_text(K + "0 0 0\n" + R + "0 0 zero\n10 10\n")
    with pytest.raises(BadInputError, match="b.jpg.camera: not a .camera file"):
        read_camera(bad)


def test_split_holds_out_every_nth_of_the_sorted_names():
    held, kept = split([f"{i:04d}.jpg" for i in (10, 3, 0, 5, 4, 8, 1, 2, 9, 6, 7)], 4)
    assert held == ["0000.jpg", "0004.jpg", "0008.jpg"]
    assert len(kept) == 8 and not set(held) & set(kept)


def _strecha_set(sim: Path, out: Path) -> list[str]:
    """The tiny site as a calibrated photo set: its survey photos and its crane frames (prefixed with the
    camera's name), each with its GT ``.camera``; returns the crane frames' names."""
    from edgeagent.sim.colmap_text import read_model

    out.mkdir()
    frames = []
    for gt, images, prefix in [(sim / "survey" / "gt", sim / "survey" / "images", "")] + [
            (sim / "cameras" / c / "gt", sim / "cameras" / c / "frames", f"{c}_") for c in ("jib",)]:
        cams, ims = read_model(gt)
        for im in ims:
            intr = cams[im.camera_id]
            name = prefix + im.name
            (out / name).symlink_to(images / im.name)
            write_camera(out / f"{name}.camera", intr.K, im.pose.matrix, (intr.width, intr.height))
            if prefix:
                frames.append(name)
    return frames


def test_held_out_frames_self_calibrate_as_one_camera(sim_tiny, reference_tiny, tmp_path):
    photos = tmp_path / "photos"
    held = _strecha_set(Path(sim_tiny), photos)
    doc = run_bench(photos, photos, reference_tiny, held_out=held, progress=False)
    first, last = doc["passes"][0], doc["passes"][-1]
    assert first["on_fit"] is None and last["on_fit"] == 2, [p["on_fit"] for p in doc["passes"]]
    assert last["ok"] == len(held) == 6
    cal = doc["calibration"]
    assert cal["state"] == "calibrated"
    assert abs(cal["focal_err_rel"]) < 0.01, cal  # the tiny camera's 711.6 px
    # one crane camera's frames, a few degrees apart, cannot pin the principal point down: it stays at the
    # centre, which is where the simulator's is
    assert cal["principal_point"] == "centre" and cal["cy_sd_px"] > 1.0, cal
    assert cal["principal_point_err_px"] < 0.01, cal
    assert doc["centre_err_median_m"] < 0.10 and doc["rot_err_median_deg"] < 0.5, last
    assert doc["survey_alignment"]["residual_median_m"] < 0.05
    floor = doc["true_k"]  # the same frames on the true K, flagged as ground truth
    assert floor["uses_ground_truth"] is True and doc["uses_ground_truth"] is False and doc["path"] == "pnp"
    assert floor["ok"] == 6 and floor["centre_err_median_m"] < 0.10


def test_a_survey_holding_a_held_out_photo_is_refused(sim_tiny, reference_tiny, tmp_path):
    photos = tmp_path / "photos"
    _strecha_set(Path(sim_tiny), photos)
    survey_photo = sorted(p.name for p in photos.iterdir() if p.suffix in (".jpg", ".png") and not p.name.startswith("jib"))[0]
    with pytest.raises(BadInputError, match=f"holds the held-out photo\\(s\\) {survey_photo}"):
        run_bench(photos, photos, reference_tiny, held_out=[survey_photo, "jib_000000.png"], progress=False)
    with pytest.raises(BadInputError, match="nothing.png not among the photos"):
        run_bench(photos, photos, reference_tiny, held_out=["nothing.png", "jib_000000.png"], progress=False)
