"""COLMAP text models (cameras.txt, images.txt, points3D.txt) for the simulator's ground truth.

Exactly COLMAP's text format: ``images.txt`` has two lines per image, ``IMAGE_ID QW QX QY QZ TX TY TZ
CAMERA_ID NAME`` (quaternion and translation of cam_from_world) and an empty 2D-points line. Cameras are
PINHOLE, or with radial distortion SIMPLE_RADIAL (square pixels, k1 only) or OPENCV (p1 = p2 = 0).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edgeagent.errors import SimError
from edgeagent.sim.render import Intrinsics, Pose

__all__ = [
    "rotation_to_qvec", "qvec_to_rotation", "write_model", "read_model", "GTImage", "colmap_camera",
    "intrinsics_from_colmap",
]


def rotation_to_qvec(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (w, x, y, z) with w >= 0."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(R, np.float64)).as_quat()
    q = np.array([w, x, y, z])
    return -q if q[0] < 0 else q


def qvec_to_rotation(q: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z) -> rotation matrix."""
    from scipy.spatial.transform import Rotation

    w, x, y, z = np.asarray(q, np.float64)
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def colmap_camera(k: Intrinsics) -> tuple[str, list[float]]:
    """COLMAP model name and parameters of ``k``: PINHOLE (fx, fy, cx, cy) without distortion,
    SIMPLE_RADIAL (f, cx, cy, k1) for square pixels and k2 = 0, else OPENCV (fx, fy, cx, cy, k1, k2, 0, 0)."""
    if not k.distorted:
        return "PINHOLE", [k.fx, k.fy, k.cx, k.cy]
    if k.fx == k.fy and k.k2 == 0.0:
        return "SIMPLE_RADIAL", [k.fx, k.cx, k.cy, k.k1]
    return "OPENCV", [k.fx, k.fy, k.cx, k.cy, k.k1, k.k2, 0.0, 0.0]


#: Models read back, with their parameter counts.
_MODELS = {"PINHOLE": 4, "SIMPLE_RADIAL": 4, "OPENCV": 8}


def intrinsics_from_colmap(model: str, width: int, height: int, params: list[float]) -> Intrinsics:
    """Inverse of :func:`colmap_camera`. Raises ValueError for another model, a wrong parameter count,
    tangential distortion (OPENCV p1, p2 != 0) or a distortion that folds inside the image."""
    if model not in _MODELS:
        raise ValueError(f"model {model} is not supported (expected {', '.join(_MODELS)})")
    p = [float(v) for v in params]
    if len(p) != _MODELS[model]:
        raise ValueError(f"model {model} takes {_MODELS[model]} parameters, got {len(p)}")
    if model == "PINHOLE":
        return Intrinsics(int(width), int(height), *p)
    if model == "SIMPLE_RADIAL":
        f, cx, cy, k1 = p
        return Intrinsics(int(width), int(height), f, f, cx, cy, k1)
    if p[6] != 0.0 or p[7] != 0.0:
        raise ValueError(f"model OPENCV with tangential distortion p1={p[6]:g}, p2={p[7]:g} is not supported")
    return Intrinsics(int(width), int(height), *p[:6])


@dataclass(frozen=True)
class GTImage:
    """One ground-truth image of a COLMAP text model."""

    image_id: int
    name: str
    camera_id: int
    pose: Pose


def write_model(
    folder: Path, cameras: dict[int, Intrinsics], images: list[GTImage], with_points: bool = True
) -> None:
    """Write ``cameras.txt``, ``images.txt`` (and an empty ``points3D.txt``) into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    lines = [
        "# Camera list with one line of data per camera:",
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
        f"# Number of cameras: {len(cameras)}",
    ]
    for cid, k in sorted(cameras.items()):
        model, params = colmap_camera(k)
        lines.append(f"{cid} {model} {k.width} {k.height} " + " ".join(f"{v:.10g}" for v in params))
    (folder / "cameras.txt").write_text("\n".join(lines) + "\n")
    lines = [
        "# Image list with two lines of data per image:",
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
        "#   POINTS2D[] as (X, Y, POINT3D_ID)",
        f"# Number of images: {len(images)}, mean observations per image: 0",
    ]
    for im in images:
        q = rotation_to_qvec(im.pose.R)
        t = im.pose.t
        vals = " ".join(f"{v:.17g}" for v in (*q, *t))
        lines.append(f"{im.image_id} {vals} {im.camera_id} {im.name}")
        lines.append("")
    (folder / "images.txt").write_text("\n".join(lines) + "\n")
    if with_points:
        (folder / "points3D.txt").write_text(
            "# 3D point list with one line of data per point:\n"
            "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n"
            "# Number of points: 0, mean track length: 0\n"
        )


def read_model(folder: Path) -> tuple[dict[int, Intrinsics], list[GTImage]]:
    """Read the simulator's ``cameras.txt`` / ``images.txt`` (PINHOLE, SIMPLE_RADIAL, OPENCV with
    p1 = p2 = 0); SimError names the file (and the camera id and model for an unsupported camera)."""
    cams: dict[int, Intrinsics] = {}
    path = folder / "cameras.txt"
    try:
        for line in path.read_text().splitlines():
            if not line.strip() or line.startswith("#"):
                continue
            f = line.split()
            try:
                cams[int(f[0])] = intrinsics_from_colmap(f[1], int(f[2]), int(f[3]), f[4:])
            except ValueError as e:
                raise SimError(f"{path}: camera {f[0]} ({f[1]}): {e}") from e
        images: list[GTImage] = []
        path = folder / "images.txt"
        lines = [ln for ln in path.read_text().splitlines() if not ln.startswith("#")]
        for k in range(0, len(lines) - 1, 2):
            f = lines[k].split()
            if not f:
                continue
            q = np.array(list(map(float, f[1:5])))
            t = np.array(list(map(float, f[5:8])))
            images.append(GTImage(int(f[0]), f[9], int(f[8]), Pose(qvec_to_rotation(q), t)))
    except (OSError, ValueError, IndexError) as e:
        raise SimError(f"{path}: cannot read COLMAP text model: {e}") from e
    return cams, images
