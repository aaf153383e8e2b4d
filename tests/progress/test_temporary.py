"""Temporary work standing where an element is planned (edgeagent.progress.status: the hollow and low-top rules)
on real SiteModels fused from synthetic clouds, against the elements of a real IFC file.

Hollow: a column (0.5 m square, its faces inside voxels, so its top has a core voxel at 0.25 m) planned on a
slab; one model holds the cast column, the other a formwork shell 0.72 m square around its place, open at the
top, seen by a camera straight above (that sees into the shell, down to the slab inside it) and an oblique
camera (that sees two of the shell's outer faces). Low top: a slab planned with its top at 3.8 m; one model
holds it, the other deck formwork 0.25 m lower (a slab's thickness), both seen from above with depth noise.

The simulator's own column formwork (edgeagent.sim.scene: an open-topped shell, 0.11 m walls on the faces of the
column it shutters): the small site's geometry ray cast by the simulator's renderer from the three crane
cameras' mounts (ground-truth depth, no noise), fused, and judged against the sim's own plan (gt/plan.ifc):
at stage 0 the form stands where ``column_5_2`` and ``column_5_4`` are planned, at stage 1 they are cast.
"""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.progress.ifc import read_ifc
from edgeagent.progress.status import ProgressParams, element_statuses
from edgeagent.sitemodel.model import SiteModel, SiteModelParams
from tests.progress.ifc_maker import make_ifc
from tests.progress.scene import hidden, plane

AOI = (-10.0, -10.0, 10.0, 10.0)
T0 = 1_700_000_000.0

SLAB = ("IfcSlab", "slab", (-6.0, -6.0, 0.0), (6.0, 6.0, 0.3))
#: Faces at -3.125 and -2.625 m: inside the voxels [-3.25, -3) and [-2.75, -2.5); the middle voxel is its core.
COLUMN = ("IfcColumn", "column", (-3.125, -3.125, 0.3), (-2.625, -2.625, 2.3))
#: The shell: 0.11 m outside each face of the column, 0.03 m walls, as tall as the column.
SHELL_OUT = (-3.235, -2.515)
SHELL_IN = (-3.205, -2.545)
ABOVE = np.array([-2.875, -2.875, 30.0])
OBLIQUE = np.array([9.0, 9.0, 20.0])


def _slab_seen(cam: np.ndarray, lo, hi) -> np.ndarray:
    slab = plane(2, 0.3, (-6, -6, 0), (6, 6, 0))
    return slab[~hidden(slab, cam, lo, hi)]


def _shell_clouds() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    (o0, o1), (i0, i1), top = SHELL_OUT, SHELL_IN, COLUMN[3][2]
    rim = plane(2, top, (o0, o0, 0), (o1, o1, 0))
    rim = rim[~np.all((rim[:, :2] > i0) & (rim[:, :2] < i1), axis=1)]
    # Straight above: the rim and, through the open top, the slab inside the shell; outside, the slab.
    inside = plane(2, 0.3, (i0, i0, 0), (i1, i1, 0))
    outside = _slab_seen(ABOVE, (o0, o0, 0.3), (o1, o1, top))
    outside = outside[~np.all((outside[:, :2] >= o0) & (outside[:, :2] <= o1), axis=1)]
    above = np.vstack([rim, inside, outside])
    # Oblique: the rim, the shell's +x and +y outer faces, the slab it does not hide.
    faces = [plane(0, o1, (0, o0, 0.3), (0, o1, top)), plane(1, o1, (o0, 0, 0.3), (o1, 0, top))]
    oblique = np.vstack([rim, *faces, _slab_seen(OBLIQUE, (o0, o0, 0.3), (o1, o1, top))])
    return {"above": (above, ABOVE), "oblique": (oblique, OBLIQUE)}


def _column_clouds() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    (x0, y0, z0), (x1, y1, z1) = COLUMN[2], COLUMN[3]
    top = plane(2, z1, (x0, y0, 0), (x1, y1, 0))
    above = np.vstack([top, _slab_seen(ABOVE, COLUMN[2], COLUMN[3])])
    faces = [plane(0, x1, (0, y0, z0), (0, y1, z1)), plane(1, y1, (x0, 0, z0), (x1, 0, z1))]
    oblique = np.vstack([top, *faces, _slab_seen(OBLIQUE, COLUMN[2], COLUMN[3])])
    return {"above": (above, ABOVE), "oblique": (oblique, OBLIQUE)}


