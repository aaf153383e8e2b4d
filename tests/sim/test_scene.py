"""The scene's column formwork (edgeagent.sim.scene): an open-topped shell of four walls around the column it
shutters, standing at stage 0 and struck at stage 1; seen through the real renderer's ray casts."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.sim.render import Renderer
from edgeagent.sim.scene import FORMWORK_WALL_M, SLAB_TOP, build_site, formwork_walls
from edgeagent.sim.textures import TextureBank

FORMS = ("column_formwork_5_0", "column_formwork_5_2", "column_formwork_5_4")


def _boxes(site, label):
    return [b for b in site.boxes if b.label == label]


@pytest.mark.parametrize("seed", [0, 1])
def test_each_column_form_is_four_walls_around_its_column_as_tall_and_open_at_the_top(seed):
    site = build_site(seed)
    assert {b.label for b in site.boxes if b.label.startswith("column_formwork")} == set(FORMS)
    for form in FORMS:
        walls = _boxes(site, form)
        (column,) = _boxes(site, form.replace("column_formwork_", "column_"))
        assert len(walls) == 4 and all(w.material == "formwork" and (w.first, w.last) == (0, 0) for w in walls)
        assert len({w.tint for w in walls}) == 1
        lo, hi = np.min([w.lo for w in walls], 0), np.max([w.hi for w in walls], 0)
        # Its outer footprint 0.72 m square about the column (0.5 m, from stage 1), as tall, on the slab.
        np.testing.assert_allclose(hi - lo, [0.72, 0.72, column.hi[2] - column.lo[2]], atol=1e-9)
        np.testing.assert_allclose((lo + hi)[:2] / 2, (np.array(column.lo) + column.hi)[:2] / 2, atol=1e-9)
        assert lo[2] == column.lo[2] == SLAB_TOP and column.first == 1 and not column.present(0)
        # No wall reaches into the column's body, and each is FORMWORK_WALL_M thick across its face.
        for w in walls:
            overlap = np.minimum(w.hi, column.hi) - np.maximum(w.lo, column.lo)
            assert np.any(overlap[:2] <= 1e-9), (w, column)
            assert min(np.subtract(w.hi, w.lo)[:2]) == pytest.approx(FORMWORK_WALL_M)
        # The four walls do not overlap one another.
        for a in range(4):
            for b in range(a + 1, 4):
                ov = np.minimum(walls[a].hi, walls[b].hi) - np.maximum(walls[a].lo, walls[b].lo)
                assert np.any(ov <= 1e-9), (walls[a], walls[b])


def test_formwork_walls_leave_the_column_s_footprint_open():
    walls = formwork_walls((0.0, 0.0, 0.0), (0.5, 0.5, 2.0), 0.1)
    area = sum((h[0] - lo[0]) * (h[1] - lo[1]) for lo, h in walls)
    assert area == pytest.approx(0.7 * 0.7 - 0.5 * 0.5)
    assert {(lo[2], h[2]) for lo, h in walls} == {(0.0, 2.0)}


@pytest.fixture(scope="module")
def renderers():
    site = build_site(1)
    bank = TextureBank(1)
    return site, {st: Renderer(site, st, bank, np.array([0.3, -0.4, 0.8]), shadows=False) for st in (0, 1)}


@pytest.mark.parametrize("form", FORMS)
def test_a_ray_down_the_middle_of_the_form_reaches_the_slab_and_at_stage_1_the_cast_column(renderers, form):
    site, rend = renderers
    (column,) = _boxes(site, form.replace("column_formwork_", "column_"))
    walls = _boxes(site, form)
    cx, cy = (np.array(column.lo) + column.hi)[:2] / 2
    top = column.hi[2]
    down = np.array([[0.0, 0.0, -1.0]] * 3)
    # Straight down the middle and 0.2 m off it (inside the 0.5 m opening): through the open top to the slab.
    origins = np.array([[cx, cy, 30.0], [cx + 0.2, cy, 30.0], [cx, cy - 0.2, 30.0]])
    t, box, _ = rend[0].cast(origins, down)
    np.testing.assert_allclose(30.0 - t, SLAB_TOP, atol=1e-4)
    assert {site.boxes[b].label for b in box} == {"slab"}
    # Onto the wall's top: the form, at the column's height.
    t, box, _ = rend[0].cast(np.array([[cx + 0.3, cy, 30.0]]), down[:1])
    assert site.boxes[box[0]].label == form and 30.0 - t[0] == pytest.approx(top, abs=1e-4)
    # A ray into the opening at 45 degrees, through its centre, meets the far wall's inner face (the column's +x
    # face) half the opening below the top: inside the form.
    t, box, n = rend[0].cast(np.array([[cx - 10.0, cy, top + 10.0]]), np.array([[1.0, 0.0, -1.0]]))
    assert box[0] in [site.boxes.index(w) for w in walls] and abs(n[0, 0]) > 0.99
    assert top + 10.0 - t[0] == pytest.approx(top - 0.25, abs=1e-4) and cx - 10.0 + t[0] == pytest.approx(column.hi[0])
    # Stage 1: the form is struck and the column cast in its place: the same rays hit the column's top.
    t, box, _ = rend[1].cast(origins, down)
    np.testing.assert_allclose(30.0 - t, top, atol=1e-4)
    assert {site.boxes[b].label for b in box} == {column.label}
