"""The export preview's renderer (edgeagent.sim.cloud_preview): the colours the printable map (edgeagent.maps) draws with."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.sim.cloud_preview import PALETTE, SURVEY_GREY, point_colours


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
