"""The global-descriptor protocol and the checks every descriptor passes through.

A global descriptor maps an RGB image (H, W, 3) uint8 to one unit-norm float32 vector; the cosine
similarity of two vectors (their dot product) ranks survey images for a camera frame. Methods that learn
from the survey itself (VLAD's codebook) are trained on the survey's network images at survey time and
keep their state in ``REF/retrieval/``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from edgeagent.errors import RetrievalError

__all__ = ["GlobalDescriptor", "check_descriptor", "check_descriptor_matrix", "load_image_rgb", "resize_long_side"]


@runtime_checkable
class GlobalDescriptor(Protocol):
    """What every descriptor method provides (``vlad``, ONNX descriptor models, ``pointmap-encoder``)."""

    #: Method name as written to reference.json["descriptor"]["method"].
    method: str

    @property
    def dim(self) -> int:
        """Length D of the descriptor vector (known once trained or loaded)."""
        ...

    def train(self, images: Sequence[np.ndarray]) -> None:
        """Learn from the survey's RGB images (no-op for methods with fixed weights)."""
        ...

    def describe(self, image_rgb: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 RGB image -> (D,) float32 unit vector; RetrievalError on NaN/zero output."""
        ...

    def save(self, state_dir: Path) -> dict:
        """Write the learned state under ``state_dir``; return the manifest fields describing it."""
        ...


def check_descriptor(vec: np.ndarray, what: str) -> np.ndarray:
    """Validate and L2-normalise one descriptor; ``what`` names the image in the error.

    Rejects NaN/inf values and all-zero vectors (an image with no features has no descriptor).
    """
    v = np.asarray(vec, dtype=np.float32).reshape(-1)
    if v.size == 0:
        raise RetrievalError(f"{what}: empty descriptor")
    if not np.all(np.isfinite(v)):
        raise RetrievalError(f"{what}: descriptor holds NaN or inf values ({int(np.sum(~np.isfinite(v)))} of {v.size})")
    n = float(np.linalg.norm(v))
    if n < 1e-12:
        raise RetrievalError(f"{what}: descriptor is all zeros (no usable features in the image?)")
    return (v / n).astype(np.float32)


def check_descriptor_matrix(mat: np.ndarray, what: str) -> np.ndarray:
    """Validate an (n, D) matrix of unit rows (e.g. REF/descriptors.npy); ``what`` names the file."""
    m = np.asarray(mat)
    if m.ndim != 2 or m.shape[0] == 0 or m.shape[1] == 0:
        raise RetrievalError(f"{what}: expected an (n_images, D) descriptor matrix, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        bad = np.where(~np.all(np.isfinite(m), axis=1))[0]
        raise RetrievalError(f"{what}: rows {bad[:5].tolist()} hold NaN or inf values")
    norms = np.linalg.norm(m.astype(np.float64), axis=1)
    if np.any(np.abs(norms - 1.0) > 1e-3):
        bad = np.where(np.abs(norms - 1.0) > 1e-3)[0]
        raise RetrievalError(f"{what}: rows {bad[:5].tolist()} are not unit vectors (norms {norms[bad[:3]].round(4).tolist()})")
    return m.astype(np.float32, copy=False)


def load_image_rgb(path: Path) -> np.ndarray:
    """Read an image file as (H, W, 3) uint8 RGB; RetrievalError naming the path if unreadable."""
    import cv2

    p = Path(path)
    if not p.is_file():
        raise RetrievalError(f"{p}: image file not found")
    data = np.fromfile(str(p), dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if img is None:
        raise RetrievalError(f"{p}: not a readable image (OpenCV could not decode it)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def resize_long_side(image: np.ndarray, long_side: int) -> tuple[np.ndarray, float]:
    """Downscale so the long side is at most ``long_side`` px; returns (image, scale new/old px)."""
    import cv2

    h, w = image.shape[:2]
    s = long_side / max(h, w)
    if s >= 1.0:
        return image, 1.0
    out = cv2.resize(image, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)
    return out, s


def check_image(image: np.ndarray, what: str) -> np.ndarray:
    """Validate an RGB uint8 image array (H, W, 3); ``what`` names it in the error."""
    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] != 3 or a.shape[0] < 16 or a.shape[1] < 16:
        raise RetrievalError(f"{what}: expected an (H, W, 3) RGB image of at least 16x16 px, got shape {a.shape}")
    if a.dtype != np.uint8:
        raise RetrievalError(f"{what}: expected uint8 pixels, got {a.dtype}")
    return a
