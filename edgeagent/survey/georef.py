"""Georeferencing: the robust similarity fit model -> site frame, and the georeference file readers.

Pure functions (numpy in, numpy out) plus CSV readers whose errors name the file and line. The site
frame is metres, z up: a CRS minus a float64 origin (:mod:`edgeagent.survey.crs`; every geodetic
conversion is pyproj's), or plain site metres (``local``).
"""

from __future__ import annotations

import csv
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from edgeagent.errors import BadInputError, SurveyError
from edgeagent.geometry import apply_transform, sim3_matrix, umeyama
from edgeagent.survey.crs import geodetic_to, to_geodetic, topocentric_crs

__all__ = [
    "lla_to_enu",
    "enu_to_lla",
    "SimilarityFit",
    "robust_similarity",
    "upright_similarity",
    "read_centres_csv",
    "read_gcp_csv",
    "read_gcp_observations_csv",
    "is_odm_gcp_list",
    "read_odm_gcp_list",
    "read_odm_geo_offset",
    "triangulate_rays",
]

def lla_to_enu(lla: np.ndarray, origin_lla: np.ndarray) -> np.ndarray:
    """(N,3) geodetic points (latitude, longitude degrees, WGS 84 ellipsoidal height m) -> local
    East-North-Up metres about ``origin_lla`` (lat, lon deg, h m): pyproj's topocentric conversion."""
    o = np.asarray(origin_lla, dtype=np.float64).reshape(3)
    return geodetic_to(topocentric_crs(*o), lla)


def enu_to_lla(enu: np.ndarray, origin_lla: np.ndarray) -> np.ndarray:
    """(N,3) local East-North-Up metres about ``origin_lla`` (lat, lon deg, h m) -> (N,3) latitude,
    longitude (degrees), ellipsoidal height (m): the inverse of :func:`lla_to_enu`."""
    o = np.asarray(origin_lla, dtype=np.float64).reshape(3)
    return to_geodetic(topocentric_crs(*o), enu)


@dataclass(frozen=True)
class SimilarityFit:
    """A model -> site similarity and how well it fits.

    ``matrix`` 4x4 (site = s R model + t); ``inliers`` (N,) bool; ``residuals`` (N,) metres in the site
    frame for every item (inlier or not); ``kind`` ``sim3`` (RANSAC + Umeyama) or ``upright`` (4-DOF fit
    for nearly collinear items, gravity from the cameras).
    """

    matrix: np.ndarray
    inliers: np.ndarray
    residuals: np.ndarray
    kind: str = "sim3"
    notes: list[str] = field(default_factory=list)

    @property
    def median(self) -> float:
        return float(np.median(self.residuals[self.inliers])) if self.inliers.any() else float("inf")

    @property
    def max(self) -> float:
        return float(np.max(self.residuals[self.inliers])) if self.inliers.any() else float("inf")


