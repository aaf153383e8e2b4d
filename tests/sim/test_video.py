"""Each camera's video decodes with OpenCV to the listed frames, in H.264 yuv420p."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import cv2
import numpy as np


def test_videos_decode_to_the_listed_frames(sim_tiny: Path):
    meta = json.loads((sim_tiny / "sim.json").read_text())
    for cam in meta["cameras"]:
        cap = cv2.VideoCapture(str(sim_tiny / cam["video"]))
        assert cap.isOpened()
        decoded = []
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            decoded.append(frame)
        cap.release()
        assert len(decoded) == cam["n_frames"]
        assert decoded[0].shape == (cam["height"], cam["width"], 3)
        # Video frame k is PNG frame k (up to compression).
        for k in (0, len(decoded) - 1):
            png = cv2.imread(str(sim_tiny / "cameras" / cam["name"] / cam["frames"][k]["file"]))
            assert np.abs(png.astype(int) - decoded[k].astype(int)).mean() < 6
        probe = subprocess.run(
            ["ffprobe", "-v", "error", "-select_streams", "v:0", "-show_entries", "stream=codec_name,pix_fmt",
             "-of", "csv=p=0", str(sim_tiny / cam["video"])],
            capture_output=True, text=True, check=True,
        )  # fmt: skip
        assert probe.stdout.strip() == "h264,yuv420p"


def test_still_frames_are_not_bit_identical(sim_tiny: Path):
    # Sensor noise differs per frame, so a still camera never looks like a frozen stream.
    meta = json.loads((sim_tiny / "sim.json").read_text())
    cam = meta["cameras"][0]
    a, b = (cv2.imread(str(sim_tiny / "cameras" / cam["name"] / cam["frames"][k]["file"])) for k in (0, 1))
    assert cam["frames"][1]["kind"] == "still"
    assert not np.array_equal(a, b) and np.abs(a.astype(int) - b.astype(int)).mean() < 4
