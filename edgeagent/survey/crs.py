"""Coordinate reference systems, through pyproj: ``--crs`` parsing, the site frame's CRS and conversions.

The site frame is a CRS minus a float64 ``origin`` (metres, z up), so float32 clouds keep millimetres:

* ``local``: no CRS at all (``--georef`` coordinates given as plain site metres, or no georeference);
* a projected CRS (``EPSG:25832``, a state plane, a national grid, UTM from ``--gps --utm``): site =
  CRS coordinates minus the rounded mean of the georeference items;
* a local topocentric CRS (``--gps`` without ``--utm``, or geographic ``--crs``): East-North-Up metres
  about a geodetic point (EPSG method 9837), written as a WKT2 ``PROJCRS`` that any PROJ-based tool
  (QGIS, PDAL, CloudCompare through GDAL) reads; its origin is 0.

Every conversion is pyproj's (PROJ); the only rule kept here is the UTM zone choice with the Norway and
Svalbard exceptions, which is a convention of the UTM/MGRS grid that PROJ does not pick for you.
"""

from __future__ import annotations

import functools
import re
from pathlib import Path
from typing import Any

import numpy as np

from edgeagent.errors import BadInputError

__all__ = [
    "LOCAL",
    "parse_crs",
    "crs_label",
    "crs_wkt",
    "frame_fields",
    "frame_crs",
    "utm_zone",
    "utm_epsg",
    "topocentric_crs",
    "transform",
    "geodetic_to",
    "to_geodetic",
    "rounded_origin",
]

#: The label of a site frame without a CRS.
LOCAL = "local"
#: WGS 84 geographic 3D (latitude, longitude degrees, ellipsoidal height metres): what EXIF GPS holds.
WGS84_3D = "EPSG:4979"


def _pyproj():
    import pyproj

    return pyproj


def parse_crs(text: str | None, what: str = "--crs") -> Any:
    """A CRS from user text -> ``pyproj.CRS``, or None for ``local``/``site``/empty.

    Accepts ``EPSG:nnnn``, any WKT, a PROJ string, OpenDroneMap's ``WGS84 UTM 32N`` form, or the path
    of a file holding one of these (an ESRI ``.prj``, a ``.wkt``). Raises :class:`BadInputError` naming
    ``what`` and the text when pyproj does not know it.
    """
    if text is None:
        return None
    t = str(text).strip()
    if not t or t.lower() in (LOCAL, "site"):
        return None
    m = re.fullmatch(r"wgs\s*84\s+utm\s+(\d{1,2})\s*([ns])", t.lower())
    if m and 1 <= int(m.group(1)) <= 60:
        t = f"EPSG:{(32600 if m.group(2) == 'n' else 32700) + int(m.group(1))}"
    elif len(t) < 4096 and "[" not in t and not t.startswith("+") and Path(t).is_file():
        try:
            t = Path(t).read_text(encoding="utf-8-sig").strip()
        except OSError as exc:
            raise BadInputError(f"{what}: cannot read {text} ({exc.strerror or exc})") from None
    pyproj = _pyproj()
    try:
        crs = pyproj.CRS.from_user_input(t)
    except pyproj.exceptions.CRSError as exc:
        raise BadInputError(
            f"{what}: {str(text)[:200]!r} is not a CRS pyproj knows ({exc}); give EPSG:nnnn, a WKT or a PROJ string"
        ) from None
    if t.startswith("+"):
        # A PROJ string that is an EPSG CRS becomes that CRS (its WKT then carries the EPSG ID).
        auth = crs.to_authority(min_confidence=70)
        if auth:
            crs = pyproj.CRS.from_authority(*auth)
    if crs.is_geocentric:
        raise BadInputError(f"{what}: {crs_label(crs)} is geocentric (ECEF); give a projected or geographic CRS")
    return crs


def crs_label(crs: Any) -> str:
    """``EPSG:nnnn`` when the CRS is an EPSG one, else its name; ``local`` for None."""
    if crs is None:
        return LOCAL
    auth = crs.to_authority(min_confidence=90)
    if auth:
        return f"{auth[0]}:{auth[1]}"
    return crs.name or "unnamed CRS"


def crs_wkt(crs: Any, version: str = "WKT2_2019") -> str | None:
    """Single-line WKT of ``crs`` (None for ``local``)."""
    return None if crs is None else crs.to_wkt(version, pretty=False)


def frame_fields(crs: Any, origin: Any) -> dict[str, Any]:
    """The ``reference.json`` frame fields: ``crs`` (label), ``crs_wkt`` (WKT2 or None) and the float64
    ``origin`` (3 numbers, in the CRS) that the site frame's coordinates are relative to."""
    return {"crs": crs_label(crs), "crs_wkt": crs_wkt(crs), "origin": [float(v) for v in np.asarray(origin, np.float64).reshape(3)]}


def frame_crs(frame: dict[str, Any], what: str = "reference.json") -> Any:
    """The ``pyproj.CRS`` of a manifest's frame fields (``crs_wkt`` first, else the ``crs`` label, as old
    bundles wrote ``EPSG:NNNN`` only), or None for ``local``."""
    wkt = frame.get("crs_wkt")
    if wkt:
        return parse_crs(wkt, f"{what} crs_wkt")
    crs = frame.get("crs", LOCAL)
    if isinstance(crs, int):
        crs = f"EPSG:{crs}"
    return parse_crs(str(crs or LOCAL), f"{what} crs")


