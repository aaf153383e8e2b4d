"""COLMAP text models (cameras.txt, images.txt, points3D.txt) for the simulator's ground truth.

Exactly COLMAP's text format: ``images.txt`` has two lines per image, ``IMAGE_ID QW QX QY QZ TX TY TZ
CAMERA_ID NAME`` (quaternion and translation of cam_from_world) and an empty 2D-points line.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edgeagent.errors import SimError
from edgeagent.sim.render import Intrinsics, Pose

__all__ = ["rotation_to_qvec", "qvec_to_rotation", "write_model", "read_model", "GTImage"]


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
        lines.append(f"{cid} PINHOLE {k.width} {k.height} {k.fx:.10g} {k.fy:.10g} {k.cx:.10g} {k.cy:.10g}")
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
    """Read the simulator's ``cameras.txt`` / ``images.txt`` (PINHOLE only); SimError names the file."""
    cams: dict[int, Intrinsics] = {}
    path = folder / "cameras.txt"
    try:
        for line in path.read_text().splitlines():
            if not line.strip() or line.startswith("#"):
                continue
            f = line.split()
            if f[1] != "PINHOLE":
                raise SimError(f"{path}: camera {f[0]} has model {f[1]}, expected PINHOLE")
            cams[int(f[0])] = Intrinsics(int(f[2]), int(f[3]), *map(float, f[4:8]))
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
