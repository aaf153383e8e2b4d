"""The simulator's COLMAP text models: camera models written and read back, errors that name the file."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pycolmap
import pytest

from edgeagent.errors import SimError
from edgeagent.sim.colmap_text import GTImage, colmap_camera, read_model, write_model
from edgeagent.sim.render import Intrinsics, Pose, look_at

CAMERAS = {
    1: Intrinsics(960, 540, 711.6, 711.6, 480.0, 270.0),
    2: Intrinsics(960, 540, 711.6, 711.6, 480.0, 270.0, k1=-0.15),
    3: Intrinsics(1920, 1080, 1400.25, 1401.5, 960.0, 540.0, k1=-0.1, k2=0.01),
    4: Intrinsics(800, 600, 500.0, 500.0, 400.0, 300.0, k2=0.02),
}


def test_colmap_camera_picks_the_model():
    assert colmap_camera(CAMERAS[1]) == ("PINHOLE", [711.6, 711.6, 480.0, 270.0])
    assert colmap_camera(CAMERAS[2]) == ("SIMPLE_RADIAL", [711.6, 480.0, 270.0, -0.15])
    assert colmap_camera(CAMERAS[3]) == ("OPENCV", [1400.25, 1401.5, 960.0, 540.0, -0.1, 0.01, 0.0, 0.0])
    assert colmap_camera(CAMERAS[4])[0] == "OPENCV"  # k2 without k1


def test_round_trip_through_our_reader_and_pycolmap(tmp_path: Path):
    centre = np.array([10.0, -5.0, 30.0])
    images = [GTImage(k, f"{k:06d}.png", k, Pose.from_centre(look_at(centre, [0, 0, 0]), centre)) for k in CAMERAS]
    write_model(tmp_path, CAMERAS, images)
    cams, back = read_model(tmp_path)
    assert cams == CAMERAS
    assert [im.camera_id for im in back] == list(CAMERAS)
    rec = pycolmap.Reconstruction(str(tmp_path))
    for cid, k in CAMERAS.items():
        model, params = colmap_camera(k)
        assert rec.cameras[cid].model.name == model
        np.testing.assert_allclose(rec.cameras[cid].params, params, rtol=1e-9)
        # pycolmap's projection agrees with ours (COLMAP pixels: (0.5, 0.5) = top-left pixel centre).
        xc = k.backproject(np.array([5.0, 480.0, k.width - 3.0]), np.array([7.0, 270.0, k.height - 2.0]), 20.0)
        np.testing.assert_allclose(rec.cameras[cid].img_from_cam(xc), k.project(xc), atol=1e-6)


@pytest.mark.parametrize(
    "line, what",
    [
        ("7 RADIAL 960 540 700 480 270 -0.1 0.01", r"camera 7 \(RADIAL\): model RADIAL is not supported"),
        ("7 OPENCV 960 540 700 700 480 270 -0.1 0 0.001 0", r"camera 7 \(OPENCV\): .*tangential"),
        ("7 SIMPLE_RADIAL 960 540 700 480 270", r"camera 7 \(SIMPLE_RADIAL\): .*4 parameters, got 3"),
        ("7 SIMPLE_RADIAL 960 540 700 480 270 -0.5", r"camera 7 \(SIMPLE_RADIAL\): .*folds back"),
    ],
)
def test_unsupported_camera_names_the_file_camera_and_model(tmp_path: Path, line: str, what: str):
    (tmp_path / "cameras.txt").write_text("# header\n" + line + "\n")
    (tmp_path / "images.txt").write_text("")
    with pytest.raises(SimError, match=re.escape(f"{tmp_path / 'cameras.txt'}: ") + what):
        read_model(tmp_path)