def utm_zone(lat: float, lon: float) -> int:
    """The UTM zone number (1-60) of (lat, lon) degrees, with the grid's two exceptions: zone 32 covers
    3-12 E between 56 and 64 N (south-west Norway), and between 72 and 84 N (Svalbard) zones 31, 33, 35
    and 37 cover 0-9, 9-21, 21-33 and 33-42 E (32, 34 and 36 are not used)."""
    lon = (float(lon) + 180.0) % 360.0 - 180.0
    zone = int(np.floor((lon + 180.0) / 6.0)) % 60 + 1
    if 56.0 <= lat < 64.0 and 3.0 <= lon < 12.0:
        return 32
    if 72.0 <= lat < 84.0 and 0.0 <= lon < 42.0:
        for upper, z in ((9.0, 31), (21.0, 33), (33.0, 35), (42.0, 37)):
            if lon < upper:
                return z
    return zone


def utm_epsg(lat: float, lon: float) -> int:
    """EPSG code of the WGS 84 UTM zone holding (lat, lon): 326ZZ north, 327ZZ south (:func:`utm_zone`)."""
    return (32600 if lat >= 0 else 32700) + utm_zone(lat, lon)


def topocentric_crs(lat: float, lon: float, h: float) -> Any:
    """A WGS 84 topocentric CRS (East, North, Up metres) about ``lat``, ``lon`` (degrees) and ellipsoidal
    height ``h`` (metres): EPSG method 9837, geographic/topocentric conversion."""
    lat, lon, h = float(lat), float(lon), float(h)
    deg = 'ANGLEUNIT["degree",0.0174532925199433]'
    m = 'LENGTHUNIT["metre",1]'
    wkt = (
        f'PROJCRS["WGS 84 / topocentric ENU about {lat:.7f} {lon:.7f} {h:.3f}",'
        f'BASEGEOGCRS["WGS 84",DATUM["World Geodetic System 1984",ELLIPSOID["WGS 84",6378137,298.257223563,{m}]],'
        f'PRIMEM["Greenwich",0,{deg}],ID["EPSG",4979]],'
        f'CONVERSION["Topocentric",METHOD["Geographic/topocentric conversions",ID["EPSG",9837]],'
        f'PARAMETER["Latitude of topocentric origin",{lat!r},{deg},ID["EPSG",8834]],'
        f'PARAMETER["Longitude of topocentric origin",{lon!r},{deg},ID["EPSG",8835]],'
        f'PARAMETER["Ellipsoidal height of topocentric origin",{h!r},{m},ID["EPSG",8836]]],'
        f'CS[Cartesian,3],AXIS["topocentric East (U)",east,ORDER[1],{m}],'
        f'AXIS["topocentric North (V)",north,ORDER[2],{m}],AXIS["topocentric height (W)",up,ORDER[3],{m}]]'
    )
    return _pyproj().CRS.from_wkt(wkt)


@functools.lru_cache(maxsize=32)
def _transformer(src_wkt: str, dst_wkt: str) -> Any:
    pyproj = _pyproj()
    return pyproj.Transformer.from_crs(pyproj.CRS.from_wkt(src_wkt), pyproj.CRS.from_wkt(dst_wkt), always_xy=True)


def _as_crs(crs: Any) -> Any:
    return _pyproj().CRS.from_user_input(crs)


def transform(xyz: np.ndarray, src: Any, dst: Any) -> np.ndarray:
    """(N,3) coordinates from CRS ``src`` to CRS ``dst`` (``pyproj.CRS`` or user text), x/y in the
    traditional GIS order (easting/longitude first) and z passed through a 2D CRS unchanged. Raises
    :class:`BadInputError` when PROJ has no transformation or a point cannot be converted."""
    src, dst = _as_crs(src), _as_crs(dst)
    p = np.atleast_2d(np.asarray(xyz, np.float64))
    if src == dst:
        return p.copy()
    t = _transformer(src.to_wkt(), dst.to_wkt())
    x, y, z = t.transform(p[:, 0], p[:, 1], p[:, 2], errcheck=False)
    out = np.column_stack([x, y, z]).astype(np.float64)
    if not np.isfinite(out).all():
        raise BadInputError(f"coordinates cannot be converted from {crs_label(src)} to {crs_label(dst)} "
                            f"(outside the CRS's area, or no transformation known to PROJ)")
    return out


def geodetic_to(crs: Any, lla: np.ndarray) -> np.ndarray:
    """(N,3) latitude, longitude (degrees), WGS 84 ellipsoidal height (m) -> (N,3) coordinates in ``crs``."""
    lla = np.atleast_2d(np.asarray(lla, np.float64))
    return transform(lla[:, [1, 0, 2]], WGS84_3D, crs)


def to_geodetic(crs: Any, xyz: np.ndarray) -> np.ndarray:
    """(N,3) coordinates in ``crs`` -> (N,3) latitude, longitude (degrees), WGS 84 ellipsoidal height (m)."""
    lon_lat_h = transform(xyz, crs, WGS84_3D)
    return lon_lat_h[:, [1, 0, 2]]


def rounded_origin(xyz: np.ndarray) -> np.ndarray:
    """The site origin for items at ``xyz`` (N,3) in a projected CRS: their mean rounded to the metre
    (float64), so the site frame's coordinates stay small and the origin is a readable number."""
    return np.round(np.asarray(xyz, np.float64).reshape(-1, 3).mean(axis=0))
