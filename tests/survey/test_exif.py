"""EXIF writer: exif_app1 + insert_exif read back by our reader, by ffprobe and by pycolmap."""

from __future__ import annotations

import shutil
import struct
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from edgeagent.survey.exif import ExifInfo, exif_app1, insert_exif, read_exif

W, H = 160, 120
INFO = ExifInfo(
    latitude=31.23041234567,
    longitude=121.47376543219,
    altitude=53.7254,
    focal_mm=9.084121,
    focal_35mm=24.0,
    make="edgeagent",
    model="edgeagent sim",
)


def _jpeg() -> bytes:
    img = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    return buf.tobytes()


def _segments(jpeg: bytes) -> list[bytes]:
    """The header segments (marker + payload) up to start of scan."""
    out, i = [], 2
    while jpeg[i + 1] != 0xDA:
        (n,) = struct.unpack(">H", jpeg[i + 2 : i + 4])
        out.append(jpeg[i : i + 2 + n])
        i += 2 + n
    return out


def _write(tmp_path: Path, info: ExifInfo, name: str = "a.jpg", **kw) -> Path:
    p = tmp_path / name
    p.write_bytes(insert_exif(_jpeg(), exif_app1(info, W, H, **kw)))
    return p


@pytest.mark.parametrize(
    "lat, lon, alt",
    [
        (31.23041234567, 121.47376543219, 53.7254),
        (-33.8567844, -151.2152967, -12.3456),  # south, west, below the reference
        (0.0, 0.0, 0.0),
        (10.0 + 59 / 60 + 59.9999999 / 3600, -179.9999999999, 8848.86),  # seconds round up to 60: carry
    ],
)
def test_written_exif_reads_back(tmp_path, lat, lon, alt):
    info = ExifInfo(lat, lon, alt, INFO.focal_mm, INFO.focal_35mm, INFO.make, INFO.model)
    back = read_exif(_write(tmp_path, info))
    assert back.has_gps and back.has_focal
    assert back.latitude == pytest.approx(lat, abs=1e-9)
    assert back.longitude == pytest.approx(lon, abs=1e-9)
    assert back.altitude == pytest.approx(alt, abs=1e-3)
    assert back.focal_mm == INFO.focal_mm and back.focal_35mm == 24.0
    assert (back.make, back.model) == ("edgeagent", "edgeagent sim")


def test_insertion_keeps_the_pixels_and_the_jfif_header(tmp_path):
    plain = _jpeg()
    with_exif = insert_exif(plain, exif_app1(INFO, W, H))
    assert np.array_equal(cv2.imdecode(np.frombuffer(with_exif, np.uint8), cv2.IMREAD_COLOR),
                          cv2.imdecode(np.frombuffer(plain, np.uint8), cv2.IMREAD_COLOR))  # fmt: skip
    segs = _segments(with_exif)
    # OpenCV writes a JFIF APP0 first; it stays first and the Exif APP1 follows it.
    assert segs[0][4:9] == b"JFIF\x00" and segs[1][4:10] == b"Exif\x00\x00"
    # A second insertion replaces the first Exif segment instead of adding one.
    moved = ExifInfo(latitude=-1.5, longitude=2.5, altitude=3.0, focal_35mm=50.0)
    again = insert_exif(with_exif, exif_app1(moved, W, H))
    assert sum(s[4:10] == b"Exif\x00\x00" for s in _segments(again)) == 1
    (tmp_path / "b.jpg").write_bytes(again)
    back = read_exif(tmp_path / "b.jpg")
    assert back.latitude == pytest.approx(-1.5) and back.focal_35mm == 50.0 and back.focal_mm is None
    assert back.make == "" and len(again) == len(with_exif) - len(exif_app1(INFO, W, H)) + len(
        exif_app1(moved, W, H)
    )
    # No JFIF header: the segment goes right after SOI.
    bare = b"\xff\xd8" + b"".join(_segments(plain)[1:]) + plain[2 + sum(map(len, _segments(plain))) :]
    assert _segments(insert_exif(bare, exif_app1(INFO, W, H)))[0][4:10] == b"Exif\x00\x00"