def _model(clouds: dict[str, tuple[np.ndarray, np.ndarray]], noise_m: float = 0.0) -> SiteModel:
    m = SiteModel.create(AOI, SiteModelParams(z_max=8.0))
    rng = np.random.default_rng(0)
    for i in range(3):
        for name, (xyz, cam) in clouds.items():
            # Depth noise along the ray, as a pointmap's (an even share of its points lands in the voxel beside).
            ray = (xyz - cam) / np.linalg.norm(xyz - cam, axis=1, keepdims=True)
            m.fuse(xyz + ray * rng.normal(0.0, noise_m, (len(xyz), 1)), cam, T0 + 60.0 * i, name)
    return m


@pytest.fixture(scope="module")
def plan(tmp_path_factory):
    return read_ifc(make_ifc(tmp_path_factory.mktemp("ifc") / "plan.ifc", [SLAB, COLUMN]))


def _by_name(statuses):
    return {s.name: s for s in statuses}


def test_a_formwork_shell_where_a_column_is_planned_is_not_built_and_the_cast_column_is_built(plan):
    shell = _by_name(element_statuses(_model(_shell_clouds()), plan.elements))
    cast = _by_name(element_statuses(_model(_column_clouds()), plan.elements))
    # The shell's walls fill the column's face voxels: by its surface alone the column would be built ...
    assert shell["column"].observed_fraction >= ProgressParams().built_at, shell["column"]
    # ... but its top's core is seen empty (the cameras above look into the shell): hollow, not built.
    assert shell["column"].status == "not built" and shell["column"].reason == "hollow", shell["column"]
    assert cast["column"].status == "built" and cast["column"].reason is None, cast["column"]
    assert shell["slab"].status == cast["slab"].status == "built"
    assert shell["column"].to_json()["reason"] == "hollow" and cast["column"].to_json()["reason"] is None


def test_a_column_cast_to_part_of_its_height_is_partly_built_not_hollow(plan):
    # Its top is free too, but so is its rim: what stands is a stump, not a shell.
    (x0, y0, z0), (x1, y1, _) = COLUMN[2], COLUMN[3]
    z1 = 1.3
    top = plane(2, z1, (x0, y0, 0), (x1, y1, 0))
    faces = [plane(0, x1, (0, y0, z0), (0, y1, z1)), plane(1, y1, (x0, 0, z0), (x1, 0, z1))]
    stump = (COLUMN[2], (x1, y1, z1))
    clouds = {"above": (np.vstack([top, _slab_seen(ABOVE, *stump)]), ABOVE),
              "oblique": (np.vstack([top, *faces, _slab_seen(OBLIQUE, *stump)]), OBLIQUE)}
    st = _by_name(element_statuses(_model(clouds), plan.elements))["column"]
    assert st.status == "partly built" and st.reason is None, st


DECK = 3.55  # the deck formwork's top: 0.25 m (a slab's thickness) under the planned slab's top
SLAB_UP = ("IfcSlab", "slab_up", (-4.0, -4.0, 3.5), (4.0, 4.0, 3.8))


@pytest.mark.parametrize("noise_m", [0.0, 0.1])
def test_deck_formwork_a_slab_thickness_below_a_planned_slab_is_not_built(tmp_path, noise_m):
    plan = read_ifc(make_ifc(tmp_path / "plan.ifc", [SLAB_UP]))
    top = SLAB_UP[3][2]
    deck = {"above": (plane(2, DECK, (-4, -4, 0), (4, 4, 0)), np.array([0.0, 0.0, 30.0]))}
    cast = {"above": (plane(2, top, (-4, -4, 0), (4, 4, 0)), np.array([0.0, 0.0, 30.0]))}
    on_deck = element_statuses(_model(deck, noise_m), plan.elements)[0]
    slab = element_statuses(_model(cast, noise_m), plan.elements)[0]
    assert slab.status == "built" and slab.reason is None, slab
    assert abs(slab.top_drop_m) < 0.1, slab
    # The deck is a quarter metre lower: with depth noise its points fill the slab's top voxels too, and only
    # the height of the surface seen tells it from the slab.
    assert on_deck.status in ("not built", "unseen"), on_deck
    if noise_m:
        assert on_deck.observed_fraction >= ProgressParams().built_at, on_deck
        assert on_deck.status == "not built" and on_deck.reason == "low top", on_deck
        assert on_deck.top_drop_m > 0.125, on_deck