def _residuals(m: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    return np.linalg.norm(apply_transform(m, src) - dst, axis=1)


def _best_inliers(
    samples: Sequence[np.ndarray],
    fit: Callable[[np.ndarray], np.ndarray | None],
    src: np.ndarray,
    dst: np.ndarray,
    threshold: float,
) -> np.ndarray | None:
    """The RANSAC scoring loop: the inlier mask (residual < ``threshold`` site metres) of the best sample.

    ``fit`` maps a sample's item rows to a 4x4 model -> site similarity (None: unusable sample). Best =
    most inliers, ties broken by the lower truncated residual sum (MSAC); the first such sample wins.
    None when no sample fits at least 3 items.
    """
    best: tuple[int, float, np.ndarray] | None = None
    for idx in samples:
        m = fit(idx)
        if m is None:
            continue
        res = _residuals(m, src, dst)
        inl = res < threshold
        score = (int(inl.sum()), -float(np.minimum(res, threshold).sum()))
        if best is None or score > best[:2]:
            best = (score[0], score[1], inl)
    if best is None or best[0] < 3:
        return None
    return best[2]


def robust_similarity(
    src: np.ndarray, dst: np.ndarray, threshold: float, *, iterations: int = 2000, seed: int = 0
) -> SimilarityFit:
    """RANSAC over 3-point samples, then :func:`edgeagent.geometry.umeyama` on the inliers (twice).

    ``src`` (N,3) model coordinates, ``dst`` (N,3) site metres; ``threshold`` inlier distance in site
    metres. Raises :class:`SurveyError` when fewer than 3 items are given or no sample is usable.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    n = len(src)
    if n < 3:
        raise SurveyError(f"georeference: {n} usable item(s), at least 3 are needed")
    rng = np.random.default_rng(seed)
    if n <= 22:
        from itertools import combinations

        samples = [np.array(c) for c in combinations(range(n), 3)]
    else:
        samples = [rng.choice(n, 3, replace=False) for _ in range(iterations)]

    def fit3(idx: np.ndarray) -> np.ndarray | None:
        try:
            return umeyama(src[idx], dst[idx])
        except ValueError:
            return None

    inl = _best_inliers(samples, fit3, src, dst, threshold)
    if inl is None:
        raise SurveyError(
            f"georeference: no similarity fits 3 of {n} items within {threshold} m (points collinear or wrong CSV?)"
        )
    m = np.eye(4)
    for _ in range(2):
        try:
            m = umeyama(src[inl], dst[inl])
        except ValueError as exc:
            raise SurveyError(f"georeference: degenerate inlier set ({exc})") from exc
        res = _residuals(m, src, dst)
        new = res < threshold
        if new.sum() < 3:
            break
        inl = new
    return SimilarityFit(matrix=m, inliers=inl, residuals=_residuals(m, src, dst), kind="sim3")


def upright_similarity(
    src: np.ndarray, dst: np.ndarray, up_src: np.ndarray, threshold: float, *, seed: int = 0
) -> SimilarityFit:
    """4-DOF similarity for nearly collinear items (a street walk, a single flight line).

    ``up_src`` (3,) is the site's +z expressed in model coordinates (e.g. minus the mean image-down
    direction of upright photos). The model is first rotated so that ``up_src`` becomes +z; then a
    robust 2D similarity (rotation about z, scale, xy shift) is fitted on the horizontal coordinates
    and the z shift is the median of the remaining differences. Residuals are 3D, in site metres.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    n = len(src)
    if n < 3:
        raise SurveyError(f"georeference: {n} usable item(s), at least 3 are needed")
    up = np.asarray(up_src, dtype=np.float64)
    up = up / np.linalg.norm(up)
    # Rotation taking `up` to +z (Rodrigues about up x z).
    axis = np.cross(up, [0.0, 0.0, 1.0])
    s, c = np.linalg.norm(axis), float(up[2])
    if s < 1e-12:
        r0 = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        k = axis / s
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        r0 = np.eye(3) + s * kx + (1 - c) * kx @ kx
    a = src @ r0.T

    def fit2d(idx: np.ndarray) -> np.ndarray | None:
        p, q = a[idx, :2], dst[idx, :2]
        mp, mq = p.mean(0), q.mean(0)
        pc, qc = p - mp, q - mq
        var = (pc**2).sum()
        if var < 1e-18:
            return None
        # Complex-number least squares: q = z p + w, z = s e^{i theta}.
        pz, qz = pc[:, 0] + 1j * pc[:, 1], qc[:, 0] + 1j * qc[:, 1]
        z = (np.conj(pz) * qz).sum() / var
        scale, theta = abs(z), np.angle(z)
        rz = np.array([[np.cos(theta), -np.sin(theta), 0], [np.sin(theta), np.cos(theta), 0], [0, 0, 1]])
        t_xy = mq - scale * rz[:2, :2] @ mp
        tz = float(np.median(dst[idx, 2] - scale * a[idx, 2]))
        return sim3_matrix(scale, rz @ r0, np.array([t_xy[0], t_xy[1], tz]))

    rng = np.random.default_rng(seed)
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)] if n <= 60 else [
        tuple(rng.choice(n, 2, replace=False)) for _ in range(2000)
    ]
    inl = _best_inliers([np.array(p) for p in pairs], fit2d, src, dst, threshold)
    if inl is None:
        raise SurveyError(f"georeference: no upright similarity fits 3 of {n} items within {threshold} m")
    m = fit2d(np.flatnonzero(inl))
    for _ in range(2):
        res = _residuals(m, src, dst)
        new = res < threshold
        if new.sum() < 3:
            break
        inl = new
        m = fit2d(np.flatnonzero(inl))
    return SimilarityFit(matrix=m, inliers=inl, residuals=_residuals(m, src, dst), kind="upright")


