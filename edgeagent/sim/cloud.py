"""Dense ground-truth cloud: the box faces the crane cameras see, sampled on a regular grid, written as PLY.

Every surface of the site is an axis-aligned box face, so the cloud is sampled exactly on the faces
(no mesh sampling noise). A face is sampled where a crane-camera frame saw it: the renders mark
:data:`TILE_M` tiles of each face they hit (:class:`Coverage`), one tile of margin is added, and only those
tiles are sampled, at ``spacing`` metres (1.4 cm gives at least one point per 2 cm^2). Surfaces no crane
camera ever sees (the far side of a wall, the ground behind the site office) never enter a registration
metric, and leaving them out keeps the cloud a few times smaller. Parts of a face that another box of
the same stage touches or crosses are left out too.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edgeagent.errors import SimError
from edgeagent.plyio import read_ply_fields
from edgeagent.sim.scene import SITE_HALF, Site

__all__ = ["TILE_M", "Face", "box_faces", "Coverage", "write_stage_clouds", "read_ply", "write_mesh_ply"]

#: Edge of a coverage tile on a face, metres.
TILE_M = 0.25
_EPS = 1e-3


@dataclass(frozen=True)
class Face:
    """One face of box ``box``: the plane ``x[axis] = c`` with outward normal ``+axis`` (``side`` 1) or
    ``-axis`` (0), spanning ``[u0, u1] x [v0, v1]`` along axes ``ua`` and ``va`` (site frame, metres)."""

    box: int
    axis: int
    side: int
    c: float
    ua: int
    va: int
    u0: float
    u1: float
    v0: float
    v1: float

    @property
    def normal(self) -> np.ndarray:
        n = np.zeros(3, np.float32)
        n[self.axis] = 1.0 if self.side else -1.0
        return n

    def grid(self, step: float) -> tuple[np.ndarray, np.ndarray]:
        """Cell centres along u and v, at most ``step`` metres apart, covering the face."""
        nu = max(1, int(np.ceil((self.u1 - self.u0) / step - 1e-9)))
        nv = max(1, int(np.ceil((self.v1 - self.v0) / step - 1e-9)))
        us = self.u0 + (np.arange(nu) + 0.5) * ((self.u1 - self.u0) / nu)
        vs = self.v0 + (np.arange(nv) + 0.5) * ((self.v1 - self.v0) / nv)
        return us, vs


def box_faces(site: Site, stages: Iterable[int]) -> list[Face]:
    """The faces of every box present at one of ``stages``; the ground contributes its top face inside
    the site (hoarding) only."""
    stages = list(stages)
    faces = []
    for bi, b in enumerate(site.boxes):
        if not any(b.present(s) for s in stages):
            continue
        lo, hi = np.array(b.lo, float), np.array(b.hi, float)
        ground = b.material == "ground"
        if ground:
            lo[:2], hi[:2] = -np.array(SITE_HALF), np.array(SITE_HALF)
        for axis in range(3):
            ua, va = [a for a in range(3) if a != axis]
            for side in (0, 1):
                if ground and not (axis == 2 and side == 1):
                    continue
                c = hi[axis] if side else lo[axis]
                faces.append(Face(bi, axis, side, float(c), ua, va, lo[ua], hi[ua], lo[va], hi[va]))
    return faces


class Coverage:
    """Which tiles of which faces some view saw. ``mark`` is thread-safe (renders run in threads)."""

    def __init__(self, site: Site, faces: list[Face], tile: float = TILE_M):
        self.faces, self.tile = faces, float(tile)
        self._lookup = np.full((len(site.boxes), 3, 2), -1, np.int64)
        shape, off = [], [0]
        for fi, f in enumerate(faces):
            self._lookup[f.box, f.axis, f.side] = fi
            us, vs = f.grid(self.tile)
            shape.append((len(us), len(vs)))
            off.append(off[-1] + shape[-1][0] * shape[-1][1])
        self._shape = np.array(shape, np.int64).reshape(-1, 2)
        self._off = np.array(off[:-1], np.int64)
        self._bounds = np.array([[f.u0, f.u1, f.v0, f.v1] for f in faces], float).reshape(-1, 4)
        self._axes = np.array([[f.ua, f.va] for f in faces], np.int64).reshape(-1, 2)
        self._seen = np.zeros(off[-1], bool)
        self._lock = threading.Lock()

    def mark(self, points: np.ndarray, normals: np.ndarray, box: np.ndarray) -> None:
        """Mark the tiles hit by rays: site-frame ``points (N, 3)``, the hit face's ``normals (N, 3)`` facing
        the viewer (so the outward normal of the visible face), the hit ``box (N,)`` indices."""
        if len(points) == 0:
            return
        n = np.asarray(normals)
        axis = np.argmax(np.abs(n), axis=1)
        side = (n[np.arange(len(n)), axis] > 0).astype(np.int64)
        f = self._lookup[np.asarray(box, np.int64), axis, side]
        keep = np.nonzero(f >= 0)[0]
        f = f[keep]
        p = np.asarray(points, np.float64)[keep]
        u = p[np.arange(len(f)), self._axes[f, 0]]
        v = p[np.arange(len(f)), self._axes[f, 1]]
        b = self._bounds[f]
        # Hits beyond the sampled extent (the ground outside the hoarding) are not tiles of any face.
        inside = (u >= b[:, 0] - _EPS) & (u <= b[:, 1] + _EPS) & (v >= b[:, 2] - _EPS) & (v <= b[:, 3] + _EPS)
        f, u, v, b = f[inside], u[inside], v[inside], b[inside]
        nu, nv = self._shape[f, 0], self._shape[f, 1]
        iu = np.clip(((u - b[:, 0]) / (b[:, 1] - b[:, 0]) * nu).astype(np.int64), 0, nu - 1)
        iv = np.clip(((v - b[:, 2]) / (b[:, 3] - b[:, 2]) * nv).astype(np.int64), 0, nv - 1)
        idx = self._off[f] + iu * nv + iv
        with self._lock:
            self._seen[idx] = True

    def tiles(self, fi: int, margin: int = 1) -> np.ndarray:
        """Seen tiles of face ``fi`` as a ``(nu, nv)`` bool grid, grown by ``margin`` tiles."""
        nu, nv = self._shape[fi]
        seen = self._seen[self._off[fi] : self._off[fi] + nu * nv].reshape(nu, nv)
        if margin and seen.any():
            from scipy.ndimage import binary_dilation

            seen = binary_dilation(seen, np.ones((3, 3), bool), iterations=margin)
        return seen

    def seen_fraction(self) -> float:
        """Fraction of all face tiles seen (before the margin)."""
        return float(self._seen.mean()) if self._seen.size else 0.0


def _hidden_rects(site: Site, face: Face, stage: int) -> list[tuple[float, float, float, float]]:
    """Rectangles (u0, u1, v0, v1) of ``face`` that other boxes present at ``stage`` touch or cross."""
    rects = []
    for j, b in enumerate(site.boxes):
        if j == face.box or not b.present(stage):
            continue
        lo, hi = b.lo, b.hi
        if not (lo[face.axis] - _EPS <= face.c <= hi[face.axis] + _EPS):
            continue
        if lo[face.ua] < face.u1 and hi[face.ua] > face.u0 and lo[face.va] < face.v1 and hi[face.va] > face.v0:
            rects.append((lo[face.ua], hi[face.ua], lo[face.va], hi[face.va]))
    return rects


_PLY_DTYPE = np.dtype(
    [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4"),
     ("red", "u1"), ("green", "u1"), ("blue", "u1")]
)  # fmt: skip
_COUNT_WIDTH = 12  # the vertex count is written padded, then patched once the cloud is complete


def _ply_header(n: int, comment: str = "edgeagent sim ground truth, site frame, metres, z up") -> bytes:
    return (
        f"ply\nformat binary_little_endian 1.0\ncomment {comment}\n"
        f"element vertex {n:<{_COUNT_WIDTH}d}\nproperty float x\nproperty float y\nproperty float z\n"
        "property float nx\nproperty float ny\nproperty float nz\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    ).encode("ascii")


def _ply_records(points: np.ndarray, normals: np.ndarray, rgb: np.ndarray) -> bytes:
    rec = np.empty(points.shape[0], dtype=_PLY_DTYPE)
    rec["x"], rec["y"], rec["z"] = points[:, 0], points[:, 1], points[:, 2]
    rec["nx"], rec["ny"], rec["nz"] = normals[:, 0], normals[:, 1], normals[:, 2]
    rec["red"], rec["green"], rec["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    return rec.tobytes()


#: ``colour(points (N, 3), normals (N, 3), box (N,), footprint_m) -> (N, 3) uint8``
Colour = Callable[[np.ndarray, np.ndarray, np.ndarray, float], np.ndarray]


def _face_blocks(site: Site, faces: list[Face], coverage: Coverage, stages: list[int], spacing: float, block: int):
    """Work items ``(face, us, vs, tile rows/cols, per-stage hidden index rectangles, row range)``."""
    for fi, face in enumerate(faces):
        present = [s for s in stages if site.boxes[face.box].present(s)]
        tiles = coverage.tiles(fi)
        if not present or not tiles.any():
            continue
        us, vs = face.grid(spacing)
        tu = np.minimum(((us - face.u0) / (face.u1 - face.u0) * tiles.shape[0]).astype(np.int64), tiles.shape[0] - 1)
        tv = np.minimum(((vs - face.v0) / (face.v1 - face.v0) * tiles.shape[1]).astype(np.int64), tiles.shape[1] - 1)
        rows = np.nonzero(tiles.any(axis=1)[tu])[0]
        if rows.size == 0:
            continue
        hidden = {}
        for s in present:
            hidden[s] = [
                (np.searchsorted(us, r[0] - _EPS), np.searchsorted(us, r[1] + _EPS),
                 np.searchsorted(vs, r[2] - _EPS), np.searchsorted(vs, r[3] + _EPS))
                for r in _hidden_rects(site, face, s)
            ]  # fmt: skip
        step = max(1, block // len(vs))
        for a in range(int(rows[0]), int(rows[-1]) + 1, step):
            yield face, us, vs, tiles, tu, tv, hidden, a, min(a + step, int(rows[-1]) + 1)


def _sample_block(item, colour: Colour, spacing: float) -> dict[int, bytes]:
    face, us, vs, tiles, tu, tv, hidden, a, b = item
    seen = tiles[tu[a:b]][:, tv]
    masks = {}
    for s, rects in hidden.items():
        m = seen.copy()
        for i0, i1, j0, j1 in rects:
            if i1 > a and i0 < b:
                m[max(i0 - a, 0) : max(i1 - a, 0), j0:j1] = False
        masks[s] = m
    union = np.logical_or.reduce(list(masks.values()))
    iu, iv = np.nonzero(union)
    if iu.size == 0:
        return {}
    p = np.empty((iu.size, 3), np.float32)
    p[:, face.axis] = face.c
    p[:, face.ua] = us[a + iu]
    p[:, face.va] = vs[iv]
    n = np.broadcast_to(face.normal, p.shape)
    rgb = colour(p, n, np.full(iu.size, face.box, np.int32), spacing)
    out = {}
    for s, m in masks.items():
        sel = m[iu, iv]
        if sel.any():
            out[s] = _ply_records(p[sel], n[sel], rgb[sel])
    return out


def write_stage_clouds(
    paths: dict[int, Path],
    site: Site,
    coverage: Coverage,
    spacing: float,
    colour: Colour,
    workers: int = 2,
    block: int = 1 << 20,
) -> dict[int, int]:
    """Sample every covered face at ``spacing`` metres and write one PLY per stage (``paths[stage]``).

    Each point is coloured once and written to every stage where its face is present and not hidden, so
    the stages share work. Blocks of about ``block`` grid cells are sampled by ``workers`` threads and
    written in order (deterministic output, bounded memory). Returns the point count per stage.
    """
    stages = sorted(paths)
    counts = dict.fromkeys(stages, 0)
    try:
        with ExitStack() as stack:
            files = {s: stack.enter_context(open(paths[s], "wb")) for s in stages}
            for s in stages:
                files[s].write(_ply_header(0))

            def drain(result: dict[int, bytes]) -> None:
                for s, data in result.items():
                    files[s].write(data)
                    counts[s] += len(data) // _PLY_DTYPE.itemsize

            items: Iterator = _face_blocks(site, coverage.faces, coverage, stages, spacing, block)
            with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
                pending: deque = deque()
                for item in items:
                    pending.append(pool.submit(_sample_block, item, colour, spacing))
                    if len(pending) > 2 * workers:
                        drain(pending.popleft().result())
                while pending:
                    drain(pending.popleft().result())
            for s in stages:
                files[s].seek(0)
                files[s].write(_ply_header(counts[s]))
    except OSError as e:
        raise SimError(f"cannot write ground-truth cloud: {e}") from e
    return counts


def read_ply(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a PLY written by :func:`write_stage_clouds` (through :func:`edgeagent.plyio.read_ply_fields`):
    ``points (N,3) float32, normals (N,3) float32, rgb (N,3) uint8``, site frame (m); :class:`SimError`
    naming the path for a file it cannot read."""
    rec, _ = read_ply_fields(path, SimError)
    missing = [f for f in _PLY_DTYPE.names if f not in (rec.dtype.names or ())]
    if missing:
        raise SimError(f"{path}: not a ground-truth cloud (no vertex property {', '.join(missing)})")

    def cols(*names: str) -> np.ndarray:
        return np.stack([rec[c] for c in names], axis=1)

    return cols("x", "y", "z"), cols("nx", "ny", "nz"), cols("red", "green", "blue")


def write_mesh_ply(path: Path, vertices: np.ndarray, triangles: np.ndarray) -> None:
    """The exact ground-truth surface as a binary PLY triangle mesh (float32 x y z, int32 vertex indices,
    triangles wound counter-clockwise seen from outside), site frame metres."""
    v = np.ascontiguousarray(vertices, "<f4")
    t = np.asarray(triangles, np.int64)
    rec = np.empty(len(t), np.dtype([("n", "u1"), ("i", "<i4", 3)]))
    rec["n"], rec["i"] = 3, t
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment edgeagent sim ground-truth surface, site frame, metres, z up\n"
        f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(t)}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode("ascii")
    try:
        with open(path, "wb") as f:
            f.write(header + v.tobytes() + rec.tobytes())
    except OSError as e:
        raise SimError(f"{path}: cannot write ground-truth mesh: {e}") from e