def test_the_daemons_judgement_stores_the_reason(tmp_path):
    """The live path end to end: the deck formwork judged by LiveProgress into a real SQLite file: first judged
    not built with ``low top``, and the stored row carries the reason (the annotated IFC's:
    tests/progress/test_annotate.py; the store's rule and the dashboard: tests/store, tests/tui)."""
    from edgeagent.progress.live import LiveProgress
    from edgeagent.store import Store
    from edgeagent.store.progress import load_progress

    plan = read_ifc(make_ifc(tmp_path / "plan.ifc", [SLAB_UP]))
    deck = {"above": (plane(2, DECK, (-4, -4, 0), (4, 4, 0)), np.array([0.0, 0.0, 30.0]))}
    model = _model(deck, 0.1)
    with Store.open(tmp_path / "s.db") as s:
        live = LiveProgress(s, plan, interval_s=1.0, clock=lambda: 0.0)
        assert live.judge(model) == []  # the first judgement: recorded, no change
        (row,) = load_progress(s)
    assert (row.name, row.status, row.reason) == ("slab_up", "not built", "low top")


SIM_COLUMNS = ("column_4_2", "column_5_2", "column_5_4")


@pytest.fixture(scope="module")
def sim_plan(tmp_path_factory):
    from edgeagent.sim.plan_ifc import write_plan_ifc
    from edgeagent.sim.scene import build_site

    path = tmp_path_factory.mktemp("sim_plan") / "plan.ifc"
    write_plan_ifc(path, build_site(0))
    return [e for e in read_ifc(path).elements if e.name in SIM_COLUMNS]


def _sim_gt_model(stage: int) -> SiteModel:
    """The sim's scene at ``stage`` ray cast from each crane camera's mount (three slew angles each) at a point
    every 3 cm over the bays of columns 4 and 5 at mid-height (x -3 to 4.5 m, y -3 to 11.5 m): the hits fused."""
    from edgeagent.sim.poses import mount_point
    from edgeagent.sim.presets import CAMERAS
    from edgeagent.sim.render import Renderer
    from edgeagent.sim.scene import build_site
    from edgeagent.sim.textures import TextureBank

    rend = Renderer(build_site(0), stage, TextureBank(0), np.array([0.3, -0.4, 0.8]), shadows=False)
    m = SiteModel.create((-6.0, -6.0, 8.0, 14.0), SiteModelParams(z_max=8.0))
    gx, gy = np.meshgrid(np.arange(-3.0, 4.5, 0.03), np.arange(-3.0, 11.5, 0.03))
    target = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, 2.0)], axis=1)
    centres = [mount_point(c["radius"], c["height"], c["slew0"] + s) for c in CAMERAS.values() for s in (-8, 0, 8)]
    for k, c in enumerate(centres):
        d = target - c
        t, _, _ = rend.cast(np.repeat(c[None], len(d), axis=0), d)
        hit = np.isfinite(t)
        m.fuse(c + d[hit] * t[hit, None], c, T0 + 60.0 * k, f"crane{k // 3}")
    return m


def test_the_sims_open_column_form_is_hollow_where_the_column_is_planned_and_the_cast_column_is_built(sim_plan):
    at0 = _by_name(element_statuses(_sim_gt_model(0), sim_plan))
    at1 = _by_name(element_statuses(_sim_gt_model(1), sim_plan))
    # Stage 0: column_4_2 stands (cast at stage 0); the form stands where column_5_2 and column_5_4 are planned.
    assert at0["column_4_2"].status == "built" and at0["column_4_2"].reason is None, at0["column_4_2"]
    for name in ("column_5_2", "column_5_4"):
        st = at0[name]
        # Its walls fill the planned column's face voxels (partly built at least by the fractions alone), but the
        # cameras look into it from above: its top's core is seen empty.
        assert st.seen_fraction >= 0.8 and st.observed_fraction > ProgressParams().not_built_at, st
        assert st.status == "not built" and st.reason == "hollow", st
    # Stage 1: the form struck, the columns cast in its place.
    for name in SIM_COLUMNS:
        assert at1[name].status == "built" and at1[name].reason is None, at1[name]