def collinearity(points: np.ndarray) -> float:
    """Second over first singular value of the centred points (0 = on a line, 1 = isotropic)."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 2:
        return 0.0
    sv = np.linalg.svd(p - p.mean(0), compute_uv=False)
    return float(sv[1] / sv[0]) if sv[0] > 0 else 0.0


# -- CSV readers -----------------------------------------------------------------------------------------


def _rows(path: Path) -> list[tuple[int, list[str]]]:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise BadInputError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    out = []
    for lineno, row in enumerate(csv.reader(text.splitlines()), 1):
        cells = [c.strip() for c in row]
        if not cells or not any(cells) or cells[0].startswith("#"):
            continue
        out.append((lineno, cells))
    return out


def _floats(path: Path, lineno: int, cells: list[str], names: tuple[str, ...]) -> list[float]:
    try:
        return [float(c) for c in cells]
    except ValueError:
        raise BadInputError(f"{path}:{lineno}: {', '.join(names)} must be numbers, got {cells}") from None


def _is_header(cells: list[str], first: str) -> bool:
    return cells[0].lower() == first


def read_centres_csv(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Camera centres CSV ``image,x,y,z`` (site metres, or coordinates in the ``--crs``; header optional)
    -> {image name: (3,)}."""
    path = Path(path)
    out: dict[str, np.ndarray] = {}
    for lineno, cells in _rows(path):
        if _is_header(cells, "image") or _is_header(cells, "name"):
            continue
        if len(cells) < 4:
            raise BadInputError(f"{path}:{lineno}: expected image,x,y,z, got {len(cells)} field(s)")
        out[cells[0]] = np.array(_floats(path, lineno, cells[1:4], ("x", "y", "z")))
    if not out:
        raise BadInputError(f"{path}: no camera centres (expected rows image,x,y,z)")
    return out


