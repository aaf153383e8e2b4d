"""Ray-cast renderer for the synthetic site (open3d ``RaycastingScene``, CPU, headless).

Cameras are pinhole in COLMAP's convention: ``u = fx * x / z + cx`` with (0.5, 0.5) the centre of the
top-left pixel, camera axes x right, y down, z forward, pose ``x_cam = R @ x_world + t``. The depth map is
the z-depth (metres) of the ray through each pixel centre, 0 where nothing was hit (sky).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from edgeagent.sim.scene import SITE_HALF, Site
from edgeagent.sim.textures import TextureBank, albedo

__all__ = ["Intrinsics", "Pose", "RenderResult", "Renderer", "look_at", "yaw_pitch_rotation"]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels (COLMAP PINHOLE: fx, fy, cx, cy)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_hfov(cls, width: int, height: int, hfov_deg: float) -> Intrinsics:
        f = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
        return cls(width, height, float(f), float(f), width / 2.0, height / 2.0)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], dtype=np.float64)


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
        self, points: np.ndarray, normals: np.ndarray, box: np.ndarray, footprint: np.ndarray, shadows: bool | None = None
    ) -> np.ndarray:
        """Lambert-shaded display RGB (N, 3) of surface points (site frame) with face normals facing the viewer.

        ``footprint`` (N,) metres per sample; ``shadows``: cast sun shadows (default: the renderer's setting).
        """
        points = np.asarray(points, np.float32)
        normals = np.asarray(normals, np.float32)
        footprint = np.asarray(footprint, np.float32)
        col = albedo(
            self.bank, self._mat[box], self._tint[box], self._key[box], points, normals, footprint, SITE_HALF
        )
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

    def _grid(self, K: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
        """Camera-frame ray directions (z = 1) through every pixel centre, and their lengths (cached)."""
        grid = self._grids.get(K)
        if grid is None:
            u = (np.arange(K.width, dtype=np.float32) + 0.5 - K.cx) / K.fx
            v = (np.arange(K.height, dtype=np.float32) + 0.5 - K.cy) / K.fy
            d = np.empty((K.height, K.width, 3), np.float32)
            d[..., 0] = u[None, :]
            d[..., 1] = v[:, None]
            d[..., 2] = 1.0
            d = d.reshape(-1, 3)
            grid = (d, np.linalg.norm(d, axis=1))
            self._grids[K] = grid
        return grid

    def render(self, K: Intrinsics, pose: Pose, on_hits: Callable[..., None] | None = None) -> RenderResult:
        """Render one pinhole view (see module docstring for conventions).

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
        rgb[idx] = self.shade(pts, n, box[idx], fp)
        if on_hits is not None:
            on_hits(pts, n, box[idx])
        miss = np.nonzero(~hit)[0]
        if miss.size:
            el = dirs[miss, 2] / d_len[miss]
            tt = np.clip(el, 0, 1)[:, None]
            rgb[miss] = np.array([0.85, 0.88, 0.92], np.float32) * (1 - tt) + np.array([0.45, 0.62, 0.88], np.float32) * tt
        return RenderResult(rgb.reshape(h, w, 3), depth.reshape(h, w), box.reshape(h, w))
