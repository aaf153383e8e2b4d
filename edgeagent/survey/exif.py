"""EXIF of survey photos: GPS position, its accuracy and focal length, nothing else.

The reader is Pillow's (``getexif()`` with the Exif and GPS IFDs: either byte order, any image format
Pillow reads); only DJI's RTK accuracy, which lives in the XMP packet rather than EXIF, is found in the
file's header bytes here. The writer builds the same few tags (little-endian TIFF, exact rationals) for
the simulator's survey photos.
"""

from __future__ import annotations

import contextlib
import math
import os
import struct
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import ExifTags, Image

__all__ = ["ExifInfo", "read_exif", "exif_app1", "insert_exif"]

#: The farthest an EXIF GPS altitude may be from its reference (m): a survey camera is not in orbit.
MAX_GPS_ALTITUDE_M = 100_000.0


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
    #: The receiver's own 1-sigma estimate of the fix (metres): EXIF GPSHPositioningError (horizontal), or
    #: DJI's XMP ``RtkStdLon``/``RtkStdLat``/``RtkStdHgt`` (RTK drones); None where the photo has none.
    gps_std_xy: float | None = None
    gps_std_z: float | None = None
    #: DateTimeOriginal, ``YYYY:MM:DD HH:MM:SS`` (camera clock): the capture order.
    datetime_original: str | None = None

    @property
    def has_gps(self) -> bool:
        return self.latitude is not None and self.longitude is not None

    @property
    def has_focal(self) -> bool:
        return bool(self.focal_mm) or bool(self.focal_35mm)

    def gps_problem(self) -> str | None:
        """Why this image's EXIF GPS cannot be a position (None: it can, or it has none): a latitude outside
        [-90, 90], a longitude outside [-180, 180], an altitude beyond +-:data:`MAX_GPS_ALTITUDE_M`, or a
        value that is not finite (a corrupt tag, which PROJ would refuse only deep inside SfM)."""
        if not self.has_gps:
            return None
        lat, lon, alt = float(self.latitude), float(self.longitude), self.altitude  # type: ignore[arg-type]
        if not (math.isfinite(lat) and -90.0 <= lat <= 90.0):
            return f"EXIF GPS latitude {lat:g} is out of range (-90 to 90)"
        if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
            return f"EXIF GPS longitude {lon:g} is out of range (-180 to 180)"
        if alt is not None and not (math.isfinite(alt) and abs(alt) <= MAX_GPS_ALTITUDE_M):
            return f"EXIF GPS altitude {alt:g} m is out of range (-{MAX_GPS_ALTITUDE_M:g} to {MAX_GPS_ALTITUDE_M:g})"
        return None


def _floats(value: object) -> list[float] | None:
    """A Pillow tag value (a rational, a number or a tuple of them) as floats; None where it is none of
    these or a rational has a zero denominator (Pillow reads those as NaN)."""
    items = value if isinstance(value, tuple | list) else (value,)
    try:
        out = [float(v) for v in items]
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return out if out else None


def _dms(value: object, ref: object, negative: str) -> float | None:
    parts = _floats(value)
    if parts is None:
        return None
    parts = parts + [0.0, 0.0]
    deg = parts[0] + parts[1] / 60.0 + parts[2] / 3600.0
    return -deg if isinstance(ref, str) and ref.strip().upper().startswith(negative) else deg


def _text(value: object) -> str:
    if isinstance(value, bytes):
        value = value.split(b"\x00", 1)[0].decode("latin-1")
    return value.strip("\x00 ").strip() if isinstance(value, str) else ""


def _positive(value: object) -> float | None:
    v = _floats(value)
    return v[0] if v and math.isfinite(v[0]) and v[0] > 0 else None


def read_exif(path: str | os.PathLike) -> ExifInfo:
    """EXIF GPS and focal length of an image (Pillow's ``getexif()`` with its Exif and GPS IFDs); an empty
    :class:`ExifInfo` when there is none or it is malformed."""
    try:
        with warnings.catch_warnings():
            # Pillow warns "Corrupt EXIF data" and reads what it can; a malformed tag reads as absent here.
            warnings.simplefilter("ignore")
            with Image.open(Path(path)) as img:
                exif = img.getexif()
                sub = exif.get_ifd(ExifTags.IFD.Exif)
                gps = exif.get_ifd(ExifTags.IFD.GPSInfo)
        with open(Path(path), "rb") as fh:
            head = fh.read(256 * 1024)  # the XMP packet sits in the header segments, before the scan
    except (OSError, SyntaxError, ValueError, struct.error, Image.DecompressionBombError):
        # Pillow raises these for unreadable files and corrupt TIFF structures inside APP1.
        return ExifInfo()
    lat = _dms(gps.get(2), gps.get(1), "S")
    lon = _dms(gps.get(4), gps.get(3), "W")
    alt = None
    alt_v = _floats(gps.get(6))
    if alt_v:
        alt = alt_v[0]
        ref = gps.get(5)
        if ref in (1, b"\x01") or (isinstance(ref, bytes | tuple | list) and len(ref) and ref[0] == 1):
            alt = -alt
    std_xy, std_z = _xmp_rtk_std(head)
    if std_xy is None:
        std_xy = _positive(gps.get(0x1F))
    when = _text(sub.get(0x9003))
    return ExifInfo(
        latitude=lat,
        longitude=lon,
        altitude=alt,
        focal_mm=_positive(sub.get(0x920A)),
        focal_35mm=_positive(sub.get(0xA405)),
        make=_text(exif.get(0x010F)),
        model=_text(exif.get(0x0110)),
        gps_std_xy=std_xy,
        gps_std_z=std_z,
        datetime_original=when or None,
    )


