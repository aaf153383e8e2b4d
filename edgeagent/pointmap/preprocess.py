"""Upstream DUSt3R image preprocessing, with the pixel mapping back to the original image.

Follows ``load_images`` in upstream ``dust3r/utils/image.py``: the 512 models resize the long side to 512
and centre-crop each side to a multiple of 16 (a square image is cropped to 4:3); the 224 models resize the
short side to 224 and take the centre square. Pixels are normalised to [-1, 1] as ``(x/255 - 0.5)/0.5``
and laid out NCHW, batch 1.

Two deliberate differences, both documented in docs/pointmap.md:

- Upstream resizes with PIL (LANCZOS when shrinking, BICUBIC when enlarging); we use OpenCV's INTER_AREA
  (an antialiased box filter, the closest OpenCV has to PIL's antialiased LANCZOS) and INTER_CUBIC.
  Values differ by a few grey levels at edges; geometry is identical.
- A ``pointmap/1`` file has static H, W. When upstream's size for an image differs from the model's
  (another aspect ratio), the image is scaled just enough to cover H x W and centre-cropped to it, so
  both views always have the model's H, W. For an image whose aspect ratio gives upstream's size this is
  exactly upstream's resize and crop.
"""

from __future__ import annotations

import cv2
import numpy as np

from edgeagent.errors import BadInputError
from edgeagent.pointmap.base import ImageMapping

__all__ = ["upstream_shape", "resize_and_crop", "normalize", "preprocess_image", "preprocess_pair",
           "preprocess_pair_images"]


def _check_rgb(rgb: np.ndarray, what: str) -> None:
    if not isinstance(rgb, np.ndarray) or rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        desc = f"{rgb.dtype} {rgb.shape}" if isinstance(rgb, np.ndarray) else type(rgb).__name__
        raise BadInputError(f"{what}: expected an (h, w, 3) uint8 RGB image, got {desc}")
    if rgb.shape[0] < 16 or rgb.shape[1] < 16:
        raise BadInputError(f"{what}: image {rgb.shape[1]}x{rgb.shape[0]} px is too small (16 px minimum)")


def _upstream_resize(w: int, h: int, size: int) -> tuple[float, int, int]:
    """Upstream's resize: (scale, resized w, resized h) for an original w x h image."""
    if size == 224:
        # Short side to 224: upstream resizes the long side to round(224 * long/short).
        long_edge = round(size * max(w / h, h / w))
    else:
        long_edge = size
    scale = long_edge / max(w, h)
    return scale, int(round(w * scale)), int(round(h * scale))


