"""A reference bundle that can be trusted: every file's size and SHA-256 in ``checksums.json``, and a
bounded-memory structural and value check of the COLMAP binaries before pycolmap is allowed to read them.

Why the structural check: pycolmap trusts the counts in a binary model, so a truncated
``points3D.bin`` makes it allocate for the count it declares (16.9 GB before ``std::bad_alloc`` was
measured) and a truncated ``cameras.bin`` can load and break every registration later. The walk here
reads only record headers, seeks over the arrays, and checks that the records end exactly at the end of
the file; it never holds more than one header in memory. Checksums only say a file is the one sealed: a
bundle damaged and then re-sealed (or written so by a bad build) is caught by the value checks, on every
record header (all five binaries, ``rigs.bin`` and ``frames.bin`` included) and on the arrays the daemon
reads (:func:`check_arrays`): coordinates finite and within :data:`MAX_COORD_M` of the site frame's origin,
rotations unit quaternions, camera sizes, focal lengths, principal points and distortion plausible, global
descriptors finite unit rows.

``seal(root)`` is called by every writer of a bundle when it finishes (build, import, describe,
georeference); ``verify(root)`` by ``edgeagent survey verify`` and by the daemon at start (hashes), and a
size-only :func:`verify` by every load. Errors are :class:`~edgeagent.errors.BundleError` (exit 2) naming
the file.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path

from edgeagent.errors import BundleError

__all__ = ["CHECKSUMS", "seal", "verify", "check_colmap_binary", "check_arrays", "VerifyReport", "MAX_COORD_M"]

CHECKSUMS = "checksums.json"
FORMAT = "edgeagent-checksums/1"

#: COLMAP camera model id -> number of parameters (colmap/src/colmap/sensor/models.h).
CAMERA_PARAMS = {0: 3, 1: 4, 2: 4, 3: 5, 4: 8, 5: 8, 6: 12, 7: 5, 8: 4, 9: 5, 10: 12, 11: 16, 12: 4, 13: 5,
                 14: 3, 15: 4, 16: 6, 17: 2}
#: COLMAP camera model id -> how many focal lengths lead its parameters (the principal point follows them);
#: the models not listed here (newer ones) get the finiteness checks only.
CAMERA_FOCALS = {0: 1, 1: 2, 2: 1, 3: 1, 4: 2, 5: 2, 6: 2, 7: 2, 8: 1, 9: 1, 10: 2, 11: 2, 12: 1, 13: 2, 14: 1, 15: 2}
_MAX_NAME = 4096
#: No coordinate of a bundle (site frame, metres) is farther than this from its origin: a site is not 1000 km
#: across (a georeferenced bundle keeps the CRS offset in reference.json's origin, not in the points).
MAX_COORD_M = 1e6
#: Image sizes (px), focal lengths (x the long side) and distortion coefficients a real camera stays inside.
MAX_IMAGE_PX = 100_000
MAX_FOCAL_X_SIDE = 100.0
MAX_DISTORTION = 100.0
#: How far from 1 a stored rotation quaternion's norm may be (COLMAP writes them normalised).
QUAT_TOLERANCE = 1e-3
_CORRUPT = "corrupt; rebuild or restore the bundle"


@dataclass
class VerifyReport:
    """What :func:`verify` checked: files hashed or sized, and whether the bundle had checksums at all."""

    root: Path
    files: int = 0
    bytes: int = 0
    sealed: bool = True
    hashed: bool = False
    notes: list[str] = field(default_factory=list)


def _bundle_files(root: Path) -> list[Path]:
    out = []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        for name in sorted(filenames):
            if name.startswith(".") or (Path(dirpath) == root and name == CHECKSUMS):
                continue
            out.append(Path(dirpath) / name)
    return out


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def seal(root: str | os.PathLike) -> Path:
    """Write ``root/checksums.json`` (size and SHA-256 of every file of the bundle); returns its path."""
    root = Path(root)
    files = {p.relative_to(root).as_posix(): {"size": p.stat().st_size, "sha256": _sha256(p)} for p in _bundle_files(root)}
    doc = {"format": FORMAT, "files": files}
    tmp = root / f".{CHECKSUMS}.tmp"
    tmp.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
    tmp.replace(root / CHECKSUMS)
    return root / CHECKSUMS


class _Reader:
    """Sequential reads of little-endian fields with a named failure at the first short read."""

    def __init__(self, path: Path):
        self.path = path
        self.f = open(path, "rb")  # noqa: SIM115 - closed by the caller
        self.size = path.stat().st_size

    def take(self, fmt: str, what: str) -> tuple:
        n = struct.calcsize("<" + fmt)
        data = self.f.read(n)
        if len(data) != n:
            raise BundleError(f"{self.path}: truncated at byte {self.f.tell()} (reading {what}): the COLMAP model is corrupt; rebuild or restore the bundle")
        return struct.unpack("<" + fmt, data)

    def skip(self, nbytes: int, what: str) -> None:
        here = self.f.tell()
        if here + nbytes > self.size:
            raise BundleError(f"{self.path}: {what} declares {nbytes} bytes at byte {here} but the file has {self.size}: truncated or corrupt")
        self.f.seek(nbytes, os.SEEK_CUR)

    def count(self, what: str, min_record: int) -> int:
        (n,) = self.take("Q", f"the number of {what}")
        room = self.size - self.f.tell()
        if n * min_record > room:
            raise BundleError(f"{self.path}: declares {n} {what} (at least {n * min_record} bytes) but only {room} bytes follow: truncated or corrupt")
        return n

    def name(self) -> None:
        for _ in range(_MAX_NAME):
            c = self.f.read(1)
            if not c:
                raise BundleError(f"{self.path}: truncated inside an image name")
            if c == b"\0":
                return
        raise BundleError(f"{self.path}: an image name longer than {_MAX_NAME} bytes: corrupt")

    def end(self) -> None:
        extra = self.size - self.f.tell()
        if extra:
            raise BundleError(f"{self.path}: {extra} unexpected bytes after the last record: corrupt")


def _finite(values: tuple[float, ...] | list[float]) -> bool:
    return all(math.isfinite(v) for v in values)


def _fmt(values: tuple[float, ...] | list[float]) -> str:
    return "[" + ", ".join(f"{v:.6g}" for v in values) + "]"


def _check_pose(path: Path, what: str, q: tuple[float, ...], t: tuple[float, ...]) -> None:
    """A stored rigid pose (unit quaternion w, x, y, z and a translation in metres) that can be true."""
    if not _finite(q) or abs(math.sqrt(sum(v * v for v in q)) - 1.0) > QUAT_TOLERANCE:
        raise BundleError(f"{path}: {what}: rotation {_fmt(q)} is not a unit quaternion: {_CORRUPT}")
    if not _finite(t) or max(abs(v) for v in t) > MAX_COORD_M:
        raise BundleError(f"{path}: {what}: translation {_fmt(t)} is not finite or farther than {MAX_COORD_M:g} m: "
                          f"{_CORRUPT}")


def _check_camera(path: Path, cam_id: int, model: int, w: int, h: int, params: tuple[float, ...]) -> None:
    """Plausible intrinsics: a real image size, finite parameters, positive focal lengths below
    :data:`MAX_FOCAL_X_SIDE` x the long side, the principal point on the image, bounded distortion."""
    what = f"camera {cam_id} (model {model}, {w} x {h} px)"
    if not (1 <= w <= MAX_IMAGE_PX and 1 <= h <= MAX_IMAGE_PX):
        raise BundleError(f"{path}: {what}: the image size is not plausible (1 to {MAX_IMAGE_PX} px): {_CORRUPT}")
    if not _finite(params):
        raise BundleError(f"{path}: {what}: parameters {_fmt(params)} are not finite: {_CORRUPT}")
    nf = CAMERA_FOCALS.get(model)
    if nf is None:
        return
    fmax = MAX_FOCAL_X_SIDE * max(w, h)
    for f in params[:nf]:
        if not 0.0 < f <= fmax:
            raise BundleError(f"{path}: {what}: focal length {f:.6g} px is not plausible (0 < f <= {fmax:g}): {_CORRUPT}")
    cx, cy = params[nf], params[nf + 1]
    if not (0.0 <= cx <= w and 0.0 <= cy <= h):
        raise BundleError(f"{path}: {what}: principal point ({cx:.6g}, {cy:.6g}) is off the image: {_CORRUPT}")
    extra = params[nf + 2:]
    if extra and max(abs(v) for v in extra) > MAX_DISTORTION:
        raise BundleError(f"{path}: {what}: distortion {_fmt(extra)} is not plausible (|k| <= {MAX_DISTORTION:g}): "
                          f"{_CORRUPT}")


def check_colmap_binary(path: str | os.PathLike) -> int:
    """Walk ``cameras.bin``, ``images.bin``, ``points3D.bin``, ``rigs.bin`` or ``frames.bin`` record by
    record (bounded memory), checking each record's values (module docstring), and return its record count;
    :class:`BundleError` naming the file and the record on any inconsistency."""
    path = Path(path)
    r = _Reader(path)
    try:
        if path.name == "cameras.bin":
            n = r.count("cameras", 4 + 4 + 8 + 8)
            for _ in range(n):
                cam_id, model, w, h = r.take("iiQQ", "a camera")
                if model not in CAMERA_PARAMS:
                    raise BundleError(f"{path}: unknown camera model id {model}: corrupt")
                params = r.take(f"{CAMERA_PARAMS[model]}d", "camera parameters")
                _check_camera(path, cam_id, model, w, h, params)
        elif path.name == "images.bin":
            n = r.count("images", 4 + 8 * 7 + 4 + 1 + 8)
            for _ in range(n):
                image = r.take("i7di", "an image")
                _check_pose(path, f"image {image[0]}", image[1:5], image[5:8])
                r.name()
                (n2d,) = r.take("Q", "the number of 2D points")
                r.skip(24 * n2d, f"{n2d} 2D points")
        elif path.name == "points3D.bin":
            n = r.count("3D points", 8 + 24 + 3 + 8 + 8)
            for _ in range(n):
                point = r.take("Q3d3BdQ", "a 3D point")
                xyz, error, track = point[1:4], point[7], point[-1]
                if not _finite(xyz) or max(abs(v) for v in xyz) > MAX_COORD_M:
                    raise BundleError(f"{path}: 3D point {point[0]}: coordinates {_fmt(xyz)} are not finite or farther "
                                      f"than {MAX_COORD_M:g} m: {_CORRUPT}")
                if not (math.isfinite(error) and (error >= 0.0 or error == -1.0)):  # -1: COLMAP's "not computed"
                    raise BundleError(f"{path}: 3D point {point[0]}: reprojection error {error!r} is neither a finite "
                                      f"non-negative number nor -1: {_CORRUPT}")
                r.skip(8 * track, f"a track of {track} observations")
        elif path.name == "rigs.bin":
            n = r.count("rigs", 4 + 4 + 4 + 4)
            for _ in range(n):
                rig_id, n_sensors, _ref_type, _ref_id = r.take("IIiI", "a rig")
                if n_sensors < 1 or (n_sensors - 1) * 9 > r.size - r.f.tell():
                    raise BundleError(f"{path}: rig {rig_id} declares {n_sensors} sensors: truncated or corrupt")
                for _ in range(n_sensors - 1):
                    _type, sensor_id, has_pose = r.take("iIB", "a rig sensor")
                    if has_pose > 1:
                        raise BundleError(f"{path}: rig {rig_id}: sensor {sensor_id} has a pose flag {has_pose}: {_CORRUPT}")
                    if has_pose:
                        pose = r.take("7d", "a sensor pose")
                        _check_pose(path, f"rig {rig_id} sensor {sensor_id}", pose[:4], pose[4:])
        elif path.name == "frames.bin":
            n = r.count("frames", 4 + 4 + 8 * 7 + 4)
            for _ in range(n):
                frame = r.take("II7dI", "a frame")
                _check_pose(path, f"frame {frame[0]}", frame[2:6], frame[6:9])
                r.skip(16 * frame[-1], f"{frame[-1]} frame data ids")
        else:
            raise ValueError(f"not a COLMAP binary this checks: {path.name}")
        r.end()
        return n
    finally:
        r.f.close()


def check_arrays(root: str | os.PathLike) -> None:
    """The values of the bundle's arrays the daemon uses: ``features.npz`` keypoints finite and its 3D
    points finite within :data:`MAX_COORD_M`; ``descriptors.npy`` (when there) finite unit rows, one per
    image. Bounded by those arrays' size; :class:`BundleError` naming the file, the array and the rows."""
    import numpy as np

    root = Path(root)
    fpath = root / "features.npz"
    if fpath.is_file():
        try:
            with np.load(fpath, allow_pickle=False) as z:
                for key, limit in (("keypoints", None), ("points_xyz", MAX_COORD_M)):
                    if key not in z.files:
                        continue
                    a = np.asarray(z[key], np.float64)
                    bad = ~np.isfinite(a) if limit is None else ~(np.abs(a) <= limit)
                    if bad.any():
                        rows = np.unique(np.nonzero(bad)[0])[:5].tolist()
                        raise BundleError(f"{fpath}: {key} rows {rows} are not finite" + (
                            "" if limit is None else f" or farther than {limit:g} m") + f": {_CORRUPT}")
        except (OSError, ValueError, EOFError) as exc:
            raise BundleError(f"{fpath}: cannot read features ({type(exc).__name__}: {exc})") from None
    dpath = root / "descriptors.npy"
    if dpath.is_file():
        from edgeagent.errors import RetrievalError
        from edgeagent.retrieval.base import check_descriptor_matrix

        try:
            n_images = len(json.loads((root / "reference.json").read_text())["images"])
        except (OSError, ValueError, KeyError, TypeError):
            n_images = None  # the manifest's own check names it
        try:
            d = np.load(dpath, mmap_mode="r", allow_pickle=False)
            if n_images is not None and (d.ndim != 2 or d.shape[0] != n_images):
                raise BundleError(f"{dpath}: shape {d.shape} does not match {n_images} images; rerun 'edgeagent survey describe'")
            check_descriptor_matrix(np.asarray(d), str(dpath))
        except RetrievalError as exc:
            raise BundleError(f"{exc}: {_CORRUPT} (or rerun 'edgeagent survey describe')") from None
        except (OSError, ValueError, EOFError, SyntaxError) as exc:
            raise BundleError(f"{dpath}: unreadable global descriptors ({type(exc).__name__}: {exc})") from None


