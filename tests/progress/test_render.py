"""The progress picture (edgeagent.progress.render): a real IFC's elements (written and read with ifcopenshell)
drawn with known statuses, the PNG read back and its pixels held against the colours, through the data-to-pixel
maps that render_progress returns.

The scene (site metres): a slab under everything; a column on the slab's far (north-west) half, whose top a
whole-face painter's order would lose under the slab's big top triangles; a short box, hidden in the oblique
view (from the south-east) behind a tall column standing south-east of it; an upper slab over a column (the
plan shows the upper one)."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.image import imread

from edgeagent.progress.ifc import read_ifc
from edgeagent.progress.render import STATUS_COLOURS, oblique_basis, render_progress, shade
from tests.progress.ifc_maker import make_ifc

SCENE = [
    ("IfcSlab", "slab", (-4.0, -4.0, -0.3), (12.0, 12.0, 0.0), "built"),
    ("IfcColumn", "far", (0.0, 4.0, 0.0), (2.0, 6.0, 3.0), "partly built"),
    ("IfcColumn", "short", (6.0, 0.0, 0.0), (8.0, 2.0, 1.0), "not built"),
    ("IfcColumn", "tall", (8.5, -2.5, 0.0), (10.5, -0.5, 8.0), "unseen"),
    ("IfcColumn", "under", (6.0, 6.0, 0.0), (8.0, 8.0, 3.0), "built"),
    ("IfcSlab", "upper", (5.0, 5.0, 3.0), (9.0, 9.0, 3.3), "not built"),
]


def _rgb(c) -> np.ndarray:
    return np.round(np.asarray(c) * 255.0)


@pytest.fixture(scope="module")
def drawn(tmp_path_factory):
    root = tmp_path_factory.mktemp("render")
    plan = read_ifc(make_ifc(root / "scene.ifc", [s[:4] for s in SCENE]))
    status = {s[1]: s[4] for s in SCENE}
    statuses = [status[e.name] for e in plan.elements]
    pic = render_progress(root / "scene.png", plan.elements, statuses, title="scene.ifc", subtitle="test",
                          behind=[None] * len(statuses))
    img = imread(pic.path)[:, :, :3] * 255.0
    return plan, pic, img


def _at(img, px) -> np.ndarray:
    col, row = (int(np.floor(v)) for v in np.asarray(px).ravel())
    return img[row, col]


def test_the_png_is_what_the_picture_says(drawn):
    _, pic, img = drawn
    assert pic.path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert img.shape[:2] == (pic.size[1], pic.size[0])
    a, b = pic.plan_box, pic.oblique_box
    assert a[2] <= b[0]  # the plan on the left, the oblique view on the right


def test_the_plan_shows_each_footprint_centre_in_its_status_colour(drawn):
    _, pic, img = drawn
    expect = {"slab": "built", "far": "partly built", "short": "not built", "tall": "unseen",
              # The upper slab lies over the column below it: its colour at their shared centre.
              "under": "not built", "upper": "not built"}
    for _cls, name, lo, hi, _ in SCENE:
        centre = ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2)
        px = pic.plan_pixel([centre])[0]
        a = pic.plan_box
        assert a[0] <= px[0] < a[2] and a[1] <= px[1] < a[3], name
        np.testing.assert_allclose(_at(img, px), _rgb(STATUS_COLOURS[expect[name]]), atol=2.0, err_msg=name)


def test_the_oblique_view_has_every_status_colour_and_paints_near_over_far(drawn):
    _, pic, img = drawn
    c0, r0, c1, r1 = pic.oblique_box
    panel = img[r0:r1, c0:c1].reshape(-1, 3)
    for status in {s[4] for s in SCENE}:
        hits = np.all(np.abs(panel - _rgb(STATUS_COLOURS[status])) <= 2.0, axis=1).sum()
        assert hits >= 50, (status, hits)  # the tops, unshaded
    # The far column's top stands over the slab's far half: painted after the slab, it shows.
    np.testing.assert_allclose(_at(img, pic.oblique_pixel([(1.0, 5.0, 3.0)])), _rgb(STATUS_COLOURS["partly built"]),
                               atol=2.0)
    np.testing.assert_allclose(_at(img, pic.oblique_pixel([(7.0, 7.0, 3.3)])), _rgb(STATUS_COLOURS["not built"]),
                               atol=2.0)
    # The short box's top lies behind the tall column (south-east of it): one of the tall one's faces shows.
    got = _at(img, pic.oblique_pixel([(7.0, 1.0, 1.0)]))
    faces = [_rgb(np.asarray(STATUS_COLOURS["unseen"]) * shade(np.array([n]))[0])
             for n in ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, 1.0))]
    assert min(np.abs(got - f).max() for f in faces) <= 2.0, (got, faces)


def test_the_view_and_the_shade():
    b = oblique_basis()
    np.testing.assert_allclose(b @ b.T, np.eye(3), atol=1e-12)
    # From the south-east (x east, y north), 35 degrees up: towards the viewer is +x, -y, up.
    np.testing.assert_allclose(b[2], [np.cos(np.radians(35)) / np.sqrt(2), -np.cos(np.radians(35)) / np.sqrt(2),
                                      np.sin(np.radians(35))], atol=1e-12)
    assert b[0, 2] == pytest.approx(0.0) and b[1, 2] > 0  # screen right is level; up is up
    s = shade(np.array([[0, 0, 1.0], [1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]]))
    assert s[0] == 1.0 and s.min() >= 0.35 and s[1] != s[2] and s[1] < 1.0 and s[2] < 1.0
