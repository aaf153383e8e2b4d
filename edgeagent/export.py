"""Site cloud export: the newest ok cloud per camera, merged in the site frame, as PLY, LAS 1.4 or LAZ.

Pipeline (:func:`export_site_cloud`): read the newest cloud of an ok registration per camera from the
database in **one read transaction** (so a daemon committing meanwhile cannot mix two generations),
optionally add the reference bundle's sparse survey cloud, crop to ``site.aoi``, voxel-downsample, write
atomically (a temporary file in the destination folder, then a rename). The arguments are checked before
any work: a finite positive voxel, an existing destination folder (or ``parents=True``), no existing
file in the way (or ``force=True``), not a folder; each problem is a :class:`BadInputError` (exit 2).
The file's mode follows the umask, like any file the user creates.

Frames and precision: stored clouds are float32 in the local site frame (metres, z up). The site origin
(float64, in the bundle's CRS, ``reference.json`` ``origin``/``crs``/``crs_wkt``) is applied only here:
LAS/LAZ files hold ``origin + local`` as int32 with a 1 mm scale and the origin as the header offset,
so UTM-sized coordinates survive at millimetre precision, in point format 7 (RGB + GPS time) with the
CRS as an OGC WKT VLR and the global-encoding WKT bit set, as LAS 1.4 requires for formats 6-10 (a
``local`` site frame gets an engineering CRS WKT). PLY files stay in the local site frame (float32
cannot hold UTM coordinates); their header names the origin, the CRS label and its WKT in comments.

Provenance: every point's ``point_source_id`` is its camera's index (1-based, cameras by name; 0 = the
survey's sparse cloud), mapped to names by an ``edgeagent`` VLR (LAS) or ``comment camera`` lines (PLY);
``gps_time`` is the registration time as Adjusted Standard GPS time (GPS seconds - 1e9, global-encoding
bit 0 set; :func:`unix_to_gps_time`). Stale clouds: a camera whose newest ok cloud is older than
``max_age_s`` (``export.max_age_s`` in the config, 0 = no limit) is skipped or, with ``export.stale =
"include"``, included; either way a warning names it and the age (:attr:`ExportResult.warnings`).

Heavy and optional imports (laspy, pyproj, pycolmap, the survey bundle) happen inside the functions that
need them: the dashboard imports this module and must not pull in the pipeline.
"""

from __future__ import annotations

import calendar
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

from edgeagent import plyio
from edgeagent.cloudops import crop_aoi, voxel_downsample
from edgeagent.errors import BadInputError, ExportError

__all__ = [
    "FORMATS",
    "ExportResult",
    "SiteOrigin",
    "export_site_cloud",
    "default_export_path",
    "write_ply",
    "read_ply",
    "read_ply_fields",
    "write_las",
    "read_cloud",
    "camera_ids",
    "unix_to_gps_time",
    "gps_time_to_unix",
    "LOCAL_WKT",
]

FORMATS = ("ply", "las", "laz")
#: What ``export.stale`` may say about a camera whose newest cloud is older than the max age.
STALE_POLICIES = ("skip", "include")
#: The VLR naming the point source ids (LAS): user id and record id.
SOURCE_VLR = ("edgeagent", 1)
#: The CRS of a site frame without one (``local``): an engineering CRS, metres, x east, y north, z up.
LOCAL_WKT = (
    'ENGCRS["edgeagent local site frame",EDATUM["edgeagent site origin"],CS[Cartesian,3],'
    'AXIS["site x (E)",east,ORDER[1],LENGTHUNIT["metre",1]],AXIS["site y (N)",north,ORDER[2],LENGTHUNIT["metre",1]],'
    'AXIS["site z (U)",up,ORDER[3],LENGTHUNIT["metre",1]]]'
)

#: LAS coordinate resolution (metres).
LAS_SCALE = 0.001


