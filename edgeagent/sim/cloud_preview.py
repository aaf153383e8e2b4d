"""The export preview's point colours: by camera (``point_source_id``, one palette colour each, named in
the map's legend), by height (a colour ramp over the 1st-99th percentile of z) or by their RGB. Pure
numpy; the printable picture itself is drawn by :mod:`edgeagent.maps`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["COLOUR_BY", "PALETTE", "point_colours", "source_colour"]

COLOUR_BY = ("camera", "height", "rgb")
#: One colour per point source (RGB), cycled; id 0 (the survey's sparse cloud) is grey.
PALETTE = np.array([
    [230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48], [145, 30, 180],
    [70, 240, 240], [240, 50, 230], [210, 245, 60], [250, 190, 212], [0, 128, 128], [170, 110, 40],
], np.uint8)
SURVEY_GREY = np.array([150, 150, 150], np.uint8)


def source_colour(i: int) -> np.ndarray:
    """The palette colour (RGB uint8) of point source ``i`` (0: grey)."""
    return SURVEY_GREY if i == 0 else PALETTE[(int(i) - 1) % len(PALETTE)]


def _ramp(t: np.ndarray) -> np.ndarray:
    """A blue -> cyan -> yellow -> red ramp of ``t`` in [0, 1] (RGB uint8)."""
    stops = np.array([[48, 18, 160], [30, 160, 230], [120, 220, 110], [250, 220, 40], [220, 40, 30]], np.float64)
    x = np.clip(t, 0.0, 1.0) * (len(stops) - 1)
    i = np.minimum(x.astype(int), len(stops) - 2)
    f = (x - i)[:, None]
    return np.rint(stops[i] * (1 - f) + stops[i + 1] * f).astype(np.uint8)


def point_colours(xyz: np.ndarray, rgb: np.ndarray, source_id: np.ndarray, by: str = "camera") -> np.ndarray:
    """(N,3) uint8 colours of the points: by ``camera`` (palette by ``source_id``), ``height`` (ramp over
    z's 1st-99th percentile, metres) or ``rgb`` (their own colours)."""
    if by not in COLOUR_BY:
        raise ValueError(f"colour by {by!r}: expected one of {', '.join(COLOUR_BY)}")
    if by == "rgb" or not len(xyz):
        return np.asarray(rgb, np.uint8)
    if by == "height":
        z = np.asarray(xyz, np.float64)[:, 2]
        lo, hi = np.percentile(z, [1, 99])
        return _ramp((z - lo) / max(hi - lo, 1e-6))
    sid = np.asarray(source_id, np.int64)
    lut = np.stack([source_colour(i) for i in range(int(sid.max()) + 1)])
    return lut[sid]
