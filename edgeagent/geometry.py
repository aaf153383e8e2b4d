"""Pure geometry: similarity and rigid fits, transforms, angles, pose deviations.

numpy in, numpy out, no I/O. A Sim3 is a 4x4 matrix ``[[s R, t], [0, 1]]`` mapping source points to
target points (``y = s R x + t``). Rotations are 3x3, right-handed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "umeyama",
    "kabsch",
    "sim3_matrix",
    "sim3_parts",
    "apply_transform",
    "invert_transform",
    "rotation_angle_deg",
    "rotation_from_axis_angle",
    "yaw_pitch_roll_deg",
    "crane_azimuth",
    "to_crane_reference",
    "PoseDeviation",
    "pose_deviation",
]

_Z = np.array([0.0, 0.0, 1.0])


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True) -> np.ndarray:
    """Least-squares similarity (or rigid) transform mapping ``src`` (N,3) onto ``dst`` (N,3).

    Umeyama (1991). Returns a 4x4 matrix. Raises ``ValueError`` for fewer than 3 points or a degenerate
    (collinear or coincident) source.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise ValueError(f"umeyama needs two (N, 3) arrays of the same shape, got {src.shape} and {dst.shape}")
    n = len(src)
    if n < 3:
        raise ValueError(f"umeyama needs at least 3 points, got {n}")
    mu_s = src.mean(axis=0)
    mu_d = dst.mean(axis=0)
    xs = src - mu_s
    xd = dst - mu_d
    var_s = (xs**2).sum() / n
    cov = xd.T @ xs / n
    u, d, vt = np.linalg.svd(cov)
    if var_s < 1e-18 or d[1] < 1e-12 * max(d[0], 1e-300):
        raise ValueError("umeyama: degenerate point set (coincident or collinear)")
    sign = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2] = -1.0
    r = u @ np.diag(sign) @ vt
    s = float((d * sign).sum() / var_s) if with_scale else 1.0
    t = mu_d - s * r @ mu_s
    return sim3_matrix(s, r, t)


def kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Least-squares rigid transform (4x4) mapping ``src`` onto ``dst``."""
    return umeyama(src, dst, with_scale=False)


def sim3_matrix(scale: float, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """Compose ``[[s R, t], [0, 1]]``."""
    m = np.eye(4)
    m[:3, :3] = scale * np.asarray(rotation, dtype=np.float64)
    m[:3, 3] = np.asarray(translation, dtype=np.float64)
    return m


def sim3_parts(m: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Split a 4x4 similarity into ``(scale, rotation 3x3, translation 3)``."""
    m = np.asarray(m, dtype=np.float64)
    a = m[:3, :3]
    s = float(np.cbrt(np.linalg.det(a)))
    return s, a / s, m[:3, 3].copy()


