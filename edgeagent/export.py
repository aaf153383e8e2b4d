"""Site cloud export: the newest ok cloud per camera, merged in the site frame, as PLY or LAS 1.4.

Pipeline (:func:`export_site_cloud`): read the newest cloud of an ok registration per camera from the
database in **one read transaction** (so a daemon committing meanwhile cannot mix two generations),
optionally add the reference bundle's sparse survey cloud, crop to ``site.aoi``, voxel-downsample, write
atomically (a temporary file in the destination folder, then a rename). The arguments are checked before
any work: a finite positive voxel, an existing destination folder (or ``parents=True``), no existing
file in the way (or ``force=True``), not a folder; each problem is a :class:`BadInputError` (exit 2).
The file's mode follows the umask, like any file the user creates.

Frames and precision: stored clouds are float32 in the local site frame (metres, z up). The site origin
(float64, in the bundle's CRS, ``reference.json`` ``origin``/``crs``) is applied only here: LAS files
hold ``origin + local`` as int32 with a 1 mm scale and the origin as the header offset, so UTM-sized
coordinates survive at millimetre precision. PLY files stay in the local site frame (float32 cannot hold
UTM coordinates); their header names the origin and the CRS in comments.

Heavy and optional imports (laspy, pycolmap, the survey bundle) happen inside the functions that need
them: the dashboard imports this module and must not pull in the pipeline.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from edgeagent.errors import BadInputError, ExportError

__all__ = [
    "FORMATS",
    "ExportResult",
    "SiteOrigin",
    "export_site_cloud",
    "default_export_path",
    "voxel_downsample",
    "crop_aoi",
    "write_ply",
    "read_ply",
    "write_las",
]

FORMATS = ("ply", "las")

#: LAS coordinate resolution (metres).
LAS_SCALE = 0.001


@dataclass(frozen=True)
class SiteOrigin:
    """Where the site frame sits: ``origin`` (3,) float64 in ``crs`` (``local`` or ``EPSG:NNNN``)."""

    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    crs: str = "local"

    @property
    def epsg(self) -> int | None:
        m = re.fullmatch(r"(?:EPSG:)?(\d{4,5})", str(self.crs).strip(), flags=re.IGNORECASE)
        return int(m.group(1)) if m else None


@dataclass(frozen=True)
class ExportResult:
    """What an export wrote: ``path``, ``format``, ``point_count`` and where the points came from."""

    path: Path
    format: str
    point_count: int
    cameras: tuple[str, ...]
    #: (camera, registration id, time, points before crop/voxel) of each cloud used.
    clouds: tuple[tuple[str, int, float, int], ...] = ()
    reference_points: int = 0
    voxel_m: float | None = None
    cropped_to: tuple[float, ...] = ()
    origin: SiteOrigin = field(default_factory=SiteOrigin)
    #: Bounds of the written points in the local site frame (m): (xmin, ymin, zmin, xmax, ymax, zmax).
    bounds: tuple[float, ...] = ()

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["path"] = str(self.path)
        d["clouds"] = [dict(zip(("camera", "registration_id", "time", "points"), c, strict=True)) for c in self.clouds]
        return d


# ------------------------------------------------------------------------------------------ pure parts


def crop_aoi(xyz: np.ndarray, rgb: np.ndarray, aoi: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Keep points whose (x, y) lie inside ``aoi = [xmin, ymin, xmax, ymax]`` (site frame, metres,
    inclusive); an empty ``aoi`` keeps everything."""
    if not aoi:
        return xyz, rgb
    xmin, ymin, xmax, ymax = (float(v) for v in aoi)
    keep = (xyz[:, 0] >= xmin) & (xyz[:, 0] <= xmax) & (xyz[:, 1] >= ymin) & (xyz[:, 1] <= ymax)
    return xyz[keep], rgb[keep]


