"""What SIFT's contrast threshold sees in a grey image, and the equalisation of an image too flat for it.

imports: numpy, OpenCV; used by: registration (the frame-quality gate, pnp's SIFT), retrieval (VLAD's SIFT).

- SIFT's contrast threshold: a difference-of-Gaussians extremum is kept when ``|D| >= 0.04 / 3`` of full
  scale (OpenCV's ``contrastThreshold`` 0.04 over ``nOctaveLayers`` 3; Lowe, IJCV 2004). :data:`SIFT_CONTRAST`;
  :func:`strong_pixels` counts the pixels whose DoG (Gaussians of :data:`SIGMA` and ``SIGMA * 2^(1/3)``) passes it.
- Below :data:`LOW_CONTRAST_FRACTION` (1 %) of its pixels above it, SIFT cannot fill its 5000-keypoint
  budget on a 960 x 540 frame (0.96 %).
- :func:`equalise` (``registration.contrast``): ``clahe`` equalises every image with CLAHE (Zuiderveld,
  "Contrast Limited Adaptive Histogram Equalization", Graphics Gems IV, 1994; OpenCV's defaults, clip 2.0
  over 8 x 8 tiles, so no tile's contrast is stretched more than about 2x); ``auto`` only an image under
  :data:`LOW_CONTRAST_FRACTION`; ``none`` none. Fog scales every difference by its transmission
  (``I = J t + A (1 - t)``) while the noise stays: such a frame loses its keypoints to an absolute threshold,
  not its information.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["CLAHE_CLIP", "CLAHE_TILES", "CONTRAST_MODES", "LOW_CONTRAST_FRACTION", "SIFT_CONTRAST", "SIGMA",
           "equalise", "strong_pixels", "unit"]

SIFT_CONTRAST = 0.04 / 3.0
SIGMA = 1.6
SIGMA2 = SIGMA * 2.0 ** (1.0 / 3.0)
LOW_CONTRAST_FRACTION = 0.01
CLAHE_CLIP = 2.0
CLAHE_TILES = 8
CONTRAST_MODES = ("none", "clahe", "auto")


def unit(grey_u8: np.ndarray) -> np.ndarray:
    """uint8 grey -> float32 in [0, 1]."""
    return grey_u8.astype(np.float32) / np.float32(255.0)


def strong_pixels(grey: np.ndarray) -> int:
    """Pixels of ``grey`` (float, full scale 1) whose DoG passes SIFT's contrast threshold."""
    dog = cv2.GaussianBlur(grey, (0, 0), SIGMA) - cv2.GaussianBlur(grey, (0, 0), SIGMA2)
    return int(np.count_nonzero(np.abs(dog) >= SIFT_CONTRAST))


def equalise(grey: np.ndarray, contrast: str = "auto", strong: int | None = None) -> tuple[np.ndarray, bool]:
    """``grey`` (uint8) as SIFT should see it under ``contrast`` (``none``, ``clahe``, ``auto``: module
    docstring) and whether it was equalised. ``strong``: :func:`strong_pixels` of ``grey``, when the caller
    has it already (``auto`` counts them otherwise)."""
    if contrast not in CONTRAST_MODES:
        raise ValueError(f"registration.contrast {contrast!r}: not one of {', '.join(CONTRAST_MODES)}")
    if contrast == "auto" and strong is None:
        strong = strong_pixels(unit(grey))
    flat = contrast == "auto" and strong < LOW_CONTRAST_FRACTION * grey.size
    if contrast == "clahe" or flat:
        return cv2.createCLAHE(clipLimit=CLAHE_CLIP, tileGridSize=(CLAHE_TILES, CLAHE_TILES)).apply(grey), True
    return grey, False