def upstream_shape(w: int, h: int, size: int = 512) -> tuple[int, int]:
    """Network input ``(H, W)`` in pixels that upstream DUSt3R gives a ``w x h`` image at model ``size``."""
    _, rw, rh = _upstream_resize(w, h, size)
    cx, cy = rw // 2, rh // 2
    if size == 224:
        half = min(cx, cy)
        return 2 * half, 2 * half
    halfw, halfh = ((2 * cx) // 16) * 8, ((2 * cy) // 16) * 8
    if rw == rh:
        # Upstream (square_ok=False) crops square images to 4:3.
        halfh = int(3 * halfw / 4)
    return 2 * halfh, 2 * halfw


def _mapping(w: int, h: int, size: int, net_hw: tuple[int, int] | None) -> ImageMapping:
    scale, rw, rh = _upstream_resize(w, h, size)
    up_h, up_w = upstream_shape(w, h, size)
    net_h, net_w = net_hw if net_hw is not None else (up_h, up_w)
    if rw < net_w or rh < net_h:
        # Another aspect ratio than the model was exported for: cover the model's H x W.
        scale = max(net_w / w, net_h / h)
        rw, rh = int(round(w * scale)), int(round(h * scale))
        rw, rh = max(rw, net_w), max(rh, net_h)
    # Upstream crops around (W//2, H//2) of the resized image.
    crop_x = rw // 2 - net_w // 2
    crop_y = rh // 2 - net_h // 2
    return ImageMapping(
        orig_w=w, orig_h=h, net_w=net_w, net_h=net_h, scale=scale, crop_x=crop_x, crop_y=crop_y
    )


def resize_and_crop(
    rgb: np.ndarray, size: int = 512, net_hw: tuple[int, int] | None = None
) -> tuple[np.ndarray, ImageMapping]:
    """Resize and centre-crop an ``(h, w, 3)`` uint8 RGB image as upstream does for model ``size``.

    ``net_hw`` is the model's static ``(H, W)`` in pixels (multiples of 16); None uses upstream's own size
    for this image. Returns the ``(H, W, 3)`` uint8 network image and its :class:`ImageMapping`.
    """
    _check_rgb(rgb, "image")
    if net_hw is not None and (net_hw[0] % 16 or net_hw[1] % 16 or min(net_hw) <= 0):
        raise BadInputError(f"network size {net_hw[1]}x{net_hw[0]}: H and W must be positive multiples of 16")
    h, w = rgb.shape[:2]
    m = _mapping(w, h, size, net_hw)
    rw, rh = int(round(w * m.scale)), int(round(h * m.scale))
    rw, rh = max(rw, m.net_w + m.crop_x), max(rh, m.net_h + m.crop_y)
    if (rw, rh) != (w, h):
        interp = cv2.INTER_AREA if m.scale < 1.0 else cv2.INTER_CUBIC
        rgb = cv2.resize(rgb, (rw, rh), interpolation=interp)
    net = np.ascontiguousarray(rgb[m.crop_y : m.crop_y + m.net_h, m.crop_x : m.crop_x + m.net_w])
    return net, m


def normalize(net_rgb: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB -> ``(1, 3, H, W)`` float32 in [-1, 1], ``(x/255 - 0.5)/0.5`` as upstream."""
    x = net_rgb.astype(np.float32) / np.float32(255.0)
    x = (x - np.float32(0.5)) / np.float32(0.5)
    return np.ascontiguousarray(x.transpose(2, 0, 1)[None])


def preprocess_image(
    rgb: np.ndarray, size: int = 512, net_hw: tuple[int, int] | None = None
) -> tuple[np.ndarray, ImageMapping]:
    """One image -> ``(1, 3, H, W)`` float32 network tensor and its :class:`ImageMapping`."""
    net, m = resize_and_crop(rgb, size, net_hw)
    return normalize(net), m


def preprocess_pair(
    frame_rgb: np.ndarray, survey_rgb: np.ndarray, size: int = 512, net_hw: tuple[int, int] | None = None
) -> tuple[np.ndarray, np.ndarray, ImageMapping, ImageMapping]:
    """Frame and survey image -> two tensors of the same ``(1, 3, H, W)`` and their mappings.

    Without ``net_hw`` both views take the frame's upstream size, so that they always agree.
    """
    x1, x2, m1, m2, _ = preprocess_pair_images(frame_rgb, survey_rgb, size, net_hw)
    return x1, x2, m1, m2


def preprocess_pair_images(
    frame_rgb: np.ndarray, survey_rgb: np.ndarray, size: int = 512, net_hw: tuple[int, int] | None = None
) -> tuple[np.ndarray, np.ndarray, ImageMapping, ImageMapping, np.ndarray]:
    """:func:`preprocess_pair`, plus the frame's ``(H, W, 3)`` uint8 network image (the cloud's colours)."""
    _check_rgb(frame_rgb, "frame image")
    _check_rgb(survey_rgb, "survey image")
    if net_hw is None:
        net_hw = upstream_shape(frame_rgb.shape[1], frame_rgb.shape[0], size)
    net1, m1 = resize_and_crop(frame_rgb, size, net_hw)
    x2, m2 = preprocess_image(survey_rgb, size, net_hw)
    return normalize(net1), x2, m1, m2, net1
