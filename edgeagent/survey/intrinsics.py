"""Known camera intrinsics for ``survey build --intrinsics FILE``: a COLMAP camera line or an OpenCV
calibration YAML, read into COLMAP's model and parameters (COLMAP's pixel convention: (0.5, 0.5) is the
centre of the top-left pixel). Errors name the file and the field.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edgeagent.errors import BadInputError

__all__ = ["KnownCamera", "CAMERA_MODELS", "read_intrinsics"]

#: COLMAP camera models a survey build may use, with their parameter counts.
CAMERA_MODELS = {
    "SIMPLE_PINHOLE": 3, "PINHOLE": 4, "SIMPLE_RADIAL": 4, "RADIAL": 5, "OPENCV": 8, "FULL_OPENCV": 12,
    "SIMPLE_RADIAL_FISHEYE": 4, "RADIAL_FISHEYE": 5, "OPENCV_FISHEYE": 8,
}  # fmt: skip


@dataclass(frozen=True)
class KnownCamera:
    """A calibrated camera: COLMAP ``model``, image ``width`` x ``height`` pixels and its ``params``
    (focal lengths and principal point in pixels, COLMAP convention; distortion coefficients)."""

    model: str
    width: int
    height: int
    params: tuple[float, ...]

    @property
    def params_text(self) -> str:
        return ",".join(f"{p:.10g}" for p in self.params)


def _colmap_line(path: Path, text: str) -> KnownCamera:
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.strip().startswith("#")]
    if not lines:
        raise BadInputError(f"{path}: no camera line (expected 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS...')")
    cells = lines[0].split()
    if cells[0].isdigit():
        cells = cells[1:]  # cameras.txt: a leading camera id
    if len(cells) < 4:
        raise BadInputError(f"{path}: expected 'MODEL WIDTH HEIGHT PARAMS...', got {lines[0]!r}")
    model = cells[0].upper()
    if model not in CAMERA_MODELS:
        raise BadInputError(f"{path}: camera model {cells[0]!r}: expected one of {', '.join(CAMERA_MODELS)}")
    try:
        w, h = int(cells[1]), int(cells[2])
        params = tuple(float(c) for c in cells[3:])
    except ValueError:
        raise BadInputError(f"{path}: width, height and params must be numbers, got {lines[0]!r}") from None
    if len(params) != CAMERA_MODELS[model]:
        raise BadInputError(f"{path}: {model} takes {CAMERA_MODELS[model]} params, got {len(params)}")
    return KnownCamera(model, w, h, params)


def _opencv_yaml(path: Path) -> KnownCamera:
    import cv2

    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    if not fs.isOpened():
        raise BadInputError(f"{path}: not an OpenCV calibration file")
    try:
        k = fs.getNode("camera_matrix").mat()
        d = fs.getNode("distortion_coefficients").mat()
        w, h = fs.getNode("image_width").real(), fs.getNode("image_height").real()
    finally:
        fs.release()
    if k is None or k.shape != (3, 3):
        raise BadInputError(f"{path}: camera_matrix: expected a 3x3 matrix")
    if not w or not h:
        raise BadInputError(f"{path}: image_width / image_height missing")
    d = np.zeros(5) if d is None else np.asarray(d, dtype=np.float64).ravel()
    d = np.concatenate([d, np.zeros(max(0, 8 - len(d)))])
    # OpenCV puts (0,0) at the centre of the top-left pixel, COLMAP at its corner.
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2] + 0.5, k[1, 2] + 0.5
    if np.any(d[4:8] != 0):
        params = (fx, fy, cx, cy, d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7])
        model = "FULL_OPENCV"
    elif np.any(d[:4] != 0):
        params, model = (fx, fy, cx, cy, d[0], d[1], d[2], d[3]), "OPENCV"
    else:
        params, model = (fx, fy, cx, cy), "PINHOLE"
    return KnownCamera(model, int(w), int(h), tuple(float(p) for p in params))


def read_intrinsics(path: str | os.PathLike) -> KnownCamera:
    """A COLMAP camera line (``[ID] MODEL WIDTH HEIGHT PARAMS...``, as in ``cameras.txt``) or an OpenCV
    calibration YAML/XML (``camera_matrix``, ``distortion_coefficients``, ``image_width``,
    ``image_height``; OpenCV's k1 k2 p1 p2 [k3 k4 k5 k6] -> COLMAP OPENCV / FULL_OPENCV, principal point
    shifted by half a pixel to COLMAP's convention)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise BadInputError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    if path.suffix.lower() in (".yaml", ".yml", ".xml") or text.lstrip().startswith(("%YAML", "<?xml")):
        return _opencv_yaml(path)
    return _colmap_line(path, text)
