"""Upstream DUSt3R preprocessing: sizes, crops, normalisation and the pixel mapping round trip."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.errors import BadInputError
from edgeagent.pointmap.preprocess import normalize, preprocess_pair, resize_and_crop, upstream_shape


@pytest.mark.parametrize(
    ("w", "h", "size", "expected"),
    [
        (1920, 1080, 512, (288, 512)),  # 16:9 -> 512x288, 288 = 18*16
        (1024, 768, 512, (384, 512)),  # 4:3
        (640, 640, 512, (384, 512)),  # square -> cropped to 4:3 as upstream (square_ok=False)
        (1000, 700, 512, (352, 512)),  # 512x358 -> height cropped to 352
        (1920, 1080, 224, (224, 224)),  # short side to 224, centre square
        (300, 400, 224, (224, 224)),
    ],
)
def test_upstream_shape(w, h, size, expected):
    assert upstream_shape(w, h, size) == expected


def _ramp(w: int, h: int) -> np.ndarray:
    """An image whose red channel is the column and green the row (so crops are visible)."""
    v, u = np.mgrid[0:h, 0:w]
    return np.stack([u % 256, v % 256, np.zeros_like(u)], axis=-1).astype(np.uint8)


def test_no_resize_crop_only_keeps_the_centre():
    # 512x390 at size 512: no resize, height cropped to 384 around row 195 -> rows 3..386.
    net, m = resize_and_crop(_ramp(512, 390), 512)
    assert net.shape == (384, 512, 3)
    assert (m.scale, m.crop_x, m.crop_y) == (1.0, 0, 3)
    assert net[0, 0, 1] == 3 and net[-1, 0, 1] == 386 % 256 and net[0, -1, 0] == 511 % 256


def test_mapping_round_trip_and_pixel_centres():
    rgb = _ramp(1024, 768)
    net, m = resize_and_crop(rgb, 512)
    assert net.shape == (384, 512, 3) and m.scale == 0.5
    xy = np.array([[0.5, 0.5], [1023.5, 767.5], [400.0, 300.0]])
    np.testing.assert_allclose(m.to_original(m.to_network(xy)), xy, atol=1e-9)
    # Pixel-centre convention: original pixels 0 and 1 average into network pixel 0.
    np.testing.assert_allclose(m.to_network(np.array([[0.5, 0.5]])), [[0.0, 0.0]], atol=1e-12)


def test_mapping_follows_the_content_after_cover_resize():
    # A 16:9 image fed to a 384x512 model: scaled to cover and centre-cropped; a bright dot must land
    # where the mapping says.
    rgb = np.zeros((720, 1280, 3), np.uint8)
    rgb[300:310, 900:910] = 255
    net, m = resize_and_crop(rgb, 512, net_hw=(384, 512))
    assert net.shape == (384, 512, 3)
    assert m.crop_y == 0 and m.crop_x > 0
    uv = m.to_network(np.array([[904.5, 304.5]]))[0]
    v, u = np.nonzero(net[..., 0] > 128)
    assert abs(u.mean() - uv[0]) <= 0.5 and abs(v.mean() - uv[1]) <= 0.5


def test_normalize_range_layout_and_dtype():
    img = np.zeros((16, 32, 3), np.uint8)
    img[..., 0] = 255
    img[..., 1] = 128
    x = normalize(img)
    assert x.shape == (1, 3, 16, 32) and x.dtype == np.float32
    np.testing.assert_allclose(x[0, 0], 1.0)
    np.testing.assert_allclose(x[0, 1], (128 / 255 - 0.5) / 0.5, atol=1e-6)
    np.testing.assert_allclose(x[0, 2], -1.0)


def test_pair_gets_the_same_shape_for_different_aspects():
    x1, x2, m1, m2 = preprocess_pair(_ramp(1024, 768), _ramp(1280, 720), 512)
    assert x1.shape == x2.shape == (1, 3, 384, 512)
    assert (m1.net_w, m1.net_h) == (m2.net_w, m2.net_h) == (512, 384)


@pytest.mark.parametrize(
    "bad",
    [np.zeros((100, 100), np.uint8), np.zeros((100, 100, 3), np.float32), np.zeros((8, 100, 3), np.uint8)],
)
def test_bad_images_are_rejected(bad):
    with pytest.raises(BadInputError, match="image"):
        resize_and_crop(bad, 512)


def test_bad_network_size_is_rejected():
    with pytest.raises(BadInputError, match="multiples of 16"):
        resize_and_crop(_ramp(64, 64), 512, net_hw=(50, 64))
