"""A tiny synthetic site for the site-model tests: a ground plane z = 0 and axis-aligned boxes, seen by pinhole
cameras (one ray per pixel, the nearest surface hit: occlusion as a real camera has it). Site frame, metres."""

from __future__ import annotations

import numpy as np

AOI = (-10.0, -10.0, 10.0, 10.0)
#: The box of the tests: [xmin, ymin, zmin], [xmax, ymax, zmax] (m).
BOX = (np.array([1.0, 1.0, 0.0]), np.array([3.0, 2.5, 1.5]))
#: Camera centres (m) and what each looks at.
CAM_A = (np.array([-9.0, -9.0, 8.0]), np.array([1.5, 1.5, 0.0]))
CAM_B = (np.array([9.5, -9.0, 8.0]), np.array([1.5, 1.5, 0.0]))
#: A box by the AOI's edge (x up to 10 m) and a camera looking out over it: behind the box's upper part it
#: sees ground beyond the AOI, which the clouds are cropped to.
EDGE_BOX = (np.array([8.0, 0.0, 0.0]), np.array([9.5, 1.5, 2.0]))
CAM_OUT = (np.array([-5.0, 0.75, 8.0]), np.array([9.0, 0.75, 0.0]))
#: Looks at the far corner of the site, away from the box.
CAM_AWAY = (np.array([-9.0, 9.0, 8.0]), np.array([-7.0, 7.0, 0.0]))


def rays(centre: np.ndarray, target: np.ndarray, size: tuple[int, int] = (120, 90), hfov_deg: float = 60.0) -> np.ndarray:
    """Unit ray directions (H*W, 3) of a pinhole camera at ``centre`` looking at ``target``."""
    w, h = size
    f = (w / 2) / np.tan(np.radians(hfov_deg) / 2)
    fwd = target - centre
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    u, v = np.meshgrid(np.arange(w) + 0.5 - w / 2, np.arange(h) + 0.5 - h / 2)
    d = fwd[None] * f + right[None] * u.reshape(-1, 1) + down[None] * v.reshape(-1, 1)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def see(camera: tuple[np.ndarray, np.ndarray], boxes: list[tuple[np.ndarray, np.ndarray]], noise_m: float = 0.0,
        seed: int = 0, size: tuple[int, int] = (120, 90)) -> np.ndarray:
    """The cloud (N,3) m the camera sees of the ground and ``boxes`` (depth noise along the ray, ``noise_m`` std)
    in an image of ``size`` (w, h) pixels."""
    c, target = camera
    u = rays(c, target, size)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(u[:, 2] < 0, -c[2] / u[:, 2], np.inf)
        for lo, hi in boxes:
            t1, t2 = (lo - c) / u, (hi - c) / u
            tn = np.nanmax(np.minimum(t1, t2), axis=1)
            tf = np.nanmin(np.maximum(t1, t2), axis=1)
            hit = (tf >= tn) & (tn > 0)
            t = np.where(hit & (tn < t), tn, t)
    ok = np.isfinite(t)
    t = t[ok]
    if noise_m:
        t = t + np.random.default_rng(seed).normal(0, noise_m, len(t))
    return c + u[ok] * t[:, None]


def see_cropped(camera: tuple[np.ndarray, np.ndarray], boxes: list[tuple[np.ndarray, np.ndarray]], noise_m: float = 0.0,
                seed: int = 0, size: tuple[int, int] = (120, 90)) -> tuple[np.ndarray, np.ndarray]:
    """:func:`see`'s cloud cropped to the AOI, and the rest as its sight points, as registration gives them."""
    from edgeagent.cloudops import crop_aoi, sight_points

    cloud = see(camera, boxes, noise_m=noise_m, seed=seed, size=size)
    inside = crop_aoi(cloud, AOI)
    return cloud[inside], sight_points(cloud, ~inside, 0.05, 50_000)
