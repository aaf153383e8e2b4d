"""Known cameras: --intrinsics FILE (COLMAP camera line or OpenCV YAML) kept fixed through SfM."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from edgeagent.errors import BadInputError
from edgeagent.survey.bundle import ReferenceBundle
from edgeagent.survey.intrinsics import read_intrinsics


def test_colmap_camera_line_with_or_without_id(tmp_path):
    p = tmp_path / "cam.txt"
    p.write_text("# Camera list\n1 PINHOLE 3072 2048 2759.48 2764.16 1520.69 1006.81\n")
    k = read_intrinsics(p)
    assert (k.model, k.width, k.height, k.params) == ("PINHOLE", 3072, 2048, (2759.48, 2764.16, 1520.69, 1006.81))
    p.write_text("opencv 800 600 500 501 400 300 -0.1 0.01 0 0\n")
    assert read_intrinsics(p).model == "OPENCV" and len(read_intrinsics(p).params) == 8
    p.write_text("PINHOLE 800 600 500 400 300\n")
    with pytest.raises(BadInputError, match=r"cam\.txt: PINHOLE takes 4 params, got 3"):
        read_intrinsics(p)
    p.write_text("FISHEYE_X 800 600 1 2 3\n")
    with pytest.raises(BadInputError, match="camera model 'FISHEYE_X'"):
        read_intrinsics(p)


def test_opencv_yaml_shifts_the_principal_point_to_colmap(tmp_path):
    import cv2

    p = tmp_path / "calib.yaml"
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 1920)
    fs.write("image_height", 1080)
    fs.write("camera_matrix", np.array([[1400.0, 0, 959.5], [0, 1401.0, 539.5], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.array([[-0.12, 0.05, 0.001, -0.002, 0.0]]))
    fs.release()
    k = read_intrinsics(p)
    assert k.model == "OPENCV" and (k.width, k.height) == (1920, 1080)
    assert k.params == pytest.approx((1400.0, 1401.0, 960.0, 540.0, -0.12, 0.05, 0.001, -0.002))


def test_known_intrinsics_build_keeps_the_given_k(sim_tiny, tmp_path):
    from edgeagent.survey.build import BuildOptions, Progress, build_survey

    site = Path(sim_tiny)
    s = json.loads((site / "sim.json").read_text())["survey"]
    fx, fy, cx, cy = s["params"]
    # 1 % off the truth, so that "kept" cannot be confused with "refined back to the truth".
    given = (fx * 1.01, fy * 1.01, cx, cy)
    (tmp_path / "K.txt").write_text(f"PINHOLE {s['width']} {s['height']} {' '.join(f'{v:.6f}' for v in given)}\n")
    opts = BuildOptions(georef=str(site / "survey" / "gt" / "centres.csv"), intrinsics=str(tmp_path / "K.txt"),
                        max_features=2048, sift_first_octave=0, describe=None)
    report = build_survey(site / "survey" / "images", tmp_path / "ref", opts, progress=Progress(quiet=True))
    assert report["registered_fraction"] >= 0.9
    b = ReferenceBundle.load(tmp_path / "ref")
    rec = b.reconstruction
    assert rec.num_cameras() == 1
    cam = next(iter(rec.cameras.values()))
    assert cam.model.name == "PINHOLE"
    assert np.allclose(cam.params, given, atol=1e-6), (cam.params, given)
    with pytest.raises(BadInputError, match=r"K2\.txt: intrinsics for 640x480 images, but the survey has 800x600"):
        (tmp_path / "K2.txt").write_text("PINHOLE 640 480 500 500 320 240\n")
        build_survey(site / "survey" / "images", tmp_path / "ref2",
                     BuildOptions(intrinsics=str(tmp_path / "K2.txt"), describe=None, max_features=512, sift_first_octave=0,
                                  work=str(tmp_path / "w2")), progress=Progress(quiet=True))


def test_a_mixed_fleet_gets_one_camera_per_drone(tmp_path):
    """Photos of two drones interleaved by name: two cameras, one per (size, EXIF focal, make, model)."""
    import cv2

    from edgeagent.survey.build import _camera_mode
    from edgeagent.survey.exif import ExifInfo, exif_app1, insert_exif

    names = []
    for k in range(6):
        a = k % 2 == 0
        w, h = (64, 48) if a else (80, 48)
        info = ExifInfo(focal_mm=4.5 if a else 8.8, make="DJI", model="FC3170" if a else "FC6310")
        ok, buf = cv2.imencode(".jpg", np.full((h, w, 3), 128, np.uint8))
        (tmp_path / f"img_{k}.jpg").write_bytes(insert_exif(buf.tobytes(), exif_app1(info, w, h)))
        names.append(f"img_{k}.jpg")
    mode, no_focal, groups, long_side = _camera_mode(tmp_path, names)
    assert sorted(groups) == [["img_0.jpg", "img_2.jpg", "img_4.jpg"], ["img_1.jpg", "img_3.jpg", "img_5.jpg"]]
    assert no_focal == [] and mode.name == "AUTO" and long_side == 80