def _xmp_rtk_std(data: bytes) -> tuple[float | None, float | None]:
    """DJI's RTK standard deviations from the XMP packet (attributes or elements), metres."""
    import re

    vals = {}
    for key in ("RtkStdLon", "RtkStdLat", "RtkStdHgt"):
        m = re.search(rb"drone-dji:" + key.encode() + rb'(?:="|>)\s*([-+0-9.eE]+)', data)
        if m:
            with contextlib.suppress(ValueError):
                vals[key] = float(m.group(1))
    xy = float(np.hypot(vals["RtkStdLon"], vals["RtkStdLat"]) / np.sqrt(2)) if {"RtkStdLon", "RtkStdLat"} <= vals.keys() else None
    z = vals.get("RtkStdHgt")
    return (xy if xy and xy > 0 else None), (z if z and z > 0 else None)


# -- writer ----------------------------------------------------------------------------------------------

#: GPS seconds are written as a rational over this denominator: 1e-6 arc second is 0.03 mm on the ground.
_SECONDS_DENOMINATOR = 1_000_000
#: Altitude and focal length denominators: 0.1 mm of altitude, 1e-6 mm of focal length.
_ALTITUDE_DENOMINATOR = 10_000
_FOCAL_DENOMINATOR = 1_000_000


def _ascii(text: str) -> tuple[int, int, bytes]:
    raw = text.encode("ascii") + b"\x00"
    return 2, len(raw), raw


def _rationals(pairs: list[tuple[int, int]]) -> tuple[int, int, bytes]:
    for num, den in pairs:
        if not (0 <= num < 2**32 and 0 < den < 2**32):
            raise ValueError(f"EXIF rational {num}/{den} out of range")
    return 5, len(pairs), b"".join(struct.pack("<II", num, den) for num, den in pairs)


def _rational(value: float, denominator: int) -> tuple[int, int, bytes]:
    return _rationals([(round(value * denominator), denominator)])


def _dms_rationals(deg: float) -> tuple[int, int, bytes]:
    # Whole degrees and minutes, seconds to 1e-6: computed from one integer so that a value rounding up
    # to 60 seconds carries into the minutes.
    total = round(abs(deg) * 3600 * _SECONDS_DENOMINATOR)
    d, rest = divmod(total, 3600 * _SECONDS_DENOMINATOR)
    m, s = divmod(rest, 60 * _SECONDS_DENOMINATOR)
    return _rationals([(d, 1), (m, 1), (s, _SECONDS_DENOMINATOR)])


def _ifd(entries: dict[int, tuple[int, int, bytes]], offset: int) -> bytes:
    """One little-endian IFD placed at TIFF ``offset``: entries (sorted by tag), a zero next-IFD pointer,
    then the values longer than 4 bytes (word aligned)."""
    n = len(entries)
    data_at = offset + 2 + 12 * n + 4
    table, data = [struct.pack("<H", n)], b""
    for tag in sorted(entries):
        typ, count, raw = entries[tag]
        if len(raw) <= 4:
            table.append(struct.pack("<HHI", tag, typ, count) + raw.ljust(4, b"\x00"))
        else:
            table.append(struct.pack("<HHII", tag, typ, count, data_at + len(data)))
            data += raw + b"\x00" * (len(raw) % 2)
    table.append(struct.pack("<I", 0))
    return b"".join(table) + data


