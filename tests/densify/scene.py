"""A tiny analytic world for stereo tests: a textured ground plane (z = 0) and optional boxes, ray cast
in numpy, so that every depth is exact and every test can move a box between two 'times'."""

from __future__ import annotations

import numpy as np

W, H, F = 480, 270, 420.0


def K(w: int = W, h: int = H, f: float = F) -> np.ndarray:
    """Pinhole, OpenCV's pixel convention ((0, 0) at the top-left pixel's centre)."""
    return np.array([[f, 0.0, (w - 1) / 2.0], [0.0, f, (h - 1) / 2.0], [0.0, 0.0, 1.0]])


def look_at(centre, target) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) camera from world for a camera at ``centre`` looking at ``target`` (z up, no roll)."""
    c, g = np.asarray(centre, float), np.asarray(target, float)
    z = g - c
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ c


def _noise(u: np.ndarray, v: np.ndarray, cell: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    grid = rng.random((257, 257))
    a, b = u / cell, v / cell
    i, j = np.floor(a).astype(np.int64), np.floor(b).astype(np.int64)
    fa, fb = a - i, b - j
    i, j = i % 256, j % 256
    g = lambda di, dj: grid[(i + di) % 256, (j + dj) % 256]  # noqa: E731
    return (g(0, 0) * (1 - fa) * (1 - fb) + g(1, 0) * fa * (1 - fb) + g(0, 1) * (1 - fa) * fb + g(1, 1) * fa * fb)


def texture(p: np.ndarray, seed: int = 0) -> np.ndarray:
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    t = 0.0
    for cell, wgt in ((2.0, 0.3), (0.6, 0.4), (0.3, 0.3)):  # band-limited at these ranges (no aliasing)
        t = t + wgt * (_noise(x, y + 3 * z, cell, seed) + _noise(y, z + 5 * x, cell, seed + 1)) / 2
    return t


def render(K_: np.ndarray, R: np.ndarray, t: np.ndarray, boxes=(), size=(W, H), seed: int = 0):
    """(grey float32 in [0, 1], z-depth in metres, hit mask) of the world seen by camera (K, R, t)."""
    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    rays_c = np.stack([(u - K_[0, 2]) / K_[0, 0], (v - K_[1, 2]) / K_[1, 1], np.ones_like(u)], -1)
    d = rays_c @ R  # world directions (R^T @ ray), z-depth parametrisation: point = C + s * d, s = depth
    c = -R.T @ t
    s_best = np.full((h, w), np.inf)
    on_box = np.zeros((h, w), bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        s_ground = np.where(d[..., 2] < 0, -c[2] / d[..., 2], np.inf)
        s_best = np.minimum(s_best, s_ground)
        for lo, hi in boxes:
            lo, hi = np.asarray(lo, float), np.asarray(hi, float)
            t1 = (lo - c) / d
            t2 = (hi - c) / d
            tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
            tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
            hit = (tmax >= tmin) & (tmin > 0)
            nearer = hit & (tmin < s_best)
            s_best = np.where(nearer, tmin, s_best)
            on_box |= nearer
    hit = np.isfinite(s_best)
    p = c + d * np.where(hit, s_best, 0.0)[..., None]
    # A box has its own paint (a container is not the ground it stands on).
    img = np.where(hit, np.where(on_box, texture(p, seed + 7), texture(p, seed)), 0.5).astype(np.float32)
    depth = np.where(hit, s_best, 0.0).astype(np.float32)
    return img, depth, hit