@dataclass(frozen=True)
class SiteOrigin:
    """Where the site frame sits: ``origin`` (3,) float64 in the CRS ``crs`` (a label: ``local``,
    ``EPSG:NNNN`` or a CRS name) whose WKT is ``wkt`` (None for ``local``, or not known)."""

    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    crs: str = "local"
    wkt: str | None = None

    def pyproj_crs(self) -> Any:
        """The CRS as ``pyproj.CRS`` (from the WKT, else the label), or None for ``local``. Raises
        :class:`ExportError` when pyproj does not know it."""
        if self.wkt is None and str(self.crs).strip().lower() in ("", "local"):
            return None
        from edgeagent.errors import BadInputError
        from edgeagent.survey.crs import frame_crs

        try:
            return frame_crs({"crs": self.crs, "crs_wkt": self.wkt}, "site origin")
        except BadInputError as exc:
            raise ExportError(str(exc)) from None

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
    #: point_source_id -> camera name (0: the survey's sparse cloud).
    camera_ids: dict[int, str] = field(default_factory=dict)
    #: LAS point format written (None for PLY).
    point_format: int | None = None
    #: (camera, age in seconds, "skipped" or "included") of each camera whose newest cloud was past the max age.
    stale: tuple[tuple[str, float, str], ...] = ()
    #: Human-readable warnings (one per stale camera).
    warnings: tuple[str, ...] = ()

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["path"] = str(self.path)
        d["clouds"] = [dict(zip(("camera", "registration_id", "time", "points"), c, strict=True)) for c in self.clouds]
        d["camera_ids"] = {str(k): v for k, v in self.camera_ids.items()}
        d["stale"] = [dict(zip(("camera", "age_s", "action"), c, strict=True)) for c in self.stale]
        return d


# ------------------------------------------------------------------------------------------ pure parts


def default_export_path(state_dir: str | os.PathLike, fmt: str = "ply", now: float | None = None) -> Path:
    """``<state_dir>/exports/site-YYYYmmdd-HHMMSS.<fmt>`` (UTC), where the dashboard's ``e`` writes."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(time.time() if now is None else now))
    return Path(state_dir) / "exports" / f"site-{stamp}.{fmt}"


def camera_ids(names: Sequence[str]) -> dict[str, int]:
    """Camera name -> ``point_source_id``: 1-based index over the names sorted (0 stays for the survey's
    sparse cloud), so an id means the same camera in every export of one database."""
    return {n: i for i, n in enumerate(sorted(set(names)), 1)}


#: GPS - UTC in seconds from each leap second on (UTC dates): the GPS epoch is 1980-01-06 with 0.
_LEAPS = [calendar.timegm(d + (0, 0, 0)) for d in (
    (1981, 7, 1), (1982, 7, 1), (1983, 7, 1), (1985, 7, 1), (1988, 1, 1), (1990, 1, 1), (1991, 1, 1),
    (1992, 7, 1), (1993, 7, 1), (1994, 7, 1), (1996, 1, 1), (1997, 7, 1), (1999, 1, 1), (2006, 1, 1),
    (2009, 1, 1), (2012, 7, 1), (2015, 7, 1), (2017, 1, 1))]
#: Unix time of the GPS epoch, 1980-01-06T00:00:00Z.
GPS_EPOCH_UNIX = calendar.timegm((1980, 1, 6, 0, 0, 0))
#: LAS "Adjusted Standard GPS Time" is GPS seconds minus this.
GPS_ADJUST_S = 1e9


def unix_to_gps_time(t: np.ndarray | float) -> np.ndarray:
    """Unix seconds (UTC) -> LAS Adjusted Standard GPS time: GPS seconds since 1980-01-06 (leap seconds
    added, 18 since 2017) minus 1e9."""
    t = np.asarray(t, np.float64)
    leaps = np.searchsorted(np.asarray(_LEAPS, np.float64), t, side="right")
    return t - GPS_EPOCH_UNIX + leaps - GPS_ADJUST_S


def gps_time_to_unix(g: np.ndarray | float) -> np.ndarray:
    """The inverse of :func:`unix_to_gps_time` (Unix seconds, UTC)."""
    approx = np.asarray(g, np.float64) + GPS_ADJUST_S + GPS_EPOCH_UNIX
    leaps = np.asarray(_LEAPS, np.float64)
    t = approx
    for _ in range(2):  # the leap count at t, t = approx - leaps(t): two rounds settle it
        t = approx - np.searchsorted(leaps, t, side="right")
    return t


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


def _source_arrays(n: int, source_id: np.ndarray | None, time_unix: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    sid = np.zeros(n, np.uint16) if source_id is None else np.asarray(source_id, np.uint16).reshape(n)
    t = np.zeros(n, np.float64) if time_unix is None else np.asarray(time_unix, np.float64).reshape(n)
    return sid, t


def write_ply(path: str | os.PathLike, xyz: np.ndarray, rgb: np.ndarray, origin: SiteOrigin | None = None,
              *, source_id: np.ndarray | None = None, time_unix: np.ndarray | None = None,
              sources: dict[int, str] | None = None, overwrite: bool = True, parents: bool = True) -> None:
    """Binary little-endian PLY: float32 x y z (local site frame, metres), uchar red green blue, ushort
    point_source_id (the camera, ``sources`` maps ids to names in ``comment camera ID NAME`` lines) and
    double time (Unix seconds of the registration).

    The site origin, the CRS label and its WKT go into ``comment`` lines (``site_origin``, ``crs``,
    ``crs_wkt``); the file is written atomically (``overwrite`` and ``parents`` as in :func:`_atomic`).
    """
    path = Path(path)
    n = len(xyz)
    comments = ["comment edgeagent site cloud, local site frame (metres, z up)"]
    if origin is not None:
        ox, oy, oz = origin.origin
        comments.append(f"comment site_origin {ox!r} {oy!r} {oz!r}")
        comments.append(f"comment crs {origin.crs}")
        if origin.wkt:
            comments.append(f"comment crs_wkt {' '.join(origin.wkt.split())}")
    for i, name in sorted((sources or {}).items()):
        comments.append(f"comment camera {int(i)} {name}")
    header = "\n".join(
        ["ply", "format binary_little_endian 1.0", *comments, f"element vertex {n}",
         "property float x", "property float y", "property float z",
         "property uchar red", "property uchar green", "property uchar blue",
         "property ushort point_source_id", "property double time", "end_header"]
    ) + "\n"
    rec = np.empty(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
                             ("point_source_id", "<u2"), ("time", "<f8")])
    xyz = np.asarray(xyz, np.float32)
    rec["x"], rec["y"], rec["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    rgb = np.asarray(rgb, np.uint8)
    rec["red"], rec["green"], rec["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    rec["point_source_id"], rec["time"] = _source_arrays(n, source_id, time_unix)
    with _atomic(path, overwrite=overwrite, parents=parents) as f:
        f.write(header.encode("utf-8"))
        f.write(rec.tobytes())


def read_ply_fields(path: str | os.PathLike) -> tuple[np.ndarray, list[str]]:
    """:func:`edgeagent.plyio.read_ply_fields` (the vertex records and the ``comment`` lines) with
    :class:`ExportError` naming the path for a file it cannot read."""
    return plyio.read_ply_fields(path, ExportError)


def read_ply(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a PLY written by :func:`write_ply` (or the older x y z red green blue layout):
    ``(xyz float32 (N,3), rgb uint8 (N,3))``, local site frame (m); :class:`ExportError` naming the path."""
    return plyio.read_ply(path, ExportError)


