"""Dense ground-truth cloud: every visible box face sampled on a regular grid, coloured, written as PLY."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from edgeagent.errors import SimError
from edgeagent.sim.scene import SITE_HALF, Site

__all__ = ["sample_surfaces", "write_ply", "write_ply_chunked", "read_ply"]

_EPS = 1e-3


def _face_grid(lo_u, hi_u, lo_v, hi_v, spacing):
    nu = max(1, int(np.ceil((hi_u - lo_u) / spacing)))
    nv = max(1, int(np.ceil((hi_v - lo_v) / spacing)))
    us = lo_u + (np.arange(nu) + 0.5) * (hi_u - lo_u) / nu
    vs = lo_v + (np.arange(nv) + 0.5) * (hi_v - lo_v) / nv
    return us, vs


def sample_surfaces(site: Site, stage: int, spacing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grid samples of every box face at ``stage`` that is not inside or against another box.

    The ground is sampled inside the site (hoarding) only. Returns ``points (N, 3)`` site frame metres,
    outward ``normals (N, 3)`` and the owning box index ``(N,)``; ``spacing`` metres between samples.
    """
    idx = site.stage_boxes(stage)
    lo = np.array([site.boxes[i].lo for i in idx])
    hi = np.array([site.boxes[i].hi for i in idx])
    pts, nrm, own = [], [], []
    for k, bi in enumerate(idx):
        blo, bhi = lo[k].copy(), hi[k].copy()
        if site.boxes[bi].material == "ground":
            blo[:2] = -np.array(SITE_HALF)
            bhi[:2] = np.array(SITE_HALF)
        for axis in range(3):
            ua, va = [a for a in range(3) if a != axis]
            for side in (0, 1):
                c = bhi[axis] if side else blo[axis]
                if site.boxes[bi].material == "ground" and not (axis == 2 and side == 1):
                    continue
                us, vs = _face_grid(blo[ua], bhi[ua], blo[va], bhi[va], spacing)
                hidden = np.zeros((us.size, vs.size), bool)
                # Other boxes touching or crossing this face's plane hide a rectangle of it.
                cand = (lo[:, axis] - _EPS <= c) & (hi[:, axis] + _EPS >= c)
                cand &= (lo[:, ua] < bhi[ua]) & (hi[:, ua] > blo[ua]) & (lo[:, va] < bhi[va]) & (hi[:, va] > blo[va])
                cand[k] = False
                for j in np.nonzero(cand)[0]:
                    i0, i1 = np.searchsorted(us, lo[j, ua] - _EPS), np.searchsorted(us, hi[j, ua] + _EPS)
                    j0, j1 = np.searchsorted(vs, lo[j, va] - _EPS), np.searchsorted(vs, hi[j, va] + _EPS)
                    hidden[i0:i1, j0:j1] = True
                iu, iv = np.nonzero(~hidden)
                if iu.size == 0:
                    continue
                p = np.empty((iu.size, 3))
                p[:, axis] = c
                p[:, ua] = us[iu]
                p[:, va] = vs[iv]
                n = np.zeros((iu.size, 3))
                n[:, axis] = 1.0 if side else -1.0
                pts.append(p)
                nrm.append(n)
                own.append(np.full(iu.size, bi, np.int32))
    return np.concatenate(pts).astype(np.float32), np.concatenate(nrm).astype(np.float32), np.concatenate(own)


_PLY_DTYPE = np.dtype(
    [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4"),
     ("red", "u1"), ("green", "u1"), ("blue", "u1")]
)  # fmt: skip


def _ply_header(n: int) -> bytes:
    return (
        "ply\nformat binary_little_endian 1.0\ncomment edgeagent sim ground truth, site frame, metres, z up\n"
        f"element vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
        "property float nx\nproperty float ny\nproperty float nz\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    ).encode("ascii")


def _ply_records(points: np.ndarray, normals: np.ndarray, rgb: np.ndarray) -> bytes:
    rec = np.empty(points.shape[0], dtype=_PLY_DTYPE)
    rec["x"], rec["y"], rec["z"] = points[:, 0], points[:, 1], points[:, 2]
    rec["nx"], rec["ny"], rec["nz"] = normals[:, 0], normals[:, 1], normals[:, 2]
    rec["red"], rec["green"], rec["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    return rec.tobytes()


def write_ply(path: Path, points: np.ndarray, normals: np.ndarray, rgb: np.ndarray) -> None:
    """Binary little-endian PLY: float32 x y z nx ny nz, uchar red green blue (site frame metres)."""
    with open(path, "wb") as f:
        f.write(_ply_header(points.shape[0]))
        f.write(_ply_records(points, normals, rgb))


def write_ply_chunked(path: Path, points: np.ndarray, normals: np.ndarray, colour, chunk: int = 1_000_000) -> None:
    """Like :func:`write_ply`, computing colours chunk by chunk with ``colour(start, stop) -> (n, 3) uint8``
    so that a cloud of tens of millions of points never needs all its intermediates in memory."""
    with open(path, "wb") as f:
        f.write(_ply_header(points.shape[0]))
        for a in range(0, points.shape[0], chunk):
            b = min(a + chunk, points.shape[0])
            f.write(_ply_records(points[a:b], normals[a:b], colour(a, b)))


def read_ply(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a PLY written by :func:`write_ply`: ``points (N,3) float32, normals (N,3) float32, rgb (N,3) uint8``."""
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as e:
        raise SimError(f"{path}: cannot read ground-truth cloud: {e}") from e
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise SimError(f"{path}: not a PLY file")
    header = data[:end].decode("ascii").splitlines()
    n = next(int(ln.split()[2]) for ln in header if ln.startswith("element vertex"))
    dt = np.dtype([("p", "<f4", 3), ("n", "<f4", 3), ("c", "u1", 3)])
    rec = np.frombuffer(data, dtype=dt, count=n, offset=end + len(b"end_header\n"))
    return rec["p"].copy(), rec["n"].copy(), rec["c"].copy()
