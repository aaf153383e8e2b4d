"""Solid procedural textures for the synthetic site, evaluated at ray hit points.

Every surface of the site is an axis-aligned face, so a solid texture f(x, y, z) restricted to a face
depends only on the face's two in-plane coordinates: ``(x, y)`` on horizontal faces, ``(y, z)`` on faces
whose normal is +-x, ``(x, z)`` on faces whose normal is +-y. We evaluate it there, in site metres, with no
UV mapping; two surfaces never share texture because the coordinates differ.

Noise is band-pass noise from a few small periodic tiles, looked up with ``cv2.remap`` (bilinear,
wrapping) at several incommensurate scales and rotations, so nothing visibly repeats. Each octave fades
out when its wavelength approaches the pixel footprint (metres per pixel at the hit point): this is the
anti-aliasing that keeps the texture the same from every view, which SIFT matching between views needs.

Albedo is returned as display RGB in [0, 1]; shading happens in :mod:`edgeagent.sim.render`.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["MATERIALS", "TextureBank", "albedo"]

#: Material ids (0 = sky / nothing hit).
MATERIALS = {
    "ground": 1,
    "concrete": 2,
    "blockwall": 3,
    "formwork": 4,
    "container": 5,
    "timber": 6,
    "rebar": 7,
    "steel": 8,
    "hoarding": 9,
    "cabin": 10,
}

_TILE = 512
_BAND_WAVELENGTH = 8.0  # texels per noise wavelength in the band-pass tiles


def _band_tile(rng: np.random.Generator, n: int, wavelength: float) -> np.ndarray:
    """Periodic band-pass noise (zero mean, unit std) with features about ``wavelength`` texels wide."""
    white = rng.standard_normal((n, n))
    f = np.fft.fftfreq(n)
    r = np.sqrt(f[:, None] ** 2 + f[None, :] ** 2)
    f0 = 1.0 / wavelength
    filt = np.exp(-(((r - f0) / (0.6 * f0)) ** 2))
    tile = np.real(np.fft.ifft2(np.fft.fft2(white) * filt))
    tile = (tile - tile.mean()) / tile.std()
    return tile.astype(np.float32)


def _pebble_tile(rng: np.random.Generator, n: int) -> np.ndarray:
    """Periodic tile of pebbles: ellipses of random size and brightness, values about in [-1, 1]."""
    tile = np.zeros((n, n), np.float32)
    count = n * n // 40
    xs = rng.uniform(0, n, count)
    ys = rng.uniform(0, n, count)
    ax = rng.uniform(1.5, 6.0, count)
    ay = ax * rng.uniform(0.5, 1.0, count)
    ang = rng.uniform(0, 180, count)
    val = rng.uniform(-1.0, 1.0, count)
    for x, y, a, b, t, v in zip(xs, ys, ax, ay, ang, val, strict=True):
        for dx in (-n, 0, n) if (x < 8 or x > n - 8) else (0,):
            for dy in (-n, 0, n) if (y < 8 or y > n - 8) else (0,):
                cv2.ellipse(tile, (int(x + dx), int(y + dy)), (int(a), int(b)), float(t), 0, 360, float(v), -1)
    # Soft edges, periodic: blur in the Fourier domain.
    f = np.fft.fftfreq(n)
    g = np.exp(-2 * (np.pi * 0.8) ** 2 * (f[:, None] ** 2 + f[None, :] ** 2))
    tile = np.real(np.fft.ifft2(np.fft.fft2(tile) * g)).astype(np.float32)
    return tile / max(float(np.abs(tile).max()), 1e-6)


def _hash(i: np.ndarray, j: np.ndarray, salt: int) -> np.ndarray:
    """Deterministic integer hash of two int arrays -> floats in [0, 1)."""
    h = (i.astype(np.int64) * 73856093) ^ (j.astype(np.int64) * 19349663) ^ (salt * 83492791)
    h = h.astype(np.uint64) & np.uint64(0xFFFFFFFF)
    h ^= h >> np.uint64(13)
    h = (h * np.uint64(0x5BD1E995)) & np.uint64(0xFFFFFFFF)
    h ^= h >> np.uint64(15)
    return (h.astype(np.float64) / 4294967296.0).astype(np.float32)


def _fade(wavelength: float, fp: np.ndarray) -> np.ndarray | float:
    """Weight of a feature of ``wavelength`` metres seen with pixel footprint ``fp``: 1 when >= 4 px, 0 at 2 px."""
    if fp.size == 0 or wavelength >= 4.0 * float(fp.max()):
        return 1.0  # fully resolved everywhere: skip the per-point work
    return np.clip(np.float32(wavelength / 2.0) / fp - np.float32(1.0), 0.0, 1.0)


def _line(coord: np.ndarray, period: float, width: float, fp: np.ndarray) -> np.ndarray:
    """Anti-aliased periodic lines (joints): ~1 on a line, 0 between, contrast reduced when sub-pixel."""
    d = np.abs(coord / period - np.round(coord / period)) * period  # distance to nearest line, m
    w = np.maximum(width, fp)
    return np.clip(1.0 - d / w, 0.0, 1.0) * np.minimum(1.0, width / fp)


class TextureBank:
    """The seeded noise tiles every texture draws from."""

    def __init__(self, seed: int):
        rng = np.random.default_rng([seed, 0x7E7])
        self.band = [_band_tile(rng, _TILE, _BAND_WAVELENGTH) for _ in range(4)]
        self.pebbles = _pebble_tile(rng, 1024)
        self.angles = rng.uniform(0, np.pi, 64)
        self.offsets = rng.uniform(0, _TILE, (64, 2))  # texels

    def lookup(
        self, tile: np.ndarray, a: np.ndarray, b: np.ndarray, texel_a: float, texel_b: float
    ) -> np.ndarray:
        """Bilinear, wrapping look-up of ``tile`` at plane coordinates (metres) with the given texel sizes."""
        m = np.array([[1.0 / texel_a, 0.0, 0.0], [0.0, 1.0 / texel_b, 0.0]], np.float32)
        return self._look(tile, _plane(a, b), m, a.size)

    @staticmethod
    def _look(tile: np.ndarray, ab: np.ndarray, m: np.ndarray, n: int) -> np.ndarray:
        if n == 0:
            return np.zeros(0, np.float32)
        uv = cv2.transform(ab, m)
        # Wrap into the tile: in-tile coordinates take remap's fast path (out-of-tile ones go through
        # per-pixel border handling, twice as slow here) and never hit a 16-bit fixed-point limit.
        size = np.float32(tile.shape[0])
        uv -= np.floor(uv * (np.float32(1.0) / size)) * size
        return cv2.remap(tile, uv, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP).reshape(-1)[:n]

    def fbm(
        self,
        a: np.ndarray,
        b: np.ndarray,
        fp: np.ndarray,
        longest: float,
        shortest: float,
        key: int = 0,
        gain: float = 0.7,
        stretch: float = 1.0,
    ) -> np.ndarray:
        """Sum of band-pass octaves from ``longest`` down to ``shortest`` wavelength (metres), ~unit std.

        ``stretch`` > 1 elongates features along ``a`` (wood grain). Octaves finer than the pixel
        footprint ``fp`` (metres per pixel, per point) fade out.
        """
        out = np.zeros(a.shape, np.float32)
        ab = _plane(a, b)
        lam, amp, k, norm = longest, 1.0, 0, 0.0
        while lam >= shortest * 0.999:
            idx = (key * 7 + k) % 64
            texel = lam / _BAND_WAVELENGTH
            if stretch == 1.0:
                c, s = np.cos(self.angles[idx]) / texel, np.sin(self.angles[idx]) / texel
                m = np.array([[c, -s, self.offsets[idx, 0]], [s, c, self.offsets[idx, 1]]], np.float32)
            else:
                m = np.array([[1.0 / (texel * stretch), 0, self.offsets[idx, 0]], [0, 1.0 / texel, self.offsets[idx, 1]]], np.float32)
            w = _fade(lam, fp)
            if isinstance(w, float) or np.any(w > 0):
                look = self._look(self.band[idx % 4], ab, m, a.size)
                look *= np.float32(amp)
                if not isinstance(w, float):
                    look *= w
                out += look
            norm += amp * amp
            lam /= 2.17  # incommensurate with 2 so octave tiles never line up
            amp *= gain
            k += 1
        return out / np.float32(np.sqrt(norm))


def _plane(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Plane coordinates as a padded (rows, 4096, 2) float32 image, the layout cv2.transform/remap take."""
    n = a.size
    cols = 4096
    rows = max(1, -(-n // cols))
    ab = np.zeros((rows * cols, 2), np.float32)
    ab[:n, 0] = a
    ab[:n, 1] = b
    return ab.reshape(rows, cols, 2)


def _smoothstep(e0: float, e1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _mix(c0, c1, t: np.ndarray) -> np.ndarray:
    c0 = np.asarray(c0, np.float32)
    c1 = np.asarray(c1, np.float32)
    t = t[:, None]
    return c0 * (1 - t) + c1 * t


def _site_ground(bank: TextureBank, x: np.ndarray, y: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """Gravel and mud with tyre tracks (inside the hoarding)."""
    lo = bank.fbm(x, y, fp, 14.0, 2.5, key=1)
    mid = bank.fbm(x, y, fp, 1.6, 0.05, key=2, gain=0.8)
    fine = bank.fbm(x, y, fp, 0.045, 0.012, key=3)
    peb = bank.lookup(bank.pebbles, x + 13.1, y - 7.7, 0.006, 0.006) * _fade(0.03, fp)
    mud = _smoothstep(-0.1, 0.6, lo)
    col = _mix((0.60, 0.57, 0.52), (0.43, 0.34, 0.25), mud)
    # Tyre tracks: pairs of ruts along a few gently curving lanes, with a tread pattern.
    track = np.zeros_like(x)
    for k, (y0, amp_, per, ph) in enumerate(((-20.0, 3.0, 37.0, 0.3), (21.0, 2.0, 29.0, 1.9), (-2.0, 4.0, 53.0, 4.1))):
        near = np.nonzero(np.abs(y - y0) < amp_ + 1.5)[0]
        if near.size == 0:
            continue
        xn = x[near]
        d = np.abs(y[near] - (y0 + amp_ * np.sin(xn * (2 * np.pi / per) + ph)))
        rut = np.clip(1.0 - np.abs(d - 0.95) / np.maximum(0.28, fp[near]), 0, 1)
        tread = 0.5 + 0.5 * np.cos(xn * (2 * np.pi / 0.19) + k) * _fade(0.19, fp[near])
        track[near] = np.maximum(track[near], rut * (0.7 + 0.3 * tread))
    shade = 1.0 + 0.22 * mid + 0.12 * fine + 0.25 * peb - 0.3 * track
    return col * shade[:, None]


def _outer_ground(bank: TextureBank, x: np.ndarray, y: np.ndarray, fp: np.ndarray, south: float) -> np.ndarray:
    """Grass, and one asphalt road with lane dashes south of the site."""
    lo = bank.fbm(x, y, fp, 14.0, 2.5, key=1)
    mid = bank.fbm(x, y, fp, 1.6, 0.05, key=2, gain=0.8)
    col = _mix((0.30, 0.40, 0.18), (0.45, 0.45, 0.25), _smoothstep(-0.5, 0.8, lo))
    col *= (1.0 + 0.25 * mid)[:, None]
    road = (y < south - 2.0) & (y > south - 9.0)
    if np.any(road):
        asphalt = np.float32(0.24) * (1.0 + 0.2 * mid[road])
        dash = (_line(y[road] - south + 5.5, 1e6, 0.08, fp[road]) > 0.5) & (np.mod(x[road], 6.0) < 3.0)
        asphalt[dash] = 0.85
        col[road] = asphalt[:, None]
    return col


def _ground(bank: TextureBank, p: np.ndarray, fp: np.ndarray, site_half: tuple[float, float]) -> np.ndarray:
    x, y = p[:, 0], p[:, 1]
    inside = (np.abs(x) <= site_half[0]) & (np.abs(y) <= site_half[1])
    col = np.empty((x.size, 3), np.float32)
    i = np.nonzero(inside)[0]
    o = np.nonzero(~inside)[0]
    if i.size:
        col[i] = _site_ground(bank, x[i], y[i], fp[i])
    if o.size:
        col[o] = _outer_ground(bank, x[o], y[o], fp[o], -site_half[1])
    return col


def _concrete(bank, a, b, fp, tint, key):
    n1 = bank.fbm(a, b, fp, 3.0, 0.02, key=key, gain=0.75)
    stain = _smoothstep(0.3, 1.2, bank.fbm(a, b, fp, 6.0, 0.8, key=key + 5))
    ci, cj = np.floor(a / 1.2), np.floor(b / 0.6)
    panel = _hash(ci, cj, 11) - 0.5
    joints = np.maximum(_line(a, 1.2, 0.012, fp), _line(b, 0.6, 0.012, fp))
    shade = 1.0 + 0.12 * n1 + 0.10 * panel - 0.15 * stain - 0.3 * joints
    return tint * np.float32(0.64) * shade[:, None]


def _blockwall(bank, a, b, fp, tint, key, horizontal):
    row = np.floor(b / 0.215)
    off = np.mod(row, 2) * 0.22
    col = np.floor((a + off) / 0.44)
    block = _hash(col, row, 23)
    mortar = np.maximum(_line(b, 0.215, 0.008, fp), _line(a + off, 0.44, 0.008, fp))
    n1 = bank.fbm(a, b, fp, 1.0, 0.015, key=key)
    base = np.float32(0.55) + 0.18 * (block - 0.5).astype(np.float32)
    shade = base * (1.0 + 0.15 * n1) * (1.0 - 0.35 * mortar * (~horizontal))
    return tint * shade[:, None] * np.array([1.0, 0.97, 0.92], np.float32)


def _formwork(bank, a, b, fp, tint, key):
    grain = bank.fbm(a, b, fp, 0.6, 0.01, key=key, stretch=6.0)
    patch = bank.fbm(a, b, fp, 2.5, 0.2, key=key + 3)
    ci, cj = np.floor(a / 1.22), np.floor(b / 2.44)
    panel = _hash(ci, cj, 31) - 0.5
    joints = np.maximum(_line(a, 1.22, 0.01, fp), _line(b, 2.44, 0.01, fp))
    shade = 1.0 + 0.12 * grain + 0.12 * patch + 0.2 * panel - 0.5 * joints
    return tint * shade[:, None]


def _container(bank, a, b, fp, tint, key, z):
    corr = 0.5 + 0.5 * np.cos(2 * np.pi * a / 0.28) * _fade(0.28, fp)
    rust = _smoothstep(0.4, 1.4, bank.fbm(a, b, fp, 2.0, 0.03, key=key))
    dirt = bank.fbm(a, b, fp, 0.8, 0.015, key=key + 2)
    low = _smoothstep(0.6, 0.0, z)
    shade = (0.85 + 0.15 * corr) * (1.0 + 0.1 * dirt) * (1.0 - 0.35 * low)
    rust_col = np.array([0.45, 0.25, 0.12], np.float32)
    return tint * shade[:, None] * (1 - rust[:, None]) + rust_col * rust[:, None]


def _planks(bank, a, b, fp, tint, key, width):
    grain = bank.fbm(a, b, fp, 0.5, 0.01, key=key, stretch=5.0)
    plank = _hash(np.floor(b / width), np.floor(a / 3.0), 41) - 0.5
    gaps = _line(b, width, 0.006, fp)
    shade = (1.0 + 0.15 * grain + 0.25 * plank) * (1.0 - 0.6 * gaps)
    return tint * shade[:, None]


def _hoarding(bank, a, b, fp, tint, key):
    ci = np.floor(a / 2.0)
    panel = _hash(ci, np.zeros_like(ci), 53)
    joints = _line(a, 2.0, 0.02, fp)
    dirt = bank.fbm(a, b, fp, 3.0, 0.02, key=key)
    # Every third panel carries a printed banner: thresholded noise gives sharp, high-contrast blobs.
    banner = (panel < 0.33) & (b > 0.5) & (b < 1.9)
    pattern = (bank.fbm(a, b, fp, 0.5, 0.06, key=key + 9) > 0.2).astype(np.float32)
    shade = (1.0 + 0.1 * dirt + 0.1 * (panel - 0.5)) * (1.0 - 0.4 * joints)
    c = tint * shade[:, None]
    ink = np.array([0.9, 0.9, 0.88], np.float32) * (1 - pattern[:, None]) + np.array(
        [0.7, 0.12, 0.1], np.float32
    ) * pattern[:, None]
    return np.where(banner[:, None], ink * shade[:, None], c)


def _cabin(bank, a, b, fp, tint, key, horizontal):
    dirt = bank.fbm(a, b, fp, 2.0, 0.02, key=key)
    win = (np.mod(a, 2.0) > 0.5) & (np.mod(a, 2.0) < 1.5) & (np.mod(b, 2.8) > 1.0) & (np.mod(b, 2.8) < 2.1)
    win &= ~horizontal
    shade = 1.0 + 0.08 * dirt
    c = tint * shade[:, None]
    glass = np.array([0.18, 0.22, 0.26], np.float32) * (1.0 + 0.3 * dirt)[:, None]
    return np.where(win[:, None], glass, c)


def albedo(
    bank: TextureBank,
    material: np.ndarray,
    tint: np.ndarray,
    key: np.ndarray,
    points: np.ndarray,
    normals: np.ndarray,
    footprint: np.ndarray,
    site_half: tuple[float, float],
) -> np.ndarray:
    """Display RGB albedo ``(N, 3)`` float32 in [0, 1] at site-frame hit points (metres).

    ``material`` (N,) material ids, ``tint`` (N, 3) per-object colour, ``key`` (N,) per-object noise key
    (unused: noise is keyed per material so that it is the same in every view),
    ``normals`` (N, 3) face normals, ``footprint`` (N,) metres per pixel at each point.
    """
    out = np.zeros((points.shape[0], 3), np.float32)
    axis = np.argmax(np.abs(normals), axis=1)
    a = np.where(axis == 0, points[:, 1], points[:, 0])
    b = np.where(axis == 2, points[:, 1], points[:, 2])
    horizontal = axis == 2
    for mid in np.unique(material):
        if mid == 0:
            continue
        sel = np.nonzero(material == mid)[0]
        pa, pb, fp, tn = a[sel], b[sel], footprint[sel], tint[sel]
        # One noise key per material, never per view: the texture must not depend on what else is visible.
        k = int(mid) * 5
        if mid == MATERIALS["ground"]:
            c = _ground(bank, points[sel], fp, site_half)
        elif mid == MATERIALS["concrete"]:
            c = _concrete(bank, pa, pb, fp, tn, k)
        elif mid == MATERIALS["blockwall"]:
            c = _blockwall(bank, pa, pb, fp, tn, k, horizontal[sel])
        elif mid == MATERIALS["formwork"]:
            c = _formwork(bank, pa, pb, fp, tn, k)
        elif mid == MATERIALS["container"]:
            c = _container(bank, pa, pb, fp, tn, k, points[sel, 2])
        elif mid == MATERIALS["timber"]:
            c = _planks(bank, pa, pb, fp, tn, k, 0.15)
        elif mid == MATERIALS["rebar"]:
            c = _planks(bank, pa, pb, fp, tn, k, 0.04)
        elif mid == MATERIALS["steel"]:
            dirt = bank.fbm(pa, pb, fp, 1.5, 0.02, key=k)
            c = tn * (1.0 + 0.12 * dirt)[:, None]
        elif mid == MATERIALS["hoarding"]:
            c = _hoarding(bank, pa, pb, fp, tn, k)
        elif mid == MATERIALS["cabin"]:
            c = _cabin(bank, pa, pb, fp, tn, k, horizontal[sel])
        else:
            c = tn
        out[sel] = c
    return np.clip(out, 0.0, 1.0)