def _import_laspy():
    try:
        import laspy
    except ImportError:
        raise ExportError(
            "LAS export needs the optional dependency laspy: pip install 'edgeagent[las]' "
            "(or export PLY with --format ply)"
        ) from None
    return laspy


def _laz_backend(laspy: Any) -> Any:
    """laspy's lazrs backend, or :class:`ExportError` saying how to install it."""
    backend = laspy.LazBackend.Lazrs
    if not backend.is_available():
        raise ExportError("LAZ export needs laspy's lazrs backend: pip install 'laspy[lazrs]' "
                          "(or pip install 'edgeagent[las]'; or export LAS with --format las)")
    return backend


def las_wkt(origin: SiteOrigin) -> str:
    """The WKT that goes into the LAS CRS VLR: OGC WKT1 (GDAL's flavour, what LAStools, CloudCompare and
    older PDAL read) when the CRS has one, else WKT2 (a topocentric CRS), :data:`LOCAL_WKT` for ``local``."""
    crs = origin.pyproj_crs()
    if crs is None:
        return LOCAL_WKT
    from pyproj.exceptions import CRSError

    try:
        wkt = crs.to_wkt("WKT1_GDAL")
    except CRSError:  # a CRS WKT1 cannot hold
        wkt = None
    return wkt or crs.to_wkt("WKT2_2019")


