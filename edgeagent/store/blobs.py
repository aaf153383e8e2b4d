"""Cloud BLOB codec: N*3 float32 xyz (little-endian) then N*3 uint8 rgb."""

from __future__ import annotations

import numpy as np

__all__ = ["encode_cloud", "decode_cloud"]


def encode_cloud(xyz: np.ndarray, rgb: np.ndarray) -> bytes:
    """Pack site-frame points (metres) and their colours into one BLOB."""
    xyz = np.ascontiguousarray(xyz, dtype="<f4").reshape(-1, 3)
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8).reshape(-1, 3)
    if len(xyz) != len(rgb):
        raise ValueError(f"cloud has {len(xyz)} points but {len(rgb)} colours")
    return xyz.tobytes() + rgb.tobytes()


def decode_cloud(blob: bytes, point_count: int) -> tuple[np.ndarray, np.ndarray]:
    """Unpack a BLOB into ``(xyz float32 (N,3), rgb uint8 (N,3))``; raise ValueError if its size is wrong."""
    if len(blob) != point_count * 15:
        raise ValueError(f"cloud blob has {len(blob)} bytes, expected {point_count * 15} for {point_count} points")
    xyz = np.frombuffer(blob, dtype="<f4", count=point_count * 3).reshape(-1, 3)
    rgb = np.frombuffer(blob, dtype=np.uint8, offset=point_count * 12).reshape(-1, 3)
    return xyz, rgb