def verify(root: str | os.PathLike, *, hashes: bool = True) -> VerifyReport:
    """Check a bundle against its ``checksums.json`` (sizes always, SHA-256 with ``hashes``) and walk its
    COLMAP binaries. A bundle written before checksums existed gets the structural checks and a note."""
    root = Path(root)
    report = VerifyReport(root=root, hashed=hashes)
    if not root.is_dir():
        raise BundleError(f"{root}: no reference bundle here (not a folder)")
    if not (root / "reference.json").is_file():
        raise BundleError(f"{root / 'reference.json'}: missing (not a reference bundle; make one with 'edgeagent survey build')")
    cpath = root / CHECKSUMS
    listed: dict[str, dict] = {}
    if cpath.is_file():
        try:
            doc = json.loads(cpath.read_text())
            listed = doc["files"]
            if doc.get("format") != FORMAT or not isinstance(listed, dict):
                raise ValueError(f"format {doc.get('format')!r}")
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise BundleError(f"{cpath}: unreadable checksums ({exc})") from None
    else:
        report.sealed = False
        report.notes.append(f"{cpath.name} missing: written before checksums existed; run `edgeagent survey verify --seal {root}` once")
    for rel, want in sorted(listed.items()):
        p = root / rel
        if not p.is_file():
            raise BundleError(f"{p}: missing (listed in {CHECKSUMS})")
        size = p.stat().st_size
        if size != want.get("size"):
            raise BundleError(f"{p}: {size} bytes, {CHECKSUMS} says {want.get('size')}: truncated or replaced")
        if hashes and _sha256(p) != want.get("sha256"):
            raise BundleError(f"{p}: SHA-256 differs from {CHECKSUMS}: the file is corrupt or was changed after the build")
        report.files += 1
        report.bytes += size
    sparse = root / "sparse"
    for part in ("cameras.bin", "images.bin", "points3D.bin"):
        p = sparse / part
        if not p.is_file():
            raise BundleError(f"{p}: missing (the bundle's COLMAP model)")
        check_colmap_binary(p)
    for part in ("rigs.bin", "frames.bin"):  # written by COLMAP 3.12 and later; read by pycolmap when there
        if (sparse / part).is_file():
            check_colmap_binary(sparse / part)
    check_arrays(root)
    return report