def voxel_downsample(xyz: np.ndarray, rgb: np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """One point per occupied voxel of edge ``voxel_m`` metres: the mean position (float32) and mean
    colour (uint8) of the points in it. Voxels are aligned to the site frame's origin, output ordered
    by voxel index."""
    if not (math.isfinite(voxel_m) and voxel_m > 0):
        raise BadInputError(f"voxel size must be a finite positive number of metres, got {voxel_m!r}")
    if len(xyz) == 0:
        return xyz, rgb
    pts = np.asarray(xyz, np.float64)
    cells = np.floor(pts / voxel_m).astype(np.int64)
    cells -= cells.min(axis=0)
    span = cells.max(axis=0) + 1
    if float(span[0]) * float(span[1]) * float(span[2]) < 2**62:
        # One int64 per voxel (row-major over x, y, z): a 1-D unique is far faster than unique(axis=0).
        keys = (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]
        _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    else:
        _, inverse, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    n = len(counts)
    sums = np.stack([np.bincount(inverse, weights=pts[:, j], minlength=n) for j in range(3)], axis=1)
    csum = np.stack([np.bincount(inverse, weights=rgb[:, j].astype(np.float64), minlength=n) for j in range(3)], axis=1)
    xyz_out = (sums / counts[:, None]).astype(np.float32)
    rgb_out = np.clip(np.rint(csum / counts[:, None]), 0, 255).astype(np.uint8)
    return xyz_out, rgb_out


def default_export_path(state_dir: str | os.PathLike, fmt: str = "ply", now: float | None = None) -> Path:
    """``<state_dir>/exports/site-YYYYmmdd-HHMMSS.<fmt>`` (UTC), where the dashboard's ``e`` writes."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(time.time() if now is None else now))
    return Path(state_dir) / "exports" / f"site-{stamp}.{fmt}"


# --------------------------------------------------------------------------------------------- writers


def _umask() -> int:
    """The process umask, read without changing it (``os.umask`` would race the dashboard's threads)."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    return 0o022


@contextlib.contextmanager
def _atomic(path: Path, *, overwrite: bool = True, parents: bool = True):
    """Yield a binary file in ``path``'s folder; on success fsync it and rename it onto ``path``.

    The file gets mode ``0o666 & ~umask`` (as ``open()`` would give it; ``mkstemp`` makes it 0600).
    ``overwrite=False`` never replaces an existing file, even one created meanwhile (hard link, not
    rename); ``parents=False`` never creates the folder.
    """
    try:
        if parents:
            path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise ExportError(f"{path}: cannot write in {path.parent}: {exc}") from None
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fchmod(f.fileno(), 0o666 & ~_umask())
            os.fsync(f.fileno())
        if overwrite:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)
            except FileExistsError:
                raise BadInputError(f"{path}: file exists; use --force to overwrite it") from None
            os.unlink(tmp)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise ExportError(f"{path}: write failed: {exc}") from None
        raise


def write_ply(path: str | os.PathLike, xyz: np.ndarray, rgb: np.ndarray, origin: SiteOrigin | None = None,
              *, overwrite: bool = True, parents: bool = True) -> None:
    """Binary little-endian PLY: float32 x y z (local site frame, metres) and uchar red green blue.

    The site origin and CRS go into ``comment`` lines; the file is written atomically (``overwrite`` and
    ``parents`` as in :func:`_atomic`).
    """
    path = Path(path)
    n = len(xyz)
    comments = ["comment edgeagent site cloud, local site frame (metres, z up)"]
    if origin is not None:
        ox, oy, oz = origin.origin
        comments.append(f"comment site_origin {ox!r} {oy!r} {oz!r}")
        comments.append(f"comment crs {origin.crs}")
    header = "\n".join(
        ["ply", "format binary_little_endian 1.0", *comments, f"element vertex {n}",
         "property float x", "property float y", "property float z",
         "property uchar red", "property uchar green", "property uchar blue", "end_header"]
    ) + "\n"
    rec = np.empty(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")])
    xyz = np.asarray(xyz, np.float32)
    rec["x"], rec["y"], rec["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    rgb = np.asarray(rgb, np.uint8)
    rec["r"], rec["g"], rec["b"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    with _atomic(path, overwrite=overwrite, parents=parents) as f:
        f.write(header.encode("ascii"))
        f.write(rec.tobytes())


def read_ply(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a PLY written by :func:`write_ply`: ``(xyz float32 (N,3), rgb uint8 (N,3))``."""
    path = Path(path)
    data = path.read_bytes()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise ExportError(f"{path}: not a PLY file")
    header = data[:end].decode("ascii").splitlines()
    if "format binary_little_endian 1.0" not in header:
        raise ExportError(f"{path}: only binary little-endian PLY is supported")
    n = next(int(line.split()[2]) for line in header if line.startswith("element vertex"))
    rec = np.frombuffer(data, offset=end + len(b"end_header\n"), count=n,
                        dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")])
    xyz = np.stack([rec["x"], rec["y"], rec["z"]], axis=1)
    rgb = np.stack([rec["r"], rec["g"], rec["b"]], axis=1)
    return xyz, rgb


def _import_laspy():
    try:
        import laspy
    except ImportError:
        raise ExportError(
            "LAS export needs the optional dependency laspy: pip install 'edgeagent[las]' "
            "(or export PLY with --format ply)"
        ) from None
    return laspy


def _geokeys_vlr(laspy: Any, epsg: int) -> Any:
    from laspy.vlrs.known import GeoKeyDirectoryVlr, GeoKeyEntryStruct, GeoKeysHeaderStructs

    # EPSG 4000-4999 are geographic 2D CRSs; everything else we expect on a site is projected (UTM, ...).
    geographic = 4000 <= epsg <= 4999
    vlr = GeoKeyDirectoryVlr()
    vlr.geo_keys_header = GeoKeysHeaderStructs()
    vlr.geo_keys = []
    for key_id, value in (
        (1024, 2 if geographic else 1),  # GTModelTypeGeoKey: geographic or projected
        (1025, 1),  # GTRasterTypeGeoKey: PixelIsArea
        (2048 if geographic else 3072, epsg),  # GeographicTypeGeoKey / ProjectedCSTypeGeoKey
    ):
        key = GeoKeyEntryStruct()
        key.id, key.tiff_tag_location, key.count, key.value_offset = key_id, 0, 1, value
        vlr.geo_keys.append(key)
    vlr.geo_keys_header.number_of_keys = len(vlr.geo_keys)
    return vlr


def write_las(path: str | os.PathLike, xyz: np.ndarray, rgb: np.ndarray, origin: SiteOrigin,
              *, overwrite: bool = True, parents: bool = True) -> int:
    """LAS 1.4 with RGB: coordinates ``origin + xyz`` (float64, in ``origin.crs``), 1 mm scale, the origin
    as the header offset. Returns the point format used: 7 with a WKT CRS when pyproj can describe the
    EPSG code, else 2 with GeoTIFF keys (legacy formats carry the CRS that way; no pyproj needed).
    Raises :class:`ExportError` when laspy is missing."""
    laspy = _import_laspy()
    path = Path(path)
    epsg = origin.epsg
    pyproj_crs = None
    if epsg is not None:
        try:
            import pyproj

            pyproj_crs = pyproj.CRS.from_epsg(epsg)
        except Exception:  # pyproj missing or the code unknown to it: fall back to GeoTIFF keys
            pyproj_crs = None
    point_format = 7 if (epsg is None or pyproj_crs is not None) else 2
    header = laspy.LasHeader(version="1.4", point_format=point_format)
    offsets = np.asarray(origin.origin, np.float64)
    header.offsets = offsets
    header.scales = np.array([LAS_SCALE] * 3)
    if pyproj_crs is not None:
        header.add_crs(pyproj_crs)
    elif epsg is not None:
        header.vlrs.append(_geokeys_vlr(laspy, epsg))
    las = laspy.LasData(header)
    local = np.asarray(xyz, np.float64)
    # Integer coordinates from the local frame directly: X = round(local / scale); the offset is the origin.
    ints = np.rint(local / LAS_SCALE)
    if len(ints) and (np.abs(ints).max() >= 2**31):
        raise ExportError(f"{path}: points lie more than 2147 km from the site origin; cannot write LAS")
    las.X = ints[:, 0].astype(np.int32)
    las.Y = ints[:, 1].astype(np.int32)
    las.Z = ints[:, 2].astype(np.int32)
    # LAS colours are 16 bit: scale 0..255 to 0..65535 exactly (x * 257).
    rgb16 = np.asarray(rgb, np.uint16) * 257
    las.red, las.green, las.blue = rgb16[:, 0], rgb16[:, 1], rgb16[:, 2]
    with _atomic(path, overwrite=overwrite, parents=parents) as f:
        las.write(f)
    return point_format


# ---------------------------------------------------------------------------------------- the export


def _reference_origin(reference: str) -> SiteOrigin:
    if not reference:
        return SiteOrigin()
    path = Path(reference) / "reference.json"
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ExportError(f"{path}: reference manifest not found (site.reference = {reference!r})") from None
    except (OSError, ValueError) as exc:
        raise ExportError(f"{path}: cannot read the reference manifest: {exc}") from None
    origin = manifest.get("origin", [0.0, 0.0, 0.0])
    try:
        o = tuple(float(v) for v in origin)
        if len(o) != 3:
            raise ValueError
    except (TypeError, ValueError):
        raise ExportError(f"{path}: 'origin' must be three numbers, got {origin!r}") from None
    crs = manifest.get("crs", "local")
    if isinstance(crs, int):
        crs = f"EPSG:{crs}"
    return SiteOrigin(o, str(crs or "local"))  # type: ignore[arg-type]


def _reference_points(reference: str) -> tuple[np.ndarray, np.ndarray]:
    """The survey's sparse cloud (site frame, metres) from the bundle."""
    if not reference:
        raise ExportError("--with-reference: site.reference is empty in the config; build a bundle with 'edgeagent survey build'")
    try:
        from edgeagent.survey.bundle import ReferenceBundle
    except ImportError:
        ReferenceBundle = None  # noqa: N806 - the survey stage is optional here; read COLMAP directly
    if ReferenceBundle is not None:
        bundle = ReferenceBundle.load(reference)
        return np.asarray(bundle.points_xyz, np.float64), np.asarray(bundle.points_rgb, np.uint8)
    import pycolmap

    sparse = Path(reference) / "sparse"
    try:
        rec = pycolmap.Reconstruction(str(sparse))
    except Exception as exc:
        raise ExportError(f"{sparse}: cannot read the survey's sparse model: {exc}") from None
    pts = list(rec.points3D.values())
    xyz = np.array([p.xyz for p in pts], np.float64).reshape(-1, 3)
    rgb = np.array([p.color for p in pts], np.uint8).reshape(-1, 3)
    return xyz, rgb


def _check_destination(out: Path, *, force: bool, parents: bool) -> None:
    """The checks on ``--out`` that need no data (BadInputError naming the path): checked again at the
    rename, so a file created meanwhile is not replaced either."""
    if out.is_dir():
        raise BadInputError(f"{out}: is a folder; give a file name (e.g. {out / 'site.ply'})")
    if out.exists() and not force:
        raise BadInputError(f"{out}: file exists; use --force to overwrite it")
    parent = out.parent
    if not parent.exists() and not parents:
        raise BadInputError(f"{parent}: folder does not exist; create it or use --parents")
    if parent.exists() and not parent.is_dir():
        raise BadInputError(f"{parent}: is not a folder")


def _format_for(out: Path, fmt: str | None) -> str:
    if fmt is None:
        fmt = out.suffix.lower().lstrip(".")
        if fmt not in FORMATS:
            raise BadInputError(f"{out}: cannot tell the format from the file name; use --format ply or las")
    if fmt not in FORMATS:
        raise BadInputError(f"unknown export format {fmt!r}; expected one of {', '.join(FORMATS)}")
    return fmt


def export_site_cloud(
    cfg: Any,
    out: str | os.PathLike,
    fmt: str | None = None,
    voxel: float | None = None,
    cameras: Sequence[str] | None = None,
    max_age_s: float | None = None,
    with_reference: bool = False,
    *,
    force: bool = False,
    parents: bool = False,
    clock: Callable[[], float] = time.time,
) -> ExportResult:
    """Write the latest site cloud to ``out`` and describe it.

    ``cfg`` is a :class:`edgeagent.config.Config` (the database, ``site.aoi`` and ``site.reference`` are
    read from it). ``voxel`` is a voxel edge in metres; ``cameras`` restricts to those names;
    ``max_age_s`` drops clouds older than that (seconds before ``clock()``); ``with_reference`` adds the
    survey's sparse cloud; ``force`` replaces an existing file; ``parents`` creates a missing folder.
    Raises :class:`BadInputError` for a bad argument (voxel not finite and positive, unknown camera,
    ``out`` a folder, its folder missing, the file existing without ``force``), :class:`StoreError` when
    the database is missing, :class:`ExportError` when there is nothing to export or the file cannot be
    written.
    """
    from edgeagent.store.reader import StoreReader

    out = Path(out)
    _check_destination(out, force=force, parents=parents)
    fmt = _format_for(out, fmt)
    if voxel is not None and not (math.isfinite(voxel) and voxel > 0):
        raise BadInputError(f"--voxel must be a finite positive size in metres, got {voxel!r}")
    if fmt == "las":
        _import_laspy()  # fail before any work
    origin = _reference_origin(cfg.site.reference)
    db = cfg.database_path
    with StoreReader(db, clock=clock) as reader:
        if cameras:
            known = {c.name for c in reader.cameras()}
            unknown = [c for c in cameras if c not in known]
            if unknown:
                raise BadInputError(f"{db}: unknown camera(s) {', '.join(map(repr, unknown))}; "
                                    f"known: {', '.join(sorted(known)) or 'none'}")
        clouds = reader.newest_clouds(cameras=cameras, max_age_s=max_age_s)
    parts_xyz = [c.xyz for c in clouds]
    parts_rgb = [c.rgb for c in clouds]
    n_ref = 0
    if with_reference:
        ref_xyz, ref_rgb = _reference_points(cfg.site.reference)
        n_ref = len(ref_xyz)
        parts_xyz.append(ref_xyz.astype(np.float32))
        parts_rgb.append(ref_rgb)
    if not clouds and n_ref == 0:
        which = f" for camera(s) {', '.join(cameras)}" if cameras else ""
        age = f" newer than {max_age_s:g} s" if max_age_s is not None else ""
        raise ExportError(f"{db}: no cloud of an ok registration{which}{age} in the database; nothing to export")
    xyz = np.concatenate(parts_xyz).astype(np.float32, copy=False)
    rgb = np.concatenate(parts_rgb).astype(np.uint8, copy=False)
    aoi = tuple(cfg.site.aoi)
    xyz, rgb = crop_aoi(xyz, rgb, aoi)
    if voxel is not None:
        xyz, rgb = voxel_downsample(xyz, rgb, voxel)
    if len(xyz) == 0:
        raise ExportError(f"no points left after cropping to site.aoi {list(aoi)!r}; nothing to export")
    if fmt == "ply":
        write_ply(out, xyz, rgb, origin, overwrite=force, parents=parents)
    else:
        write_las(out, xyz, rgb, origin, overwrite=force, parents=parents)
    bounds = tuple(float(v) for v in np.concatenate([xyz.min(axis=0), xyz.max(axis=0)]))
    return ExportResult(
        path=out,
        format=fmt,
        point_count=int(len(xyz)),
        cameras=tuple(c.camera for c in clouds),
        clouds=tuple((c.camera, c.registration_id, c.time, c.point_count) for c in clouds),
        reference_points=n_ref,
        voxel_m=voxel,
        cropped_to=aoi,
        origin=origin,
        bounds=bounds,
    )