def exif_app1(info: ExifInfo, width: int, height: int, *, sensor_width_mm: float | None = None) -> bytes:
    """A complete JPEG APP1 ``Exif`` segment (marker and length included) holding ``info``.

    IFD0: Make, Model (when given) and the Exif and GPS sub-IFD pointers; Exif IFD: ExifVersion 0232,
    DateTimeOriginal (when given),
    FocalLength (mm, rational), FocalLengthIn35mmFilm (mm, a SHORT: rounded to whole millimetres),
    PixelXDimension/PixelYDimension (``width`` x ``height`` pixels), and with ``sensor_width_mm`` the focal
    plane resolution (pixels per centimetre, square pixels) from which a reader recovers the focal length
    in pixels from FocalLength; GPS IFD (when ``info`` has latitude and longitude): version 2.3, N/S and E/W references with degrees, minutes and seconds to 1e-6 arc
    second, altitude (m, rational to 0.1 mm, below-reference flag when negative), map datum WGS-84.
    Fields that are ``None`` are left out. Raises ValueError for values EXIF cannot hold.
    """
    exif: dict[int, tuple[int, int, bytes]] = {
        0x9000: (7, 4, b"0232"),
        0xA002: (4, 1, struct.pack("<I", int(width))),
        0xA003: (4, 1, struct.pack("<I", int(height))),
    }
    if info.datetime_original:
        exif[0x9003] = _ascii(info.datetime_original)
    if info.focal_mm:
        exif[0x920A] = _rational(info.focal_mm, _FOCAL_DENOMINATOR)
    if info.focal_35mm:
        f35 = round(info.focal_35mm)
        if not 0 < f35 < 2**16:
            raise ValueError(f"EXIF FocalLengthIn35mmFilm {info.focal_35mm} mm out of range")
        exif[0xA405] = (3, 1, struct.pack("<H", f35))
    if sensor_width_mm:
        px_per_cm = _rational(width / (sensor_width_mm / 10.0), _FOCAL_DENOMINATOR)
        exif[0xA20E] = exif[0xA20F] = px_per_cm
        exif[0xA210] = (3, 1, struct.pack("<H", 3))  # resolution unit: centimetre
    gps: dict[int, tuple[int, int, bytes]] = {}
    if info.has_gps:
        if not (-90.0 <= info.latitude <= 90.0 and -180.0 <= info.longitude <= 180.0):
            raise ValueError(
                f"EXIF GPS position {info.latitude}, {info.longitude} is not a latitude, longitude"
            )
        gps = {
            0x0000: (1, 4, bytes([2, 3, 0, 0])),
            0x0001: _ascii("N" if info.latitude >= 0 else "S"),
            0x0002: _dms_rationals(info.latitude),
            0x0003: _ascii("E" if info.longitude >= 0 else "W"),
            0x0004: _dms_rationals(info.longitude),
            0x0012: _ascii("WGS-84"),
        }
        if info.altitude is not None:
            gps[0x0005] = (1, 1, bytes([1 if info.altitude < 0 else 0]))
            gps[0x0006] = _rational(abs(info.altitude), _ALTITUDE_DENOMINATOR)
    ifd0: dict[int, tuple[int, int, bytes]] = {0x8769: (4, 1, b"\x00" * 4)}
    if info.make:
        ifd0[0x010F] = _ascii(info.make)
    if info.model:
        ifd0[0x0110] = _ascii(info.model)
    if gps:
        ifd0[0x8825] = (4, 1, b"\x00" * 4)
    # Lay out IFD0, then the Exif IFD, then the GPS IFD; pointers are known once the sizes are.
    ifd0_size = len(_ifd(ifd0, 8))
    exif_at = 8 + ifd0_size
    exif_bytes = _ifd(exif, exif_at)
    gps_at = exif_at + len(exif_bytes)
    ifd0[0x8769] = (4, 1, struct.pack("<I", exif_at))
    if gps:
        ifd0[0x8825] = (4, 1, struct.pack("<I", gps_at))
    tiff = (
        b"II*\x00" + struct.pack("<I", 8) + _ifd(ifd0, 8) + exif_bytes + (_ifd(gps, gps_at) if gps else b"")
    )
    payload = b"Exif\x00\x00" + tiff
    if len(payload) + 2 > 0xFFFF:
        raise ValueError(f"EXIF segment of {len(payload)} bytes exceeds the 64 KiB APP1 limit")
    return b"\xff\xe1" + struct.pack(">H", len(payload) + 2) + payload


def insert_exif(jpeg: bytes, app1: bytes) -> bytes:
    """``jpeg`` with the APP1 segment ``app1`` (from :func:`exif_app1`) spliced in near the start.

    Any existing Exif APP1 is dropped. The new segment goes right after SOI, or after a leading JFIF APP0
    where there is one (what OpenCV writes), so that the file stays a valid JFIF as well as Exif.
    Raises ValueError when ``jpeg`` is not a JPEG or its header segments are truncated.
    """
    if jpeg[:2] != b"\xff\xd8":
        raise ValueError("not a JPEG (no start-of-image marker)")
    segments, i = [], 2
    while True:
        if i + 4 > len(jpeg) or jpeg[i] != 0xFF:
            raise ValueError(f"malformed JPEG header at byte {i}")
        marker = jpeg[i + 1]
        if marker in (0xDA, 0xD9):  # start of scan / end of image: the rest is copied as it is
            break
        (length,) = struct.unpack(">H", jpeg[i + 2 : i + 4])
        if length < 2 or i + 2 + length > len(jpeg):
            raise ValueError(f"truncated JPEG segment 0x{marker:02X} at byte {i}")
        seg = jpeg[i : i + 2 + length]
        if not (marker == 0xE1 and seg[4:10] == b"Exif\x00\x00"):
            segments.append(seg)
        i += 2 + length
    at = 1 if segments and segments[0][1] == 0xE0 and segments[0][4:9] == b"JFIF\x00" else 0
    return b"\xff\xd8" + b"".join(segments[:at]) + app1 + b"".join(segments[at:]) + jpeg[i:]