def apply_transform(m: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply a 4x4 (or 3x4) transform to points (N,3); returns float64 unless ``pts`` is float32."""
    m = np.asarray(m)
    pts = np.asarray(pts)
    dtype = np.float32 if pts.dtype == np.float32 else np.float64
    out = pts @ m[:3, :3].T.astype(dtype) + m[:3, 3].astype(dtype)
    return out.astype(dtype, copy=False)


def invert_transform(m: np.ndarray) -> np.ndarray:
    """Inverse of a 4x4 similarity."""
    s, r, t = sim3_parts(m)
    return sim3_matrix(1.0 / s, r.T, -(r.T @ t) / s)


def rotation_angle_deg(r_a: np.ndarray, r_b: np.ndarray | None = None) -> float:
    """Angle (degrees) of the rotation ``r_a`` or, with ``r_b``, of ``r_a^T r_b``."""
    r = np.asarray(r_a, dtype=np.float64)
    if r_b is not None:
        r = r.T @ np.asarray(r_b, dtype=np.float64)
    c = (np.trace(r) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def rotation_from_axis_angle(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rodrigues' formula: rotation by ``angle_rad`` about ``axis``."""
    k = np.asarray(axis, dtype=np.float64)
    k = k / np.linalg.norm(k)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * kx + (1 - np.cos(angle_rad)) * kx @ kx


def yaw_pitch_roll_deg(world_from_camera_rot: np.ndarray) -> tuple[float, float, float]:
    """Heading of an OpenCV camera (x right, y down, z forward) in a z-up site frame.

    Yaw: azimuth of the optical axis, degrees counter-clockwise from +x. Pitch: elevation of the optical
    axis, degrees (negative = looking down). Roll: rotation of the image about the optical axis, degrees.
    """
    r = np.asarray(world_from_camera_rot, dtype=np.float64)
    fwd = r[:, 2]
    right = r[:, 0]
    yaw = float(np.degrees(np.arctan2(fwd[1], fwd[0])))
    pitch = float(np.degrees(np.arcsin(np.clip(fwd[2], -1.0, 1.0))))
    # Level right vector: horizontal and perpendicular to the optical axis.
    level = np.cross(fwd, np.array([0.0, 0.0, 1.0]))
    norm = np.linalg.norm(level)
    if norm < 1e-9:
        return yaw, pitch, 0.0
    level /= norm
    roll = float(np.degrees(np.arctan2(np.dot(np.cross(level, right), fwd), np.dot(level, right))))
    return yaw, pitch, roll


def crane_azimuth(centre: np.ndarray, mast_xy: Sequence[float]) -> float:
    """Slew angle (radians, counter-clockwise from +x) of a camera centre around the mast axis."""
    d = np.asarray(centre, dtype=np.float64)[:2] - np.asarray(mast_xy, dtype=np.float64)
    return float(np.arctan2(d[1], d[0]))


def to_crane_reference(centre: np.ndarray, rotation: np.ndarray, mast_xy: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Undo the slew: rotate a crane camera's pose about the mast axis back to azimuth 0.

    Two poses that differ only by slewing the jib map to the same reference pose.
    """
    mast = np.array([mast_xy[0], mast_xy[1], 0.0])
    unslew = rotation_from_axis_angle(_Z, -crane_azimuth(centre, mast_xy))
    c = unslew @ (np.asarray(centre, dtype=np.float64) - mast) + mast
    return c, unslew @ np.asarray(rotation, dtype=np.float64)


@dataclass(frozen=True)
class PoseDeviation:
    """How far a pose is from the camera's baseline: ``distance_m`` (site frame) and ``angle_deg``
    (None when rotation does not count: ptz and crane). For cranes, ``distance_m`` is the distance from the
    slewing circle (``radial_m`` off the radius, ``height_m`` off the baseline height)."""

    distance_m: float
    angle_deg: float | None
    radial_m: float | None = None
    height_m: float | None = None


def pose_deviation(
    mount: str,
    centre: np.ndarray,
    rotation: np.ndarray,
    base_centre: np.ndarray,
    base_rotation: np.ndarray,
    mast_xy: Sequence[float] = (),
    jib_radius_m: float = 0.0,
) -> PoseDeviation:
    """Deviation of a camera pose from its baseline, by mount kind.

    - ``fixed``: centre distance and rotation angle between the two poses;
    - ``ptz``: centre distance only (pan/tilt is a view change, not drift);
    - ``crane``: only leaving the slewing circle counts (docs/alarms.md, "pose_drift by mount"): the distance from the circle of
      radius ``jib_radius_m`` around ``mast_xy`` at the baseline height. Orientation does not count:
      the slew turns the camera, and crane cameras usually pan and tilt on their own heads as well
      (the baseline for a crane is stored at azimuth 0, see :func:`to_crane_reference`).
    """
    c = np.asarray(centre, dtype=np.float64)
    if mount == "crane":
        radius = float(np.linalg.norm(c[:2] - np.asarray(mast_xy, dtype=np.float64)))
        radial = radius - float(jib_radius_m)
        height = float(c[2] - base_centre[2])
        return PoseDeviation(float(np.hypot(radial, height)), None, radial, height)
    distance = float(np.linalg.norm(c - np.asarray(base_centre, dtype=np.float64)))
    if mount == "ptz":
        return PoseDeviation(distance, None)
    return PoseDeviation(distance, rotation_angle_deg(base_rotation, rotation))
