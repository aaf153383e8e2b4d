"""A reference bundle that can be trusted: every file's size and SHA-256 in ``checksums.json``, and a
bounded-memory structural check of the COLMAP binaries before pycolmap is allowed to read them.

Why the structural check: pycolmap trusts the counts in a binary model, so a truncated
``points3D.bin`` makes it allocate for the count it declares (16.9 GB before ``std::bad_alloc`` was
measured) and a truncated ``cameras.bin`` can load and break every registration later. The walk here
reads only record headers, seeks over the arrays, and checks that the records end exactly at the end of
the file; it never holds more than one header in memory.

``seal(root)`` is called by every writer of a bundle when it finishes (build, import, describe,
georeference); ``verify(root)`` by ``edgeagent survey verify`` and by the daemon at start (hashes), and a
size-only :func:`verify` by every load. Errors are :class:`~edgeagent.errors.BundleError` (exit 2) naming
the file.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path

from edgeagent.errors import BundleError

__all__ = ["CHECKSUMS", "seal", "verify", "check_colmap_binary", "VerifyReport"]

CHECKSUMS = "checksums.json"
FORMAT = "edgeagent-checksums/1"

#: COLMAP camera model id -> number of parameters (colmap/src/colmap/sensor/models.h).
CAMERA_PARAMS = {0: 3, 1: 4, 2: 4, 3: 5, 4: 8, 5: 8, 6: 12, 7: 5, 8: 4, 9: 5, 10: 12, 11: 16, 12: 4, 13: 5,
                 14: 3, 15: 4, 16: 6, 17: 2}
_MAX_NAME = 4096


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


def check_colmap_binary(path: str | os.PathLike) -> int:
    """Walk ``cameras.bin``, ``images.bin`` or ``points3D.bin`` record by record (bounded memory) and
    return its record count; :class:`BundleError` naming the file on any inconsistency."""
    path = Path(path)
    r = _Reader(path)
    try:
        if path.name == "cameras.bin":
            n = r.count("cameras", 4 + 4 + 8 + 8)
            for _ in range(n):
                _cam_id, model, _w, _h = r.take("iiQQ", "a camera")
                if model not in CAMERA_PARAMS:
                    raise BundleError(f"{path}: unknown camera model id {model}: corrupt")
                r.skip(8 * CAMERA_PARAMS[model], "camera parameters")
        elif path.name == "images.bin":
            n = r.count("images", 4 + 8 * 7 + 4 + 1 + 8)
            for _ in range(n):
                r.take("i7di", "an image")
                r.name()
                (n2d,) = r.take("Q", "the number of 2D points")
                r.skip(24 * n2d, f"{n2d} 2D points")
        elif path.name == "points3D.bin":
            n = r.count("3D points", 8 + 24 + 3 + 8 + 8)
            for _ in range(n):
                track = r.take("Q3d3BdQ", "a 3D point")[-1]
                r.skip(8 * track, f"a track of {track} observations")
        else:
            raise ValueError(f"not a COLMAP binary this checks: {path.name}")
        r.end()
        return n
    finally:
        r.f.close()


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
    return report
