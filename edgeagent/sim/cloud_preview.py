"""A quick look at an exported site cloud: a top-down and an oblique view side by side, as a PNG.

The views use the simulator's camera model (:mod:`edgeagent.sim.render`: :class:`Intrinsics`,
:class:`Pose`, :func:`look_at`, COLMAP's pixel convention) and splat each point as a small square with a
z-buffer (far points first, near ones overwrite), so ``edgeagent export --preview site.png`` checks an
export without opening a viewer. Points are coloured by camera (``point_source_id``, one palette colour
each, named in a legend), by height (a colour ramp over the 1st-99th percentile of z) or by their RGB.
Pure numpy. The export preview's colours come from here (:func:`point_colours`, :func:`source_colour`); the
printable picture itself is drawn by :mod:`edgeagent.maps`.
"""

from __future__ import annotations

import numpy as np

from edgeagent.sim.render import Intrinsics, Pose, look_at

__all__ = ["COLOUR_BY", "PALETTE", "point_colours", "splat", "preview_views"]

COLOUR_BY = ("camera", "height", "rgb")
#: One colour per point source (RGB), cycled; id 0 (the survey's sparse cloud) is grey.
PALETTE = np.array([
    [230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48], [145, 30, 180],
    [70, 240, 240], [240, 50, 230], [210, 245, 60], [250, 190, 212], [0, 128, 128], [170, 110, 40],
], np.uint8)
SURVEY_GREY = np.array([150, 150, 150], np.uint8)
BACKGROUND = 24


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


def splat(xyz: np.ndarray, colours: np.ndarray, K: Intrinsics, pose: Pose, *, size: int = 2) -> np.ndarray:
    """Render points (N,3 site metres) with ``colours`` (N,3 uint8) through camera ``K``, ``pose`` into an
    (H, W, 3) uint8 RGB image: ``size`` x ``size`` pixel squares, nearest point wins."""
    img = np.full((K.height, K.width, 3), BACKGROUND, np.uint8)
    cam = np.asarray(xyz, np.float64) @ pose.R.T + pose.t
    front = cam[:, 2] > 1e-3
    cam, col = cam[front], np.asarray(colours, np.uint8)[front]
    uv = K.project(cam)
    u = np.floor(uv[:, 0]).astype(np.int64)
    v = np.floor(uv[:, 1]).astype(np.int64)
    order = np.argsort(-cam[:, 2], kind="stable")  # far to near: nearer points overwrite
    u, v, col = u[order], v[order], col[order]
    for du in range(size):
        for dv in range(size):
            uu, vv = u + du, v + dv
            ok = (uu >= 0) & (uu < K.width) & (vv >= 0) & (vv < K.height)
            img[vv[ok], uu[ok]] = col[ok]
    return img


def preview_views(xyz: np.ndarray, colours: np.ndarray, width: int = 800, height: int = 600) -> list[np.ndarray]:
    """The top-down and the oblique view (each ``width`` x ``height`` RGB uint8) of the cloud ``xyz``
    (site metres, z up), both framing the middle 98 % of the points."""
    p = np.asarray(xyz, np.float64)
    lo, hi = np.percentile(p, 1, axis=0), np.percentile(p, 99, axis=0)
    centre = (lo + hi) / 2
    half = max(float(np.max(hi[:2] - lo[:2])) / 2, 1.0)
    # Top-down: a narrow lens far above approaches an orthographic map (north up, east right).
    hfov = 10.0
    K = Intrinsics.from_hfov(width, height, hfov)
    aspect = min(1.0, height / width)
    dist = 1.1 * half / aspect / np.tan(np.radians(hfov / 2))
    eye = centre + np.array([0.0, 0.0, dist + (hi[2] - centre[2])])
    top = splat(p, colours, K, Pose.from_centre(look_at(eye, centre), eye))
    # Oblique: from the south-west, 35 degrees down, the whole site in a 60-degree lens.
    K2 = Intrinsics.from_hfov(width, height, 60.0)
    d = 1.6 * half / np.tan(np.radians(30.0))
    direction = np.array([-np.cos(np.radians(35)) * np.sqrt(0.5), -np.cos(np.radians(35)) * np.sqrt(0.5), np.sin(np.radians(35))])
    eye2 = centre + d * direction
    oblique = splat(p, colours, K2, Pose.from_centre(look_at(eye2, centre), eye2))
    return [top, oblique]
