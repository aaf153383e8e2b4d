"""Printable site maps (matplotlib): scale bar, north arrow, legend, axes in the CRS, title and time span."""

from __future__ import annotations

import re

import cv2
import numpy as np

from edgeagent.maps import MapLayer, draw_site_map, nice_length, time_span


def test_nice_length_is_1_2_or_5_times_a_power_of_ten_near_a_fifth_of_the_span():
    assert nice_length(100.0) == 20.0
    assert nice_length(80.0) == 20.0 and nice_length(40.0) == 10.0 and nice_length(12.0) == 2.0
    assert nice_length(3000.0) == 500.0
    assert nice_length(0.0) == 1.0 and nice_length(float("nan")) == 1.0


def test_time_span_says_one_day_or_two():
    assert time_span([1800000000.0, 1800003600.0]) == "2027-01-15 08:00 - 09:00 UTC"
    assert time_span([1800000000.0, 1800000000.0 + 86400]) == "2027-01-15 08:00 - 2027-01-16 08:00 UTC"
    assert time_span([]) == "" and time_span([0.0]) == ""


def _layers():
    rng = np.random.default_rng(0)
    site = np.c_[rng.uniform(0, 80, (2000, 2)), rng.uniform(0, 12, 2000)]
    added = np.c_[rng.uniform(30, 34, (200, 2)), rng.uniform(0, 3, 200)]
    return [MapLayer("occupied now", site, (0.7, 0.7, 0.7)), MapLayer("added", added, (0.1, 0.62, 0.2), 3.0, z=3),
            MapLayer("removed", np.zeros((0, 3)), (0.85, 0.1, 0.1))]


def test_a_georeferenced_map_reads_easting_northing_with_scale_north_and_legend(tmp_path):
    out = draw_site_map(tmp_path / "m.svg", _layers(), title="Site changes since survey", subtitle="seen 08:00 - 09:00 UTC",
                        origin=(412300.0, 5312300.0, 120.0), crs="EPSG:25832")
    svg = out.read_text()
    texts = [re.sub(r"\s+", " ", t).strip() for t in re.findall(r"<text[^>]*>([^<]*)</text>", svg)]
    texts += [re.sub(r"\s+", " ", t).strip() for t in re.findall(r"<tspan[^>]*>([^<]*)</tspan>", svg)]
    joined = " | ".join(texts)
    assert "Site changes since survey" in joined and "seen 08:00 - 09:00 UTC" in joined
    assert "easting (m, EPSG:25832)" in joined and "northing (m, EPSG:25832)" in joined
    assert "20 m" in joined  # the scale bar over an 80 m wide site
    assert "N" in texts  # the north arrow
    assert "occupied now (2,000)" in joined and "added (200)" in joined and "removed" not in joined  # empty layers left out
    # Tick labels are eastings (412 3xx), not site-frame metres.
    assert any(re.fullmatch(r"412,3\d\d", t) for t in texts), texts


def test_a_local_map_is_a_printable_png_with_the_points_drawn(tmp_path):
    out = draw_site_map(tmp_path / "m.png", _layers(), title="t", side_view=True)
    img = cv2.imread(str(out))
    assert img is not None and img.shape[1] > img.shape[0]  # two panels side by side
    white = (img > 245).all(axis=2).mean()
    green = ((img[..., 1] > 120) & (img[..., 2] < 90) & (img[..., 0] < 90)).sum()
    assert white > 0.5 and green > 50  # white paper, the added voxels in green
