"""A tiny JPEG EXIF reader: GPS position and focal length, nothing else (no new dependency).

Reads the APP1 ``Exif`` segment of a JPEG, walks IFD0, the Exif sub-IFD and the GPS sub-IFD of the
TIFF structure (either byte order) and returns the few tags a survey needs.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path

__all__ = ["ExifInfo", "read_exif"]

_TYPE_SIZES = {1: 1, 2: 1, 3: 2, 4: 4, 5: 8, 7: 1, 9: 4, 10: 8, 11: 4, 12: 8}


@dataclass(frozen=True)
class ExifInfo:
    """EXIF facts of one image. Latitude/longitude in degrees (WGS84, north/east positive), altitude in
    metres above the reference the camera used (usually mean sea level); focal length in millimetres."""

    latitude: float | None = None
    longitude: float | None = None
    altitude: float | None = None
    focal_mm: float | None = None
    focal_35mm: float | None = None
    make: str = ""
    model: str = ""

    @property
    def has_gps(self) -> bool:
        return self.latitude is not None and self.longitude is not None

    @property
    def has_focal(self) -> bool:
        return bool(self.focal_mm) or bool(self.focal_35mm)


def _app1_exif(data: bytes) -> bytes | None:
    if data[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker in (0xD9, 0xDA):  # end of image / start of scan: no more metadata
            return None
        if 0xD0 <= marker <= 0xD7 or marker == 0x01:
            i += 2
            continue
        length = struct.unpack(">H", data[i + 2 : i + 4])[0]
        seg = data[i + 4 : i + 2 + length]
        if marker == 0xE1 and seg[:6] == b"Exif\x00\x00":
            return seg[6:]
        i += 2 + length
    return None


def _read_ifd(tiff: bytes, offset: int, endian: str) -> dict[int, object]:
    tags: dict[int, object] = {}
    if offset + 2 > len(tiff):
        return tags
    (count,) = struct.unpack(endian + "H", tiff[offset : offset + 2])
    for k in range(count):
        e = offset + 2 + 12 * k
        if e + 12 > len(tiff):
            break
        tag, typ, n = struct.unpack(endian + "HHI", tiff[e : e + 8])
        size = _TYPE_SIZES.get(typ)
        if size is None:
            continue
        total = size * n
        if total <= 4:
            raw = tiff[e + 8 : e + 8 + total]
        else:
            (ptr,) = struct.unpack(endian + "I", tiff[e + 8 : e + 12])
            raw = tiff[ptr : ptr + total]
        if len(raw) < total:
            continue
        if typ == 2:
            tags[tag] = raw.split(b"\x00", 1)[0].decode("latin-1").strip()
        elif typ in (5, 10):
            fmt = "I" if typ == 5 else "i"
            vals = struct.unpack(endian + fmt * (2 * n), raw)
            tags[tag] = [vals[2 * j] / vals[2 * j + 1] if vals[2 * j + 1] else 0.0 for j in range(n)]
        elif typ in (1, 7):
            tags[tag] = list(raw)
        else:
            fmt = {3: "H", 4: "I", 9: "i", 11: "f", 12: "d"}[typ]
            tags[tag] = list(struct.unpack(endian + fmt * n, raw))
    return tags


def _dms(value: object, ref: object, negative: str) -> float | None:
    if not isinstance(value, list) or len(value) < 1:
        return None
    parts = list(value) + [0.0, 0.0]
    deg = float(parts[0]) + float(parts[1]) / 60.0 + float(parts[2]) / 3600.0
    return -deg if isinstance(ref, str) and ref.upper().startswith(negative) else deg


def read_exif(path: str | os.PathLike) -> ExifInfo:
    """EXIF GPS and focal length of a JPEG; an empty :class:`ExifInfo` when there is none or it is malformed."""
    try:
        with open(Path(path), "rb") as fh:
            data = fh.read(256 * 1024)  # EXIF sits in the first 64 KiB (APP1 size limit) after SOI/APP0
    except OSError:
        return ExifInfo()
    tiff = _app1_exif(data)
    if not tiff or len(tiff) < 8:
        return ExifInfo()
    endian = {b"II": "<", b"MM": ">"}.get(tiff[:2])
    if endian is None:
        return ExifInfo()
    try:
        (ifd0_off,) = struct.unpack(endian + "I", tiff[4:8])
        ifd0 = _read_ifd(tiff, ifd0_off, endian)
        exif = _read_ifd(tiff, int(ifd0[0x8769][0]), endian) if 0x8769 in ifd0 else {}
        gps = _read_ifd(tiff, int(ifd0[0x8825][0]), endian) if 0x8825 in ifd0 else {}
    except (struct.error, IndexError, TypeError, ValueError):
        return ExifInfo()
    lat = _dms(gps.get(2), gps.get(1), "S")
    lon = _dms(gps.get(4), gps.get(3), "W")
    alt = None
    if isinstance(gps.get(6), list) and gps[6]:
        alt = float(gps[6][0])
        ref = gps.get(5)
        if isinstance(ref, list) and ref and ref[0] == 1:
            alt = -alt
    focal = exif.get(0x920A)
    f35 = exif.get(0xA405)
    return ExifInfo(
        latitude=lat,
        longitude=lon,
        altitude=alt,
        focal_mm=float(focal[0]) if isinstance(focal, list) and focal and focal[0] > 0 else None,
        focal_35mm=float(f35[0]) if isinstance(f35, list) and f35 and f35[0] > 0 else None,
        make=str(ifd0.get(0x010F, "")),
        model=str(ifd0.get(0x0110, "")),
    )
