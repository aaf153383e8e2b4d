"""EXIF GPS out of range (a latitude of 999 reached SfM and failed 50 s later with a PROJ error naming no
image): refused at scan time, the image named with the value; `survey georef --gps` names it too."""

from __future__ import annotations

import struct

import cv2
import numpy as np
import pytest

from edgeagent.errors import BadInputError
from edgeagent.survey.build import Progress, build_survey, scan_images
from edgeagent.survey.exif import ExifInfo, exif_app1, insert_exif, read_exif


def _jpeg(lat: float = 45.0, lon: float = 10.0, *, degrees: tuple[int, int] | None = None, seed: int = 0) -> bytes:
    img = np.random.default_rng(seed).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    app1 = exif_app1(ExifInfo(latitude=lat, longitude=lon, altitude=50.0, focal_mm=9.0), 160, 120)
    if degrees is not None:  # what a corrupt tag holds: the writer refuses to make one
        old, new = struct.pack("<II", int(lat), 1), struct.pack("<II", *degrees)
        assert app1.count(old) == 1
        app1 = app1.replace(old, new)
    return insert_exif(buf.tobytes(), app1)


@pytest.mark.parametrize(("lat", "lon", "alt", "named"), [
    (999.0, 10.0, None, "latitude 999"), (-90.5, 10.0, None, "latitude -90.5"), (45.0, 180.5, None, "longitude 180.5"),
    (float("nan"), 10.0, None, "latitude nan"), (45.0, 10.0, 1e7, "altitude 1e+07 m"), (45.0, 10.0, float("inf"), "altitude inf"),
])
def test_gps_problem_names_the_value(lat, lon, alt, named):
    problem = ExifInfo(latitude=lat, longitude=lon, altitude=alt).gps_problem()
    assert problem is not None and named in problem
    assert ExifInfo(latitude=90.0, longitude=-180.0, altitude=-400.0).gps_problem() is None
    assert ExifInfo().gps_problem() is None  # no GPS: nothing wrong with it


def test_an_image_with_latitude_999_is_skipped_and_named_at_scan(tmp_path):
    d = tmp_path / "imgs"
    d.mkdir()
    (d / "good.jpg").write_bytes(_jpeg())
    (d / "bad.jpg").write_bytes(_jpeg(degrees=(999, 1)))
    assert read_exif(d / "bad.jpg").latitude == pytest.approx(999.0)  # the reader reports what is there
    usable, skipped = scan_images(d)
    assert usable == ["good.jpg"]
    assert skipped == [{"name": "bad.jpg", "reason": "EXIF GPS latitude 999 is out of range (-90 to 90)"}]
    # the build stops at scan, naming the image, before any SfM
    with pytest.raises(BadInputError, match=r"1 usable survey image\(s\), at least 2 .*skipped: bad\.jpg"):
        build_survey(d, tmp_path / "ref", progress=Progress(quiet=True))
    assert not (tmp_path / "ref").exists()