def test_fields_left_out_read_as_absent(tmp_path):
    back = read_exif(_write(tmp_path, ExifInfo(focal_35mm=35.0)))
    assert not back.has_gps and back.altitude is None and back.focal_mm is None and back.focal_35mm == 35.0
    gps_only = read_exif(_write(tmp_path, ExifInfo(latitude=1.0, longitude=2.0), "g.jpg"))
    assert gps_only.has_gps and gps_only.altitude is None and not gps_only.has_focal


def test_malformed_or_absent_exif_reads_as_empty(tmp_path):
    good = _write(tmp_path, INFO).read_bytes()
    app1_at = good.index(b"Exif\x00\x00")
    # Byte-order mark destroyed, IFD0 offset pointing past the end: nothing usable, no exception.
    for patch_at, patch in ((app1_at + 6, b"XX"), (app1_at + 10, b"\xff\xff\xff\x7f")):
        bad = tmp_path / "bad.jpg"
        bad.write_bytes(good[:patch_at] + patch + good[patch_at + len(patch) :])
        assert read_exif(bad) == ExifInfo()
    # Cut anywhere in the segment: never an exception, and never a wrong position.
    for cut in range(app1_at, app1_at + 400, 7):
        (tmp_path / "cut.jpg").write_bytes(good[:cut])
        info = read_exif(tmp_path / "cut.jpg")
        assert info.latitude is None or info.latitude == pytest.approx(INFO.latitude, abs=1e-9)
    (tmp_path / "plain.jpg").write_bytes(_jpeg())
    assert read_exif(tmp_path / "plain.jpg") == ExifInfo() == read_exif(tmp_path / "absent.jpg")
    with pytest.raises(ValueError, match="not a JPEG"):
        insert_exif(b"\x89PNG\r\n", exif_app1(INFO, W, H))
    with pytest.raises(ValueError, match="truncated"):
        insert_exif(good[: app1_at + 20], exif_app1(INFO, W, H))
    with pytest.raises(ValueError, match="latitude"):
        exif_app1(ExifInfo(latitude=91.0, longitude=0.0), W, H)


@pytest.mark.skipif(shutil.which("ffprobe") is None, reason="ffprobe not installed")
def test_ffprobe_reads_the_same_tags(tmp_path):
    """An independent reader: libavcodec's EXIF parser, through ffprobe's frame tags."""
    p = _write(tmp_path, INFO, sensor_width_mm=13.2)
    out = subprocess.run(["ffprobe", "-v", "error", "-show_frames", "-show_entries", "frame_tags", str(p)],
                         capture_output=True, text=True, check=True).stdout  # fmt: skip
    tags = {
        k.removeprefix("TAG:"): v.strip()
        for k, v in (ln.split("=", 1) for ln in out.splitlines() if "=" in ln)
    }

    def dms(text: str) -> float:
        d, m, s = (float(n) / float(dd) for n, dd in (part.strip().split(":") for part in text.split(",")))
        return d + m / 60 + s / 3600

    assert tags["Make"] == "edgeagent" and tags["Model"] == "edgeagent sim"
    assert (
        tags["GPSLatitudeRef"] == "N" and tags["GPSLongitudeRef"] == "E" and tags["GPSMapDatum"] == "WGS-84"
    )
    assert dms(tags["GPSLatitude"]) == pytest.approx(INFO.latitude, abs=1e-9)
    assert dms(tags["GPSLongitude"]) == pytest.approx(INFO.longitude, abs=1e-9)
    assert tags["GPSAltitude"] == "537254:10000" and tags["GPSAltitudeRef"] == "0"
    assert tags["FocalLength"] == "9084121:1000000" and tags["FocalLengthIn35mmFilm"] == "24"
    assert (tags["PixelXDimension"], tags["PixelYDimension"]) == (str(W), str(H))
    assert tags["FocalPlaneResolutionUnit"] == "3"  # centimetres: W px over 1.32 cm