def read_gcp_csv(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Ground control points CSV ``name,x,y,z`` (site metres, or coordinates in the ``--crs``; header
    optional) -> {name: (3,)}."""
    return read_centres_csv(path)


def read_gcp_observations_csv(path: str | os.PathLike) -> list[tuple[str, str, float, float]]:
    """GCP pixel observations CSV ``image,gcp,u,v`` (original-image pixels, (0,0) = centre of the
    top-left pixel; header optional) -> [(image, gcp, u, v)]."""
    path = Path(path)
    out = []
    for lineno, cells in _rows(path):
        if _is_header(cells, "image"):
            continue
        if len(cells) < 4:
            raise BadInputError(f"{path}:{lineno}: expected image,gcp,u,v, got {len(cells)} field(s)")
        u, v = _floats(path, lineno, cells[2:4], ("u", "v"))
        out.append((cells[0], cells[1], u, v))
    if not out:
        raise BadInputError(f"{path}: no observations (expected rows image,gcp,u,v)")
    return out


def is_odm_gcp_list(path: str | os.PathLike) -> bool:
    """True when ``path`` looks like OpenDroneMap's ``gcp_list.txt``: a first line that is a CRS (a PROJ
    string of any length, ``EPSG:nnnn``, ``WGS84 UTM 32N``, a one-line WKT), not a comma-separated row."""
    try:
        with open(path, encoding="utf-8-sig") as fh:
            first = next((line.strip() for line in fh if line.strip() and not line.startswith("#")), "")
    except OSError:
        return False
    low = first.lower()
    if low.startswith(("+proj", "+init", "epsg:", "wgs", "projcrs[", "projcs[", "geogcs[", "geogcrs[", "compd")):
        return True
    return "," not in first and len(first.split()) < 6


def read_odm_gcp_list(path: str | os.PathLike) -> tuple[str, list[tuple[float, float, float, float, float, str, str]]]:
    """OpenDroneMap's ``gcp_list.txt``: a CRS line, then rows ``geo_x geo_y geo_z im_x im_y image_name
    [gcp_name [...]]`` separated by white space (pixel coordinates as OpenSfM reads them: (0,0) = centre
    of the top-left pixel). Returns ``(crs line, [(x, y, z, u, v, image, gcp)])``; a row without a GCP
    name is named by its coordinates (rows of one GCP share them). Errors name the file and line."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()
    except OSError as exc:
        raise BadInputError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    rows, crs = [], None
    for lineno, line in enumerate(lines, 1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        if crs is None:
            crs = text
            continue
        cells = text.split()
        if len(cells) < 6:
            raise BadInputError(f"{path}:{lineno}: expected geo_x geo_y geo_z im_x im_y image_name [gcp_name], "
                                f"got {len(cells)} field(s)")
        x, y, z, u, v = _floats(path, lineno, cells[:5], ("geo_x", "geo_y", "geo_z", "im_x", "im_y"))
        name = cells[6] if len(cells) > 6 else f"{cells[0]}_{cells[1]}_{cells[2]}"
        rows.append((x, y, z, u, v, cells[5], name))
    if crs is None or not rows:
        raise BadInputError(f"{path}: no GCP rows (expected a CRS line, then geo_x geo_y geo_z im_x im_y image_name)")
    return crs, rows


def read_odm_geo_offset(path: str | os.PathLike) -> tuple[str, np.ndarray] | None:
    """OpenDroneMap's ``odm_georeferencing/odm_georeferencing_model_geo.txt`` (or the older
    ``coords.txt``: a CRS line, then the easting and northing that the model's coordinates are relative
    to, further lines ignored) -> ``(CRS text, offset (3,) metres)``; None when ``path`` is not a file of
    that shape (so it may be a CRS file instead)."""
    p = Path(path)
    try:
        if not p.is_file() or p.stat().st_size > 1_000_000:
            return None
        lines = [ln.strip() for ln in p.read_text(encoding="utf-8-sig").splitlines() if ln.strip()]
    except (OSError, UnicodeDecodeError):
        return None
    if len(lines) < 2:
        return None
    try:
        nums = [float(v) for v in lines[1].replace(",", " ").split()]
    except ValueError:
        return None
    if len(nums) not in (2, 3):
        return None
    return lines[0], np.array((nums + [0.0])[:3], dtype=np.float64)


def triangulate_rays(cam_from_world: list[np.ndarray], rays: list[np.ndarray]) -> np.ndarray:
    """Least-squares 3D point from >= 2 viewing rays.

    ``cam_from_world`` 3x4 poses, ``rays`` (3,) directions in each camera frame; returns (3,) in the
    model's world frame (the point closest to all rays).
    """
    a = np.zeros((3, 3))
    b = np.zeros(3)
    for pose, ray in zip(cam_from_world, rays, strict=True):
        r, t = pose[:, :3], pose[:, 3]
        c = -r.T @ t
        d = r.T @ (ray / np.linalg.norm(ray))
        p = np.eye(3) - np.outer(d, d)
        a += p
        b += p @ c
    return np.linalg.solve(a, b)
