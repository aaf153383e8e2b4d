"""Ray-cast renderer for the synthetic site (open3d ``RaycastingScene``, CPU, headless).

Cameras follow COLMAP's convention: ``u = fx * x_d + cx`` with (0.5, 0.5) the centre of the top-left
pixel, camera axes x right, y down, z forward, pose ``x_cam = R @ x_world + t``. Optionally with radial
distortion (COLMAP's): the normalised point ``(x, y) = (X / Z, Y / Z)`` is distorted to
``(x_d, y_d) = (x, y) * (1 + k1 r^2 + k2 r^4)``, ``r^2 = x^2 + y^2``; with ``k1 = k2 = 0`` it is a pinhole.
Each pixel's ray goes through the *undistorted* direction of its centre, so the image is distorted like a
real lens's. The depth map is the z-depth (metres) of the ray through each pixel centre, 0 where nothing
was hit (sky).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from edgeagent.sim.scene import SITE_HALF, Site
from edgeagent.sim.textures import TextureBank, albedo

__all__ = [
    "Intrinsics", "Pose", "RenderResult", "Renderer", "Lighting", "look_at", "yaw_pitch_rotation", "distort",
    "undistort", "fold_radius",
]


def distort(xy: np.ndarray, k: tuple[float, float]) -> np.ndarray:
    """Normalised undistorted camera coordinates (..., 2) -> distorted ones, COLMAP's radial model:
    ``(x, y) * (1 + k1 r^2 + k2 r^4)`` with ``r^2 = x^2 + y^2`` and ``k = (k1, k2)`` (dimensionless)."""
    xy = np.asarray(xy, np.float64)
    r2 = np.sum(xy * xy, axis=-1, keepdims=True)
    return xy * (1.0 + k[0] * r2 + k[1] * r2 * r2)


def undistort(xy_d: np.ndarray, k: tuple[float, float]) -> np.ndarray:
    """Inverse of :func:`distort`: normalised distorted coordinates (..., 2) -> undistorted ones.

    Newton's method on the radius, ``r (1 + k1 r^2 + k2 r^4) = r_d``, from ``r = r_d``: with ``k2 = 0`` the
    function is convex or concave on r > 0, so the iterates approach the root from one side and reach
    machine precision in a handful of steps. Valid where the mapping is monotonic (inside
    :func:`fold_radius`); raises ValueError if the iteration does not converge (points beyond the fold).
    """
    xy_d = np.asarray(xy_d, np.float64)
    k1, k2 = float(k[0]), float(k[1])
    if k1 == 0.0 and k2 == 0.0:
        return xy_d.copy()
    rd = np.sqrt(np.sum(xy_d * xy_d, axis=-1, keepdims=True))
    r = rd.copy()
    for _ in range(50):
        s = r * r
        step = (r * (1.0 + k1 * s + k2 * s * s) - rd) / (1.0 + 3.0 * k1 * s + 5.0 * k2 * s * s)
        r = r - step
        if not np.all(np.abs(step) <= 1e-14 * (1.0 + rd)):
            continue
        s = r * r
        return xy_d / (1.0 + k1 * s + k2 * s * s)
    raise ValueError(f"undistort: no convergence for k = ({k1:g}, {k2:g}): points beyond the mapping's fold")


def fold_radius(k: tuple[float, float]) -> tuple[float, float]:
    """Where the radial mapping ``r -> r (1 + k1 r^2 + k2 r^4)`` stops increasing: ``(r, r_d)``, the
    undistorted and distorted normalised radii of the fold (``(inf, inf)`` when it never folds)."""
    k1, k2 = float(k[0]), float(k[1])
    # d r_d / d r = 1 + 3 k1 s + 5 k2 s^2 with s = r^2: its smallest positive root, if any.
    if k2 == 0.0:
        roots = [-1.0 / (3.0 * k1)] if k1 < 0.0 else []
    else:
        disc = 9.0 * k1 * k1 - 20.0 * k2
        roots = [] if disc < 0 else [(-3.0 * k1 + sgn * np.sqrt(disc)) / (10.0 * k2) for sgn in (-1.0, 1.0)]
    roots = [s for s in roots if s > 0]
    if not roots:
        return float("inf"), float("inf")
    s = min(roots)
    return float(np.sqrt(s)), float(np.sqrt(s) * (1.0 + k1 * s + k2 * s * s))


#: The image corners must lie within this fraction of the fold's distorted radius (see ``Intrinsics``).
FOLD_MARGIN = 0.9


@dataclass(frozen=True)
class Intrinsics:
    """Camera intrinsics in pixels: fx, fy, cx, cy (COLMAP pixel convention) and radial distortion k1, k2
    (COLMAP's, on normalised coordinates; both 0 = pinhole). In COLMAP terms: PINHOLE, SIMPLE_RADIAL or
    OPENCV with p1 = p2 = 0 (see ``edgeagent.sim.colmap_text.colmap_camera``).

    Raises ValueError when the distortion is not monotonic out to the image corners: the corners' distorted
    radius must stay below ``FOLD_MARGIN`` of the fold's (for a 68-degree lens at 16:9, k1 >= -0.2).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0

    def __post_init__(self) -> None:
        if self.distorted:
            _, rd_fold = fold_radius(self.dist)
            if self.corner_radius > FOLD_MARGIN * rd_fold:
                raise ValueError(
                    f"radial distortion k1={self.k1:g}, k2={self.k2:g} folds back inside the image: the corners "
                    f"are at normalised radius {self.corner_radius:.3f}, the mapping stops increasing at "
                    f"{rd_fold:.3f} (allowed: up to {FOLD_MARGIN:g} of that)"
                )

    @classmethod
    def from_hfov(cls, width: int, height: int, hfov_deg: float, k1: float = 0.0, k2: float = 0.0) -> Intrinsics:
        """Square pixels, principal point at the image centre, horizontal field of view ``hfov_deg`` of the
        pinhole part (degrees)."""
        f = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
        return cls(width, height, float(f), float(f), width / 2.0, height / 2.0, float(k1), float(k2))

    @property
    def K(self) -> np.ndarray:
        """``(3, 3)`` calibration matrix of the pinhole part (pixels)."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], dtype=np.float64)

    @property
    def dist(self) -> tuple[float, float]:
        """Radial coefficients ``(k1, k2)``."""
        return (self.k1, self.k2)

    @property
    def distorted(self) -> bool:
        return self.k1 != 0.0 or self.k2 != 0.0

    @property
    def corner_radius(self) -> float:
        """Largest normalised distorted radius in the image (at a corner, pixel edges)."""
        du = max(abs(self.cx), abs(self.width - self.cx)) / self.fx
        dv = max(abs(self.cy), abs(self.height - self.cy)) / self.fy
        return float(np.hypot(du, dv))

    def scaled(self, width: int, height: int) -> Intrinsics:
        """The same camera for the image resized to ``width`` x ``height`` pixels (distortion unchanged:
        it acts on normalised coordinates)."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(
            width, height, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy, self.k1, self.k2
        )

    def backproject(self, u: np.ndarray, v: np.ndarray, z: np.ndarray | float) -> np.ndarray:
        """Camera-frame points (..., 3), metres, of pixels ``(u, v)`` (COLMAP convention: (0.5, 0.5) is the
        top-left pixel's centre) at z-depth ``z`` (metres, along the camera axis): the true (undistorted)
        ray through the pixel, scaled to ``Z = z``. Arrays broadcast; a pinhole keeps the input dtype."""
        if self.distorted:
            u = np.asarray(u, np.float64)
            v = np.asarray(v, np.float64)
            xd = np.stack(np.broadcast_arrays((u - self.cx) / self.fx, (v - self.cy) / self.fy), axis=-1)
            xy = undistort(xd, self.dist)
            x, y = xy[..., 0], xy[..., 1]
        else:
            x = (np.asarray(u) - self.cx) / self.fx
            y = (np.asarray(v) - self.cy) / self.fy
        x, y, z = np.broadcast_arrays(x, y, z)
        return np.stack([x * z, y * z, z], axis=-1)

    def project(self, x_cam: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) (COLMAP convention) of camera-frame points (..., 3); NaN behind the camera and,
        with distortion, beyond the fold (where the polynomial would map far points back into the image)."""
        x_cam = np.asarray(x_cam, np.float64)
        z = x_cam[..., 2:3]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = np.where(z > 0, x_cam[..., :2] / z, np.nan)
        if self.distorted:
            r_fold, _ = fold_radius(self.dist)
            xy = np.where(np.sum(xy * xy, axis=-1, keepdims=True) < r_fold * r_fold, xy, np.nan)
            xy = distort(xy, self.dist)
        return xy * [self.fx, self.fy] + [self.cx, self.cy]


@dataclass(frozen=True)
class Pose:
    """World-to-camera rigid transform: ``x_cam = R @ x_world + t`` (site frame metres -> camera metres)."""

    R: np.ndarray
    t: np.ndarray

    @classmethod
    def from_centre(cls, R: np.ndarray, centre: np.ndarray) -> Pose:
        R = np.asarray(R, np.float64)
        return cls(R, -R @ np.asarray(centre, np.float64))

    @property
    def centre(self) -> np.ndarray:
        return -self.R.T @ self.t

    @property
    def matrix(self) -> np.ndarray:
        """``(3, 4)`` cam_from_world."""
        return np.hstack([self.R, self.t[:, None]])


def yaw_pitch_rotation(yaw_deg: float, pitch_deg: float, roll_deg: float = 0.0) -> np.ndarray:
    """cam_from_world rotation of a camera whose optical axis has azimuth ``yaw`` (deg, counter-clockwise
    from +x) and elevation ``pitch`` (deg, negative = looking down), rolled by ``roll`` about the axis."""
    yaw, pitch, roll = np.radians([yaw_deg, pitch_deg, roll_deg])
    fwd = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])
    right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    down = np.cross(fwd, right)
    c, s = np.cos(roll), np.sin(roll)
    r2, d2 = c * right + s * down, -s * right + c * down
    return np.stack([r2, d2, fwd])


def look_at(centre: np.ndarray, target: np.ndarray, roll_deg: float = 0.0) -> np.ndarray:
    """cam_from_world rotation of a camera at ``centre`` looking at ``target`` (site frame, metres)."""
    d = np.asarray(target, np.float64) - np.asarray(centre, np.float64)
    if np.hypot(d[0], d[1]) < 1e-9:
        # Straight down: keep image "up" towards +y.
        return np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    yaw = np.degrees(np.arctan2(d[1], d[0]))
    pitch = np.degrees(np.arctan2(d[2], np.hypot(d[0], d[1])))
    return yaw_pitch_rotation(yaw, pitch, roll_deg)


@dataclass(frozen=True)
class Lighting:
    """Physical light of one view (``sim generate --conditions``), in lux: the sun's direct-normal
    illuminance ``sun_lx`` from unit direction ``sun_dir`` (site frame, towards the sun; cast shadows), the
    sky's horizontal illuminance ``sky_lx`` (isotropic sky: a face of normal n receives sky_lx (1 + n_z) / 2),
    and point lamps ``lamps`` ((x, y, z) metres, candela; inverse-square falloff, shadowed). A rendered value
    is then albedo x illuminance (lux-equivalent radiance); the sky where nothing is hit shows ``sky_lx``
    (clear: the blue gradient, ``overcast``: flat grey)."""

    sun_dir: tuple[float, float, float]
    sun_lx: float
    sky_lx: float
    lamps: tuple[tuple[tuple[float, float, float], float], ...] = ()
    overcast: bool = False


@dataclass(frozen=True)
class RenderResult:
    """One rendered view: ``rgb`` (H, W, 3) float32 in [0, 1] before sensor effects, ``depth`` (H, W)
    float32 z-depth metres (0 = nothing hit), ``box`` (H, W) int32 box index (-1 = nothing hit)."""

    rgb: np.ndarray
    depth: np.ndarray
    box: np.ndarray


class Renderer:
    """Renders the site at one construction stage. Build once per stage; ``render`` is thread-safe."""

    def __init__(self, site: Site, stage: int, bank: TextureBank, sun_dir: np.ndarray, shadows: bool = True):
        import open3d as o3d

        self.site = site
        self.stage = stage
        self.bank = bank
        self.sun = np.asarray(sun_dir, np.float64) / np.linalg.norm(sun_dir)
        self.shadows = shadows
        verts, tris, owner = site.mesh(stage)
        self._owner = owner
        self._mat, self._tint, self._key = site.material_table()
        self._o3c = o3d.core
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(tris))
        # Per-intrinsics ray grids; a dict (not one slot) because survey and camera views render concurrently.
        self._grids: dict[Intrinsics, tuple[np.ndarray, np.ndarray]] = {}

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cast rays (N, 3): ``t`` along each (unnormalised) direction (inf = miss), box index, face normal."""
        rays = np.concatenate([origins, dirs], axis=1).astype(np.float32)
        r = self.scene.cast_rays(self._o3c.Tensor(rays))
        t = r["t_hit"].numpy()
        prim = r["primitive_ids"].numpy()
        hit = np.isfinite(t)
        box = np.full(t.shape, -1, np.int32)
        box[hit] = self._owner[prim[hit]]
        return t, box, r["primitive_normals"].numpy()

    def shade(
        self, points: np.ndarray, normals: np.ndarray, box: np.ndarray, footprint: np.ndarray, shadows: bool | None = None,
        lighting: Lighting | None = None,
    ) -> np.ndarray:
        """Lambert-shaded display RGB (N, 3) of surface points (site frame) with face normals facing the viewer.

        ``footprint`` (N,) metres per sample; ``shadows``: cast sun shadows (default: the renderer's setting).
        With ``lighting`` the light is that :class:`Lighting`'s (values in lux-equivalent, not display RGB).
        """
        points = np.asarray(points, np.float32)
        normals = np.asarray(normals, np.float32)
        footprint = np.asarray(footprint, np.float32)
        col = albedo(
            self.bank, self._mat[box], self._tint[box], self._key[box], points, normals, footprint, SITE_HALF
        )
        if lighting is not None:
            return col * self._light(points, normals, lighting)[:, None]
        ndl = np.clip(normals @ self.sun.astype(np.float32), 0.0, None)
        if (self.shadows if shadows is None else shadows) and points.shape[0]:
            lit = ndl > 0
            idx = np.nonzero(lit)[0]
            o = points[idx] + normals[idx] * 0.01
            rays = np.concatenate([o, np.broadcast_to(self.sun.astype(np.float32), o.shape)], axis=1)
            occ = self.scene.test_occlusions(self._o3c.Tensor(rays)).numpy()
            ndl[idx[occ]] = 0.0
        light = 0.30 + 0.12 * normals[:, 2] + 0.85 * ndl
        return col * light[:, None]

    def _visible(self, points: np.ndarray, normals: np.ndarray, idx: np.ndarray, dirs: np.ndarray, tfar: float) -> np.ndarray:
        """Whether the segments from surface points ``idx`` (nudged off the face) along ``dirs`` (N, 3,
        unnormalised, up to parameter ``tfar``) are free of the scene."""
        o = points[idx] + normals[idx] * np.float32(0.01)
        rays = np.concatenate([o, dirs.astype(np.float32)], axis=1)
        return ~self.scene.test_occlusions(self._o3c.Tensor(rays), tfar=float(tfar)).numpy()

    def _light(self, points: np.ndarray, normals: np.ndarray, lighting: Lighting) -> np.ndarray:
        """Illuminance (lux, N) of each surface point under ``lighting``: sky, shadowed sun and lamps."""
        light = np.float32(lighting.sky_lx) * (np.float32(0.5) + np.float32(0.5) * normals[:, 2])
        if lighting.sun_lx > 0.0 and points.shape[0]:
            sun = np.asarray(lighting.sun_dir, np.float32)
            ndl = np.clip(normals @ sun, 0.0, None)
            idx = np.nonzero(ndl > 0)[0]
            vis = self._visible(points, normals, idx, np.broadcast_to(sun, (len(idx), 3)), np.inf)
            light[idx] += np.float32(lighting.sun_lx) * ndl[idx] * vis
        for pos, cd in lighting.lamps:
            vec = np.asarray(pos, np.float32) - points
            d2 = np.maximum(np.einsum("ij,ij->i", vec, vec), np.float32(1.0))
            ndl = np.einsum("ij,ij->i", normals, vec) / np.sqrt(d2)
            idx = np.nonzero(ndl > 0)[0]
            if idx.size:
                vis = self._visible(points, normals, idx, vec[idx], 0.999)
                light[idx] += np.float32(cd) * ndl[idx] / d2[idx] * vis
        return light

    def _grid(self, K: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
        """Camera-frame ray directions (z = 1) through every pixel centre, undistorted, and their lengths
        (cached)."""
        grid = self._grids.get(K)
        if grid is None:
            u = np.arange(K.width, dtype=np.float32) + np.float32(0.5)
            v = np.arange(K.height, dtype=np.float32) + np.float32(0.5)
            d = K.backproject(u[None, :], v[:, None], np.float32(1.0)).astype(np.float32).reshape(-1, 3)
            grid = (d, np.linalg.norm(d, axis=1))
            self._grids[K] = grid
        return grid

    def render(
        self, K: Intrinsics, pose: Pose, on_hits: Callable[..., None] | None = None, lighting: Lighting | None = None
    ) -> RenderResult:
        """Render one pinhole view (see module docstring for conventions); ``lighting``: see :class:`Lighting`
        (default: the seeded sun and sky in display RGB).

        ``on_hits(points, normals, box)``, if given, receives the site-frame hit points (N, 3), the hit
        faces' normals turned towards the camera (N, 3) and the hit box indices (N,).
        """
        w, h = K.width, K.height
        d_cam, d_len = self._grid(K)
        dirs = d_cam @ pose.R.astype(np.float32)  # world directions; z-depth = t because d_cam.z = 1
        centre = pose.centre.astype(np.float32)
        t, box, nrm = self.cast(np.broadcast_to(centre, dirs.shape), dirs)
        hit = np.isfinite(t)
        depth = np.where(hit, t, np.float32(0.0)).astype(np.float32)
        idx = np.nonzero(hit)[0]
        dh, th, lh = dirs[idx], t[idx], d_len[idx]
        n = nrm[idx]
        ndot = np.einsum("ij,ij->i", n, dh)
        n *= -np.sign(ndot + np.float32(1e-12))[:, None]
        pts = dh * th[:, None]
        pts += centre
        cos = np.abs(ndot) / lh
        # Pixel footprint on the surface (m/px): geometric mean of the two axes of the oblique ellipse.
        fp = (th * lh) / np.float32(K.fx) / np.sqrt(np.maximum(cos, np.float32(0.15)))
        rgb = np.empty((w * h, 3), np.float32)
        rgb[idx] = self.shade(pts, n, box[idx], fp, lighting=lighting)
        if on_hits is not None:
            on_hits(pts, n, box[idx])
        miss = np.nonzero(~hit)[0]
        if miss.size:
            el = dirs[miss, 2] / d_len[miss]
            tt = np.clip(el, 0, 1)[:, None]
            rgb[miss] = np.array([0.85, 0.88, 0.92], np.float32) * (1 - tt) + np.array([0.45, 0.62, 0.88], np.float32) * tt
            if lighting is not None:
                if lighting.overcast:
                    rgb[miss] = np.float32(0.88)
                rgb[miss] *= np.float32(lighting.sky_lx)
        return RenderResult(rgb.reshape(h, w, 3), depth.reshape(h, w), box.reshape(h, w))