def write_las(path: str | os.PathLike, xyz: np.ndarray, rgb: np.ndarray, origin: SiteOrigin,
              *, source_id: np.ndarray | None = None, time_unix: np.ndarray | None = None,
              sources: dict[int, str] | None = None, compress: bool = False,
              overwrite: bool = True, parents: bool = True) -> int:
    """LAS 1.4 (LAZ with ``compress``, laspy's lazrs backend) in point format 7: coordinates
    ``origin + xyz`` (float64, in the CRS), 1 mm scale, the origin as the header offset; RGB (16 bit);
    ``point_source_id`` from ``source_id`` with an ``edgeagent`` VLR mapping ids to names (``sources``);
    ``gps_time`` = ``time_unix`` as Adjusted Standard GPS time. The CRS is an OGC WKT VLR with the
    global-encoding WKT bit set (required for formats 6-10). Returns the point format (7). Raises
    :class:`ExportError` when laspy (or lazrs) is missing or a point lies too far from the origin."""
    laspy = _import_laspy()
    from laspy.vlrs.known import WktCoordinateSystemVlr

    backend = _laz_backend(laspy) if compress else None
    path = Path(path)
    point_format = 7
    header = laspy.LasHeader(version="1.4", point_format=point_format)
    header.offsets = np.asarray(origin.origin, np.float64)
    header.scales = np.array([LAS_SCALE] * 3)
    header.global_encoding.wkt = True
    header.global_encoding.gps_time_type = laspy.header.GpsTimeType.STANDARD
    header.generating_software = "edgeagent export"
    header.system_identifier = "edgeagent site cloud"
    header.vlrs.append(WktCoordinateSystemVlr(las_wkt(origin)))
    if sources:
        doc = json.dumps({"point_source_id": {str(k): v for k, v in sorted(sources.items())}}).encode("utf-8")
        header.vlrs.append(laspy.VLR(user_id=SOURCE_VLR[0], record_id=SOURCE_VLR[1],
                                     description="point_source_id -> camera", record_data=doc))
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
    sid, t = _source_arrays(len(local), source_id, time_unix)
    las.point_source_id = sid
    las.gps_time = np.where(t > 0, unix_to_gps_time(t), 0.0)
    # One return per point: LAS 1.4 readers (PDAL's checks) expect 1 <= return number <= number of returns.
    las.return_number = np.ones(len(local), np.uint8)
    las.number_of_returns = np.ones(len(local), np.uint8)
    with _atomic(path, overwrite=overwrite, parents=parents) as f:
        if compress:
            las.write(f, do_compress=True, laz_backend=backend)
        else:
            las.write(f, do_compress=False)
    return point_format


