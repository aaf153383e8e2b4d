"""The site model's voxel grid and ray carving: pure functions, numpy in, numpy out (site frame, metres).

A :class:`Grid` is an axis-aligned box of cubic voxels over the site's area of interest (x, y from the AOI,
z from a configured range). A voxel is named by its flat index ``(i * ny + j) * nz + k`` (int64), where
``(i, j, k)`` counts voxels from the box's minimum corner. :func:`free_voxels` walks the rays from a camera
centre to the points it saw and returns the voxels each ray crossed *before* its hit, which is the free-space
evidence of the frame. :func:`seen_through` asks the same question the other way round, for given voxels:
does the frame's depth lie beyond them along their line of sight (the projective test of depth-map fusion)?
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edgeagent.config import MAX_SITEMODEL_INDEX_BYTES, SITEMODEL_INDEX_BYTES_PER_VOXEL, voxel_grid_shape
from edgeagent.errors import SiteModelError

__all__ = ["Grid", "free_voxels", "hit_voxels", "hit_voxels_counted", "seen_through"]


@dataclass(frozen=True)
class Grid:
    """A voxel box in the site frame: minimum corner ``origin`` (m), cubic voxels of ``voxel_m``, ``shape`` (nx, ny, nz)."""

    origin: tuple[float, float, float]
    voxel_m: float
    shape: tuple[int, int, int]

    @classmethod
    def from_aoi(cls, aoi: tuple[float, ...], z_min: float, z_max: float, voxel_m: float) -> Grid:
        """The grid over ``aoi`` = ``[xmin, ymin, xmax, ymax]`` (m) and heights ``[z_min, z_max]`` (m), its lowest
        layer moved down by up to half a voxel so that z = 0 is the middle of a layer."""
        if len(aoi) != 4:
            raise SiteModelError(f"site.aoi: the site model needs an area of interest [xmin, ymin, xmax, ymax], got {list(aoi)}")
        if not (math.isfinite(voxel_m) and voxel_m > 0):
            raise SiteModelError(f"sitemodel.voxel_m: {voxel_m!r} is not a finite size > 0 (m)")
        x0, y0, x1, y1 = (float(v) for v in aoi)
        if not (x1 > x0 and y1 > y0 and z_max > z_min):
            raise SiteModelError(f"site model box: aoi {list(aoi)} with z [{z_min}, {z_max}] is empty")
        # The z layers are centred on z = 0 (the site's ground datum): flat ground falls inside one layer, not on
        # the boundary of two, where depth noise would split it and grazing rays would carve it.
        z0, shape = voxel_grid_shape(aoi, z_min, z_max, voxel_m)
        grid = cls((x0, y0, z0), float(voxel_m), shape)
        grid.check_size()
        return grid

    def check_size(self, where: str = "sitemodel.voxel_m") -> None:
        """SiteModelError when the dense arrays (index, first-crossed times) of this box would exceed the documented limit (before any
        allocation: a config that skipped validation, or a stored grid)."""
        need = self.n_voxels * SITEMODEL_INDEX_BYTES_PER_VOXEL
        if need > MAX_SITEMODEL_INDEX_BYTES:
            raise SiteModelError(f"{where}: a grid of {self.shape[0]} x {self.shape[1]} x {self.shape[2]} voxels of "
                                 f"{self.voxel_m:g} m needs {need / 2**20:,.0f} MiB for its dense arrays (limit "
                                 f"{MAX_SITEMODEL_INDEX_BYTES / 2**20:.0f} MiB)")

    @property
    def n_voxels(self) -> int:
        nx, ny, nz = self.shape
        return nx * ny * nz

    @property
    def lo(self) -> np.ndarray:
        """Minimum corner (3,) m."""
        return np.asarray(self.origin, np.float64)

    @property
    def hi(self) -> np.ndarray:
        """Maximum corner (3,) m."""
        return self.lo + np.asarray(self.shape, np.float64) * self.voxel_m

    def ijk(self, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Voxel coordinates (N,3) int64 of site-frame points (N,3) m, and which are inside the box (N,) bool."""
        q = np.floor((np.asarray(xyz, np.float64).reshape(-1, 3) - self.lo) / self.voxel_m).astype(np.int64)
        inside = np.all((q >= 0) & (q < np.asarray(self.shape)), axis=1)
        return q, inside

    def flat(self, ijk: np.ndarray) -> np.ndarray:
        """Flat int64 voxel indices of voxel coordinates (N,3)."""
        _, ny, nz = self.shape
        ijk = np.asarray(ijk, np.int64).reshape(-1, 3)
        return (ijk[:, 0] * ny + ijk[:, 1]) * nz + ijk[:, 2]

    def unflat(self, flat: np.ndarray) -> np.ndarray:
        """Voxel coordinates (N,3) int64 of flat indices."""
        _, ny, nz = self.shape
        flat = np.asarray(flat, np.int64)
        return np.stack([flat // (ny * nz), (flat // nz) % ny, flat % nz], axis=1)

    def centres(self, flat: np.ndarray) -> np.ndarray:
        """Site-frame centres (N,3) m of flat voxel indices."""
        return self.lo + (self.unflat(flat) + 0.5) * self.voxel_m

    def to_json(self) -> dict[str, object]:
        return {"origin": list(self.origin), "voxel_m": self.voxel_m, "shape": list(self.shape)}

    @classmethod
    def from_json(cls, d: dict[str, object]) -> Grid:
        return cls(tuple(float(v) for v in d["origin"]), float(d["voxel_m"]), tuple(int(v) for v in d["shape"]))  # type: ignore[arg-type]


def hit_voxels(grid: Grid, xyz: np.ndarray, weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The voxels holding points: unique flat indices (M,) and the summed point weight in each (M,) (1 per point
    when ``weights`` is None). Points outside the box are ignored."""
    keys, summed, _ = hit_voxels_counted(grid, xyz, weights)
    return keys, summed


def hit_voxels_counted(grid: Grid, xyz: np.ndarray,
                       weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`hit_voxels` with, third, the number of points in each voxel (M,) float64 (its summed weight too
    when ``weights`` is None)."""
    q, inside = grid.ijk(xyz)
    flat = grid.flat(q[inside])
    keys, inv = np.unique(flat, return_inverse=True)
    count = np.bincount(inv, minlength=len(keys)).astype(np.float64)
    if weights is None:
        return keys, count, count
    w = np.asarray(weights, np.float64).reshape(-1)[inside]
    return keys, np.bincount(inv, weights=w, minlength=len(keys)).astype(np.float64), count


def free_voxels(
    grid: Grid,
    centre: np.ndarray,
    targets: np.ndarray,
    *,
    margin_m: float,
    margin_rel: float = 0.0,
    step_frac: float = 0.5,
    z_top: float | None = None,
    z_bottom: float | None = None,
    unique: bool = True,
) -> np.ndarray:
    """Flat indices (unique, int64) of the voxels crossed by the rays from ``centre`` (3,) to each of ``targets``
    (N,3), site frame, m, stopping ``margin_m + margin_rel * range`` short of the target (the depth noise
    of the hit: a ray must not carve the surface it ends on). Each ray is clipped to the box and sampled every
    ``step_frac`` voxels; a voxel a ray only grazes at a corner may be missed, which errs on the side of
    keeping geometry. ``z_top`` (m) lowers the box's top for the walk (nothing above it can be carved: the
    highest voxel that ever held a point); ``z_bottom`` (m) raises its bottom likewise (the walk above a
    ``z_top``); ``unique=False`` returns one index per sample, repeats included."""
    c = np.asarray(centre, np.float64).reshape(3)
    t = np.asarray(targets, np.float64).reshape(-1, 3)
    if len(t) == 0:
        return np.zeros(0, np.int64)
    d = t - c
    rng = np.linalg.norm(d, axis=1)
    ok = rng > 1e-9
    d, rng = d[ok], rng[ok]
    u = d / rng[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / u
        hi = grid.hi.copy()
        lo = grid.lo.copy()
        if z_top is not None:
            hi[2] = min(hi[2], max(float(z_top), grid.lo[2]))
        if z_bottom is not None:
            lo[2] = min(max(lo[2], float(z_bottom)), hi[2])
        t1 = (lo - c) * inv
        t2 = (hi - c) * inv
    tmin = np.nanmax(np.where(np.isnan(t1), -np.inf, np.minimum(t1, t2)), axis=1)
    tmax = np.nanmin(np.where(np.isnan(t1), np.inf, np.maximum(t1, t2)), axis=1)
    start = np.maximum(tmin, 0.0)
    end = np.minimum(tmax, rng - margin_m - margin_rel * rng)
    step = grid.voxel_m * step_frac
    n = np.where(end > start, np.ceil((end - start) / step), 0).astype(np.int64)
    total = int(n.sum())
    if total == 0:
        return np.zeros(0, np.int64)
    # In voxel units and float32 from here, one axis at a time (1-D arrays, no (N, 3) temporaries): the walk's
    # positions need millimetres, not more, and this is most of a fuse's time.
    ray = np.repeat(np.arange(len(n), dtype=np.int32), n)
    k = np.arange(total, dtype=np.int32) - np.repeat((np.cumsum(n) - n).astype(np.int32), n)
    iv = 1.0 / grid.voxel_m
    s = np.minimum((start * iv).astype(np.float32)[ray] + (k.astype(np.float32) + np.float32(0.5)) * np.float32(step_frac),
                   (end * iv).astype(np.float32)[ray])
    cv = ((c - grid.lo) * iv).astype(np.float32)
    uf = u.astype(np.float32)
    flat = np.zeros(total, np.int64)
    inside = np.ones(total, bool)
    for axis, size in enumerate(grid.shape):
        q = np.floor(cv[axis] + uf[:, axis][ray] * s).astype(np.int64)
        inside &= (q >= 0) & (q < size)
        flat = flat * size + q
    flat = flat[inside]
    return np.unique(flat) if unique else flat


#: :func:`seen_through` projects onto the tangent plane of the cloud's mean direction; points and voxels more
#: than this far (rad) off that direction are left out (a camera's field of view is well inside it).
_MAX_OFF_AXIS_RAD = math.radians(80.0)


def seen_through(
    centre: np.ndarray,
    points: np.ndarray,
    queries: np.ndarray,
    *,
    spacings: float,
    max_cell_rad: float | None = None,
    max_cell_m: float | None = None,
    margin_m: float,
    margin_rel: float = 0.0,
    min_points: int = 3,
    depth_ok: np.ndarray | None = None,
) -> np.ndarray:
    """Which of ``queries`` (M,3) the frame shows empty: its points ``points`` (N,3), seen from ``centre`` (3,),
    lie beyond them along their line of sight (site frame, m; bool (M,)).

    The frame's points are binned by direction into square cells (a gnomonic projection about their mean
    direction: a virtual camera at ``centre``) ``spacings`` times the points' mean angular spacing wide (their
    extent over their number), at most ``max_cell_rad``, or ``max_cell_m`` wide at the points' median range (not
    under ``max_cell_m / 2``: one of the two); a cell holding at least ``min_points`` points, one
    of them or more with ``depth_ok`` (default all), is a *depth sample* at the range of its **nearest**
    point. A query whose direction falls into such a cell is seen through when its range is short of that
    depth by ``margin_m + margin_rel * depth`` (the depth noise, as :func:`free_voxels` stops short of its
    hits). Any point nearer in the cell, a flying pixel or the edge of something standing,
    vetoes it; a cell without enough points (a sparse cloud, a hole in the depth) says nothing. Unlike the
    ray walk, which samples rays to the points, every query in view gets its answer."""
    c = np.asarray(centre, np.float64).reshape(3)
    d = np.asarray(points, np.float64).reshape(-1, 3) - c
    dq = np.asarray(queries, np.float64).reshape(-1, 3) - c
    out = np.zeros(len(dq), bool)
    if (max_cell_rad is None) == (max_cell_m is None):
        raise ValueError("seen_through: give exactly one of max_cell_rad, max_cell_m")
    cap = max_cell_m if max_cell_rad is None else max_cell_rad
    if len(d) < max(min_points, 1) or len(dq) == 0 or not (spacings > 0 and cap > 0):
        return out
    r = np.sqrt(np.einsum("ij,ij->i", d, d))
    keep = r > 1e-9
    if not keep.all():
        d, r = d[keep], r[keep]
    ok = np.ones(len(r), bool) if depth_ok is None else np.asarray(depth_ok, bool).reshape(-1)[keep]
    if max_cell_rad is None:
        max_cell_rad = max_cell_m / max(float(np.median(r)), 0.5 * max_cell_m)
    axis = np.einsum("i,ij->j", 1.0 / r, d)  # the sum of the points' unit directions (einsum: no BLAS threads)
    norm = float(np.linalg.norm(axis))
    if norm < 1e-6 * len(r):
        return out
    axis /= norm
    helper = np.array([0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    basis = np.stack([axis, e1, np.cross(axis, e1)], axis=1)  # columns: the virtual camera's axis, x, y
    cos_max = math.cos(_MAX_OFF_AXIS_RAD)

    def tangent(v: np.ndarray, rng: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Gnomonic coordinates (x, y) of the directions ``v`` in front, and which those are."""
        zxy = np.einsum("ij,jk->ik", v, basis)  # not v @ basis: a BLAS call spins its threads for a 3x3
        front = np.flatnonzero(zxy[:, 0] > cos_max * rng)
        zxy = zxy[front]
        return zxy[:, 1] / zxy[:, 0], zxy[:, 2] / zxy[:, 0], front

    tx, ty, pfront = tangent(d, r)
    r, ok = r[pfront], ok[pfront]
    if len(r) < max(min_points, 1):
        return out
    # The points' mean spacing on the tangent plane: the extent they cover (the 1st to 99th percentile box: a
    # few stray points do not widen it) over their number. Holes (sky, no depth) overstate it, which only
    # puts more points in a cell.
    ext = np.diff(np.percentile(np.stack([tx, ty], axis=1), [1.0, 99.0], axis=0), axis=0).reshape(2)
    spacing = math.sqrt(max(float(ext[0] * ext[1]), 0.0) / len(r))
    cell = min(spacings * spacing, max_cell_rad)
    if not cell > 0:
        return out
    ix = np.floor(tx / cell).astype(np.int64)
    iy = np.floor(ty / cell).astype(np.int64)
    x0, y0 = int(ix.min()), int(iy.min())
    nx, ny = int(ix.max()) - x0 + 1, int(iy.max()) - y0 + 1
    # Cells as one dense image over the points' extent (a depth map at the cell size), or, when stray points
    # spread it too wide, as sorted keys.
    dense = nx * ny <= max(4 * len(r), 1 << 20)
    pk = (ix - x0) * ny + (iy - y0) if dense else (ix << 32) + (iy & 0xFFFFFFFF)
    order = np.argsort(pk)
    pk, r, ok = pk[order], r[order], ok[order]
    start = np.flatnonzero(np.concatenate([[True], pk[1:] != pk[:-1]]))
    keys, count = pk[start], np.diff(np.append(start, len(pk)))
    depth = np.minimum.reduceat(r, start)
    sample = (count >= min_points) & (np.add.reduceat(ok.astype(np.int64), start) > 0)
    keys, depth = keys[sample], depth[sample]
    if len(keys) == 0:
        return out
    rq = np.sqrt(np.einsum("ij,ij->i", dq, dq))
    qx, qy, qfront = tangent(dq, rq)
    jx = np.floor(qx / cell).astype(np.int64)
    jy = np.floor(qy / cell).astype(np.int64)
    if dense:
        img = np.full(nx * ny, np.inf)
        img[keys] = depth
        jx -= x0
        jy -= y0
        inside = np.flatnonzero((jx >= 0) & (jx < nx) & (jy >= 0) & (jy < ny))
        dep = img[jx[inside] * ny + jy[inside]]
        sampled = np.isfinite(dep)  # a cell without a depth sample says nothing
        at, dep = qfront[inside[sampled]], dep[sampled]
    else:
        qk = (jx << 32) + (jy & 0xFFFFFFFF)
        pos = np.minimum(np.searchsorted(keys, qk), len(keys) - 1)
        hit = keys[pos] == qk
        at, dep = qfront[hit], depth[pos[hit]]
    out[at] = rq[at] <= dep - margin_m - margin_rel * dep
    return out
