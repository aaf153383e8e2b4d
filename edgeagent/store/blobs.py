"""Cloud BLOB codec: N*3 float32 xyz (little-endian), then N*3 uint8 rgb, then optionally N uint8 weights.

The weights are the points' confidences for the site model (:attr:`RegistrationResult.cloud_weight`), in
[0, 1] quantised to 1/255. A cloud whose points all weigh 1 is stored without them (15 bytes a point, the
format before weights were kept), and such a BLOB, old or new, decodes to weights None (every point 1).

A cloud's sight points (:func:`edgeagent.cloudops.sight_points`) are a BLOB of their own: M*3 float32 xyz
(little-endian); none is NULL.
"""

from __future__ import annotations

import numpy as np

__all__ = ["encode_cloud", "decode_cloud", "encode_sight", "decode_sight"]


def encode_cloud(xyz: np.ndarray, rgb: np.ndarray, weight: np.ndarray | None = None) -> bytes:
    """Pack site-frame points (metres), their colours and (unless None or all 1) their weights into one BLOB."""
    xyz = np.ascontiguousarray(xyz, dtype="<f4").reshape(-1, 3)
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8).reshape(-1, 3)
    if len(xyz) != len(rgb):
        raise ValueError(f"cloud has {len(xyz)} points but {len(rgb)} colours")
    blob = xyz.tobytes() + rgb.tobytes()
    if weight is None:
        return blob
    w = np.asarray(weight, np.float64).reshape(-1)
    if len(w) != len(xyz):
        raise ValueError(f"cloud has {len(xyz)} points but {len(w)} weights")
    q = np.rint(np.clip(np.nan_to_num(w, nan=0.0), 0.0, 1.0) * 255.0).astype(np.uint8)
    return blob if bool(np.all(q == 255)) else blob + q.tobytes()


def decode_cloud(blob: bytes, point_count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Unpack a BLOB into ``(xyz float32 (N,3), rgb uint8 (N,3), weight float32 (N,) or None)``; raise
    ValueError if its size is neither 15 nor 16 bytes a point."""
    if len(blob) not in (point_count * 15, point_count * 16):
        raise ValueError(f"cloud blob has {len(blob)} bytes, expected {point_count * 15} (or {point_count * 16} with "
                         f"weights) for {point_count} points")
    xyz = np.frombuffer(blob, dtype="<f4", count=point_count * 3).reshape(-1, 3)
    rgb = np.frombuffer(blob, dtype=np.uint8, offset=point_count * 12, count=point_count * 3).reshape(-1, 3)
    weight = None
    if len(blob) == point_count * 16 and point_count:
        weight = np.frombuffer(blob, dtype=np.uint8, offset=point_count * 15).astype(np.float32) / np.float32(255.0)
    return xyz, rgb, weight


def encode_sight(xyz: np.ndarray | None) -> bytes | None:
    """Pack sight points (site frame, metres) into a BLOB; None for none."""
    if xyz is None:
        return None
    xyz = np.ascontiguousarray(xyz, dtype="<f4").reshape(-1, 3)
    return xyz.tobytes() if len(xyz) else None


def decode_sight(blob: bytes | None) -> np.ndarray | None:
    """Unpack a sight BLOB into float32 (M,3), None for NULL; raise ValueError unless it is 12 bytes a point."""
    if blob is None:
        return None
    if len(blob) % 12:
        raise ValueError(f"sight blob has {len(blob)} bytes, not a multiple of 12 (3 float32 a point)")
    return np.frombuffer(blob, dtype="<f4").reshape(-1, 3)