def read_cloud(path: str | os.PathLike) -> dict[str, Any]:
    """Read an export back (PLY, LAS or LAZ): ``xyz`` (N,3) float64 in the local site frame (LAS:
    the CRS coordinates minus the header offset, i.e. the origin), ``rgb`` (N,3) uint8, ``source_id``
    (N,) uint16 (zeros when absent) and ``sources`` (id -> camera name)."""
    path = Path(path)
    if path.suffix.lower() == ".ply":
        rec, comments = read_ply_fields(path)
        xyz, rgb = read_ply(path)
        names = rec.dtype.names or ()
        sid = np.asarray(rec["point_source_id"], np.uint16) if "point_source_id" in names else np.zeros(len(xyz), np.uint16)
        sources = {}
        for c in comments:
            w = c.split(maxsplit=2)
            if len(w) == 3 and w[0] == "camera" and w[1].isdigit():
                sources[int(w[1])] = w[2]
        return {"xyz": xyz.astype(np.float64), "rgb": rgb, "source_id": sid, "sources": sources}
    laspy = _import_laspy()
    try:
        las = laspy.read(path)
    except Exception as exc:  # noqa: BLE001 - laspy raises LaspyException and plain errors for a bad file; re-raised naming it
        raise ExportError(f"{path}: cannot read as LAS/LAZ ({exc})") from None
    h = las.header
    ints = np.stack([np.asarray(las.X), np.asarray(las.Y), np.asarray(las.Z)], axis=1).astype(np.float64)
    xyz = ints * np.asarray(h.scales, np.float64)
    rgb = (np.stack([np.asarray(las.red), np.asarray(las.green), np.asarray(las.blue)], axis=1) // 257).astype(np.uint8)
    sources = {}
    for v in h.vlrs:
        if getattr(v, "user_id", "") == SOURCE_VLR[0] and getattr(v, "record_id", None) == SOURCE_VLR[1]:
            with contextlib.suppress(ValueError, AttributeError):
                sources = {int(k): n for k, n in json.loads(bytes(v.record_data))["point_source_id"].items()}
    return {"xyz": xyz, "rgb": rgb, "source_id": np.asarray(las.point_source_id, np.uint16), "sources": sources}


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
    wkt = manifest.get("crs_wkt") or None
    if wkt is not None and not isinstance(wkt, str):
        raise ExportError(f"{path}: 'crs_wkt' must be a WKT string, got {wkt!r}")
    return SiteOrigin(o, str(crs or "local"), wkt)  # type: ignore[arg-type]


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
    except Exception as exc:  # noqa: BLE001 - pycolmap's C++ errors have no Python type of their own; re-raised naming the folder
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
            raise BadInputError(f"{out}: cannot tell the format from the file name; use --format ply, las or laz")
    if fmt not in FORMATS:
        raise BadInputError(f"unknown export format {fmt!r}; expected one of {', '.join(FORMATS)}")
    return fmt


def _export_settings(cfg: Any, max_age_s: float | None, stale: str | None) -> tuple[float | None, str]:
    """The max age (None: no limit) and stale policy: the arguments, else the config's ``[export]``."""
    section = getattr(cfg, "export", None)
    if max_age_s is None and section is not None:
        max_age_s = float(section.max_age_s)
    if stale is None:
        stale = str(getattr(section, "stale", "skip"))
    if max_age_s is not None and not (math.isfinite(max_age_s) and max_age_s >= 0):
        raise BadInputError(f"--max-age must be a finite number of seconds >= 0 (0: no limit), got {max_age_s!r}")
    if stale not in STALE_POLICIES:
        raise BadInputError(f"stale cloud policy {stale!r}: expected one of {', '.join(STALE_POLICIES)}")
    return (max_age_s or None), stale


def export_site_cloud(
    cfg: Any,
    out: str | os.PathLike,
    fmt: str | None = None,
    voxel: float | None = None,
    cameras: Sequence[str] | None = None,
    max_age_s: float | None = None,
    with_reference: bool = False,
    *,
    stale: str | None = None,
    force: bool = False,
    parents: bool = False,
    clock: Callable[[], float] = time.time,
) -> ExportResult:
    """Write the latest site cloud to ``out`` and describe it.

    ``cfg`` is a :class:`edgeagent.config.Config` (the database, ``site.aoi``, ``site.reference`` and
    ``[export]`` are read from it). ``fmt`` is ``ply``, ``las`` or ``laz`` (default: from the file
    name). ``voxel`` is a voxel edge in metres; ``cameras`` restricts to those names; ``max_age_s``
    (default ``export.max_age_s``; 0: no limit) is the age in seconds before ``clock()`` past which a
    camera's newest cloud is stale, and ``stale`` (default ``export.stale``) whether a stale camera is
    ``skip``-ped or ``include``-d: either way :attr:`ExportResult.warnings` names it with its age.
    ``with_reference`` adds the survey's sparse cloud (point_source_id 0); ``force`` replaces an
    existing file; ``parents`` creates a missing folder.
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
    max_age, policy = _export_settings(cfg, max_age_s, stale)
    if fmt in ("las", "laz"):
        laspy = _import_laspy()  # fail before any work
        if fmt == "laz":
            _laz_backend(laspy)
    origin = _reference_origin(cfg.site.reference)
    if fmt in ("las", "laz"):
        las_wkt(origin)  # an unknown CRS fails before any work too
    db = cfg.database_path
    now = float(clock())
    with StoreReader(db, clock=clock) as reader:
        known = [c.name for c in reader.cameras()]
        if cameras:
            unknown = [c for c in cameras if c not in known]
            if unknown:
                raise BadInputError(f"{db}: unknown camera(s) {', '.join(map(repr, unknown))}; "
                                    f"known: {', '.join(sorted(known)) or 'none'}")
        newest = reader.newest_clouds(cameras=cameras, max_age_s=None, now=now)
    ids = camera_ids(known)
    clouds, stale_list, warnings = [], [], []
    for c in newest:
        age = now - float(c.time)
        if max_age is not None and age > max_age:
            action = "included" if policy == "include" else "skipped"
            stale_list.append((c.camera, round(age, 1), action))
            warnings.append(f"camera {c.camera}: newest cloud is {age:.0f} s old (> max age {max_age:g} s), {action}")
            if policy != "include":
                continue
        clouds.append(c)
    parts_xyz = [c.xyz for c in clouds]
    parts_rgb = [c.rgb for c in clouds]
    parts_id = [np.full(len(c.xyz), ids[c.camera], np.uint16) for c in clouds]
    parts_t = [np.full(len(c.xyz), float(c.time), np.float64) for c in clouds]
    n_ref = 0
    if with_reference:
        ref_xyz, ref_rgb = _reference_points(cfg.site.reference)
        n_ref = len(ref_xyz)
        parts_xyz.append(ref_xyz.astype(np.float32))
        parts_rgb.append(ref_rgb)
        parts_id.append(np.zeros(n_ref, np.uint16))
        parts_t.append(np.zeros(n_ref, np.float64))
    if not clouds and n_ref == 0:
        which = f" for camera(s) {', '.join(cameras)}" if cameras else ""
        age = f" newer than {max_age:g} s" if max_age is not None and stale_list else ""
        raise ExportError(f"{db}: no cloud of an ok registration{which}{age} in the database; nothing to export"
                          + (f" ({'; '.join(warnings)})" if warnings else ""))
    xyz = np.concatenate(parts_xyz).astype(np.float32, copy=False)
    rgb = np.concatenate(parts_rgb).astype(np.uint8, copy=False)
    sid = np.concatenate(parts_id)
    t = np.concatenate(parts_t)
    aoi = tuple(cfg.site.aoi)
    if aoi:
        keep = crop_aoi(xyz, aoi)
        xyz, rgb, sid, t = xyz[keep], rgb[keep], sid[keep], t[keep]
    if voxel is not None:
        xyz, rgb, sid, t = _voxel_by_source(xyz, rgb, sid, t, voxel)
    if len(xyz) == 0:
        raise ExportError(f"no points left after cropping to site.aoi {list(aoi)!r}; nothing to export")
    sources = {ids[c.camera]: c.camera for c in clouds} | ({0: "survey"} if n_ref else {})
    point_format = None
    if fmt == "ply":
        write_ply(out, xyz, rgb, _with_wkt(origin), source_id=sid, time_unix=t, sources=sources,
                  overwrite=force, parents=parents)
    else:
        point_format = write_las(out, xyz, rgb, origin, source_id=sid, time_unix=t, sources=sources,
                                 compress=fmt == "laz", overwrite=force, parents=parents)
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
        camera_ids=dict(sorted(sources.items())),
        point_format=point_format,
        stale=tuple(stale_list),
        warnings=tuple(warnings),
    )


def _with_wkt(origin: SiteOrigin) -> SiteOrigin:
    """``origin`` with its WKT filled in from the label where pyproj knows it (PLY comments)."""
    if origin.wkt is not None:
        return origin
    try:
        crs = origin.pyproj_crs()
    except ExportError:  # a label pyproj does not know: PLY names it as it is (LAS refuses it)
        return origin
    return origin if crs is None else SiteOrigin(origin.origin, origin.crs, crs.to_wkt("WKT2_2019"))


def _voxel_by_source(xyz: np.ndarray, rgb: np.ndarray, sid: np.ndarray, t: np.ndarray, voxel_m: float):
    """:func:`edgeagent.cloudops.voxel_downsample` per point source, so a voxel point keeps one camera and its time."""
    out = [], [], [], []
    for s in np.unique(sid):
        m = sid == s
        v_xyz, v_rgb = voxel_downsample(xyz[m], rgb[m], voxel_m)
        # One time per source in an export (the newest cloud), so the voxel's time is that time.
        for part, arr in zip(out, (v_xyz, v_rgb, np.full(len(v_xyz), s, np.uint16),
                                   np.full(len(v_xyz), t[m][0] if m.any() else 0.0)), strict=True):
            part.append(arr)
    if not out[0]:
        return xyz, rgb, sid, t
    return tuple(np.concatenate(p) for p in out)
