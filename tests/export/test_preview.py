"""The export preview's renderer (edgeagent.sim.cloud_preview): colours, splatting, the two views."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.sim.cloud_preview import BACKGROUND, PALETTE, SURVEY_GREY, point_colours, preview_views, splat
from edgeagent.sim.render import Intrinsics, Pose, look_at


def test_colours_by_camera_height_and_rgb():
    xyz = np.array([[0, 0, 0.0], [0, 0, 5.0], [0, 0, 10.0]])
    rgb = np.array([[1, 2, 3], [4, 5, 6], [7, 8, 9]], np.uint8)
    sid = np.array([0, 1, 13], np.uint16)
    by_cam = point_colours(xyz, rgb, sid, "camera")
    assert (by_cam[0] == SURVEY_GREY).all() and (by_cam[1] == PALETTE[0]).all() and (by_cam[2] == PALETTE[0]).all()
    h = point_colours(xyz, rgb, sid, "height").astype(int)
    assert h[0, 2] > h[0, 0] and h[2, 0] > h[2, 2]  # low = blue, high = red
    assert (point_colours(xyz, rgb, sid, "rgb") == rgb).all()
    with pytest.raises(ValueError, match="colour by 'z'"):
        point_colours(xyz, rgb, sid, "z")


def test_splat_puts_a_point_at_its_projection_and_the_nearest_wins():
    K = Intrinsics(100, 80, 50.0, 50.0, 50.0, 40.0)
    eye = np.array([0.0, 0.0, 10.0])
    pose = Pose.from_centre(look_at(eye, np.zeros(3)), eye)  # straight down, east right, north up
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 5.0], [2.0, 0.0, 0.0]])
    col = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255]], np.uint8)
    img = splat(pts, col, K, pose, size=1)
    assert tuple(img[40, 50]) == (0, 255, 0)  # the nearer point (z = 5) hides the one below it
    assert tuple(img[40, 60]) == (0, 0, 255)  # 2 m east at 10 m: 50 * 2 / 10 = 10 px right
    assert (img[0, 0] == BACKGROUND).all()


def test_both_views_frame_the_cloud():
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-40, 40, (5000, 3)) * [1, 1, 0.1] + [1000.0, -500.0, 30.0]
    col = np.full((5000, 3), 255, np.uint8)
    for view in preview_views(xyz, col, 320, 240):
        drawn = (view != BACKGROUND).any(axis=2)
        assert view.shape == (240, 320, 3) and drawn.mean() > 0.05
        rows, cols = np.nonzero(drawn)
        # Centred: the drawn pixels' middle is near the image centre.
        assert abs(np.median(cols) - 160) < 40 and abs(np.median(rows) - 120) < 40