def test_pycolmap_takes_its_focal_prior_and_gps_from_the_written_exif(tmp_path):
    """Another independent reader (COLMAP through OpenImageIO): what `survey build` imports."""
    import pycolmap

    f35_only = ExifInfo(INFO.latitude, INFO.longitude, INFO.altitude, None, 24.0)
    mm_only = ExifInfo(INFO.latitude, INFO.longitude, INFO.altitude, 9.084121)
    for name, info in (("f35", f35_only), ("mm", mm_only)):
        (tmp_path / name).mkdir()
        _write(tmp_path / name, info, sensor_width_mm=13.2)
        db = tmp_path / f"{name}.db"
        pycolmap.Database.open(db).close()
        pycolmap.import_images(db, tmp_path / name, options=pycolmap.ImageReaderOptions())
        d = pycolmap.Database.open(db)
        try:
            (cam,), (prior,) = d.read_all_cameras(), d.read_all_pose_priors()
        finally:
            d.close()
        assert cam.has_prior_focal_length
        if name == "f35":
            # COLMAP's 35 mm equivalent is by the diagonal: f = f35 / 43.27 mm x diagonal in pixels.
            assert cam.params[0] == pytest.approx(24.0 / 43.27 * np.hypot(W, H), rel=1e-9)
        else:
            # FocalLength on a sensor W px / 1.32 cm wide (the focal plane resolution).
            assert cam.params[0] == pytest.approx(9.084121 / 13.2 * W, rel=1e-6)
        lat, lon, alt = np.asarray(prior.position)
        assert (lat, lon) == pytest.approx((INFO.latitude, INFO.longitude), abs=1e-9)
        assert alt == pytest.approx(INFO.altitude, abs=1e-3)  # OpenImageIO keeps it as a float32


def test_datetime_original_and_accuracy_tags_round_trip(tmp_path):
    import cv2

    from edgeagent.survey.exif import ExifInfo, exif_app1, insert_exif, read_exif

    ok, buf = cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))
    info = ExifInfo(latitude=55.7, longitude=13.2, altitude=40.0, focal_mm=4.3, datetime_original="2026:03:02 10:00:04")
    p = tmp_path / "a.jpg"
    p.write_bytes(insert_exif(buf.tobytes(), exif_app1(info, 8, 8)))
    back = read_exif(p)
    assert back.datetime_original == "2026:03:02 10:00:04" and back.gps_std_xy is None
    # DJI's RTK standard deviations live in the XMP packet.
    xmp = b'<x:xmpmeta><rdf:Description drone-dji:RtkStdLon="0.012" drone-dji:RtkStdLat="0.016" drone-dji:RtkStdHgt="0.03"/>'
    data = p.read_bytes()
    p.write_bytes(data[:2] + b"\xff\xe1" + (len(xmp) + 31).to_bytes(2, "big") + b"http://ns.adobe.com/xap/1.0/\x00" + xmp + data[2:])
    back = read_exif(p)
    assert back.gps_std_z == pytest.approx(0.03) and back.gps_std_xy == pytest.approx(np.hypot(0.012, 0.016) / np.sqrt(2))
    assert back.latitude == pytest.approx(55.7)


LUND_01 = Path("/work/shared/data/lund/images/01.jpg")


@pytest.mark.skipif(not LUND_01.is_file(), reason="lund photos not present")
def test_real_phone_exif_reads_its_gps_and_focal():
    """A real iPhone photo (big-endian TIFF inside APP1, GPS as degree/minute/second rationals)."""
    e = read_exif(LUND_01)
    assert e.latitude == pytest.approx(55 + 41 / 60 + 53.4 / 3600, abs=1e-9)
    assert e.longitude == pytest.approx(13 + 11 / 60 + 43.4 / 3600, abs=1e-9)
    assert e.altitude == pytest.approx(37.0)
    assert e.focal_mm == pytest.approx(4.3) and e.focal_35mm == pytest.approx(35.0)
    assert e.gps_problem() is None and e.has_gps and e.has_focal
