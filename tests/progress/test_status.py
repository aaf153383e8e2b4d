"""Per-element status (edgeagent.progress.status) on a real SiteModel fused from synthetic clouds, against
the elements of a real IFC file (written and read with ifcopenshell, placed by its IfcMapConversion).

The site: a slab (-6..6 m square, 0.3 m thick) with, on it, a column that stands (the top camera's cloud
holds its top and the two faces towards the camera), a column that was planned but not built (the camera
sees the slab where it would stand: its rays cross the column's place) and one cast to half its height; off
the slab, a column in a corner no ray ever reaches (the cloud covers the slab only).
"""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.progress.ifc import read_ifc
from edgeagent.progress.status import ProgressParams, element_statuses, status_counts, surface_cells
from edgeagent.sitemodel.model import SiteModel, SiteModelParams
from tests.progress.ifc_maker import make_ifc
from tests.progress.scene import hidden, plane

AOI = (-10.0, -10.0, 10.0, 10.0)
TOP = np.array([0.0, 0.0, 30.0])
T0 = 1_700_000_000.0

SLAB = ("IfcSlab", "slab", (-6.0, -6.0, 0.0), (6.0, 6.0, 0.3))
BUILT = ("IfcColumn", "built", (-3.0, -3.0, 0.3), (-2.5, -2.5, 2.3))
NOT_BUILT = ("IfcColumn", "not_built", (3.0, 2.0, 0.3), (3.5, 2.5, 2.3))
UNSEEN = ("IfcColumn", "unseen", (8.0, -8.0, 0.0), (8.5, -7.5, 2.0))
#: Planned 2 m tall, cast to 1.3 m only (its stump stands; the camera sees through where the rest would be).
HALF = ("IfcColumn", "half", (-3.0, 3.0, 0.3), (-2.5, 3.5, 2.3))
HALF_TOP = 1.3
PLAN = [SLAB, BUILT, NOT_BUILT, UNSEEN, HALF]


def _column_seen(lo, hi) -> list[np.ndarray]:
    """A column's top and its two faces towards TOP (the camera at the origin's vertical: +x and +y for a
    column at -x -y, +x and -y for one at -x +y)."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    y_face = y1 if y1 <= 0 else y0
    return [plane(2, z1, (x0, y0, 0), (x1, y1, 0)), plane(0, x1, (0, y0, z0), (0, y1, z1)),
            plane(1, y_face, (x0, 0, z0), (x1, 0, z1))]


def _cloud() -> np.ndarray:
    """What TOP sees: the slab (but where a standing column hides it) and the columns' faces towards it."""
    stump = (HALF[2], (HALF[3][0], HALF[3][1], HALF_TOP))
    slab = plane(2, 0.3, (-6, -6, 0), (6, 6, 0))
    slab = slab[~hidden(slab, TOP, BUILT[2], BUILT[3]) & ~hidden(slab, TOP, *stump)]
    return np.vstack([slab, *_column_seen(BUILT[2], BUILT[3]), *_column_seen(*stump)])


@pytest.fixture(scope="module")
def model() -> SiteModel:
    m = SiteModel.create(AOI, SiteModelParams(z_max=8.0))
    for i in range(3):
        m.fuse(_cloud(), TOP, T0 + 60.0 * i, "top")
    return m


@pytest.fixture(scope="module")
def plan(tmp_path_factory):
    return read_ifc(make_ifc(tmp_path_factory.mktemp("ifc") / "plan.ifc", PLAN))


def _by_name(statuses):
    return {s.name: s for s in statuses}


def test_built_partly_built_not_built_and_unseen(model, plan):
    st = _by_name(element_statuses(model, plan.elements))
    assert st["built"].status == "built", st["built"]
    # Not 1: the model carves along rays to voxel centres, and a few of those to the slab just past the
    # column's shadow clip its back corner (known free where it stands).
    assert st["built"].observed_fraction >= 0.8
    assert st["slab"].status == "built", st["slab"]
    assert st["not_built"].status == "not built", st["not_built"]
    assert st["not_built"].occupied == 0 and st["not_built"].known_free >= 0.8 * st["not_built"].voxels
    assert st["unseen"].status == "unseen" and st["unseen"].seen_fraction == 0.0
    assert st["unseen"].observed_fraction is None and st["unseen"].first_seen is None
    # Half cast: its lower half's surface is occupied, the rest known free.
    assert st["half"].status == "partly built", st["half"]
    assert 0.3 <= st["half"].observed_fraction <= 0.7
    assert status_counts(st.values()) == {"built": 2, "partly built": 1, "not built": 1, "unseen": 1}


def test_the_evidence_names_the_camera_and_the_times(model, plan):
    st = _by_name(element_statuses(model, plan.elements))
    b = st["built"]
    assert b.cameras == ("top",)
    assert b.first_seen == T0 and b.last_seen == T0 + 120.0
    nb = st["not_built"]
    assert nb.cameras == () or nb.cameras == ("top",)
    assert nb.first_seen == T0 and nb.last_seen is None  # known free since the first frame, never hit


def test_only_the_surface_counts_not_the_core(model, plan):
    # A built column seen from one side: its core is never seen. Counting the volume would make it unseen
    # (a 0.5 m column at 0.25 m voxels has no core; a 1.5 m one does): the surface rule keeps it seen.
    col = [e for e in plan.elements if e.name == "built"][0]
    ki, _ = surface_cells(model.grid, col.vertices, col.faces)
    centres = model.grid.centres(np.unique(ki))
    lo, hi = np.asarray(BUILT[2]), np.asarray(BUILT[3])
    half = model.grid.voxel_m / 2
    assert np.all((centres[:, :2] > lo[:2]) & (centres[:, :2] < hi[:2]))  # inner voxels: inside in x, y
    assert np.all((centres[:, 2] > lo[2] - half) & (centres[:, 2] < hi[2] + half))  # and overlapping in z
    # Down-facing faces are out: no voxel of the column's foot layer comes from its bottom face alone, and
    # the foot layer is shared with the slab's top, so it is excluded from both.
    st = _by_name(element_statuses(model, plan.elements))
    assert st["built"].voxels < len(np.unique(ki))


def test_partly_built_between_the_thresholds(model, plan):
    st = _by_name(element_statuses(model, plan.elements))
    b = st["built"]
    # The same evidence under thresholds that put the built column between them.
    p = ProgressParams(built_at=1.01, not_built_at=0.0)
    assert _by_name(element_statuses(model, plan.elements, p))["built"].status == "partly built"
    # And the unseen rule: the one-sided column's far faces are hidden behind its near ones (not held against it:
    # all it shows is seen), so even demanding every voxel in view seen keeps it built; with its hidden voxels
    # counted it would fall short of that.
    assert b.hidden > 0 and b.seen_fraction == 1.0
    assert (b.occupied + b.known_free) / b.voxels < 1.0
    p = ProgressParams(min_seen_fraction=1.0)
    assert _by_name(element_statuses(model, plan.elements, p))["built"].status == "built"


def test_sampling_covers_a_long_thin_face_every_half_voxel_inside_and_a_seam_finely():
    """The samples of a triangle (edgeagent.progress.status._sample_triangles, pure): strictly inside it, every
    point of it within a step of one, and a long thin face (a slab's side: 30 m by 0.3 m) sampled in rows along
    its length, not the square of its length's count; a triangle marked fine (a seam) gets its longest edge's
    count in both directions, so a 1 cm strip along its long side has samples."""
    from edgeagent.progress.status import _sample_triangles

    step = 0.125
    tri = np.array([[[0.0, 0.0, 0.0], [30.0, 0.0, 0.0], [30.0, 0.3, 0.0]]])
    n = np.array([[0.0, 0.0, 1.0]])
    pts, nrm, which = _sample_triangles(tri, n, step)
    assert 240 <= len(pts) <= 3 * 240  # 240 columns along the length, 1 to 3 samples across: not ~241 ** 2 / 2
    assert np.all(nrm == n[0]) and np.all(which == 0)
    # Strictly inside: barycentric coordinates all > 0.
    t = tri[0]
    m = np.linalg.inv(np.c_[t[1, :2] - t[0, :2], t[2, :2] - t[0, :2]])
    ab = (pts[:, :2] - t[0, :2]) @ m.T
    assert np.all(ab > 0) and np.all(ab.sum(1) < 1)
    # Every point of the face within a step of a sample.
    rng = np.random.default_rng(0)
    u = rng.random((4000, 2))
    u = np.where(u.sum(1, keepdims=True) > 1, 1 - u, u)
    probe = t[0] + u[:, :1] * (t[1] - t[0]) + u[:, 1:] * (t[2] - t[0])
    near = np.array([np.min(np.linalg.norm(pts - q, axis=1)) for q in probe])
    assert near.max() <= step
    # Fine: the k of the longest edge in both directions; a 1 cm strip below the long edge is sampled.
    fine, _, _ = _sample_triangles(tri, n, step, np.array([True]))
    k = int(np.ceil(np.hypot(30.0, 0.3) / step))
    assert k * k / 2 <= len(fine) <= k * (k + 1) / 2 + k
    strip = fine[(fine[:, 1] > 0.3 * fine[:, 0] / 30.0 - 0.01) & (fine[:, 1] < 0.3 * fine[:, 0] / 30.0)]
    assert len(strip) > 100


#: One column hides the lower part of another from the only camera, low on the +x side (scene of the next test).
HIDE_CAM = np.array([12.0, -0.25, 1.6])
FRONT = ("IfcColumn", "front", (2.0, -0.5, 0.3), (2.5, 0.0, 2.0))
BACK = ("IfcColumn", "back", (-1.0, -0.5, 0.3), (-0.5, 0.0, 2.8))


def _hide_model(back_built: bool) -> SiteModel:
    """The slab and a wall behind the site at x = -8 (the rays to it cross where the back column's top would
    be), the front column's face, and the back column's face where the front one does not hide it."""
    backdrop = np.vstack([plane(2, 0.3, (-8, -6, 0), (8, 6, 0)), plane(0, -8.0, (0, -6, 0.3), (0, 6, 5.0))])
    backdrop = backdrop[~hidden(backdrop, HIDE_CAM, FRONT[2], FRONT[3])]
    parts = [plane(0, 2.5, (0, -0.5, 0.3), (0, 0.0, 2.0))]
    if back_built:
        backdrop = backdrop[~hidden(backdrop, HIDE_CAM, BACK[2], BACK[3])]
        face = plane(0, -0.5, (0, -0.5, 0.3), (0, 0.0, 2.8))
        parts.append(face[~hidden(face, HIDE_CAM, FRONT[2], FRONT[3])])
    ground = backdrop
    m = SiteModel.create(AOI, SiteModelParams(z_max=8.0))
    for i in range(3):
        m.fuse(np.vstack([ground, *parts]), HIDE_CAM, T0 + 60.0 * i, "low")
    return m


def test_an_element_hidden_behind_another_is_judged_on_what_the_camera_sees_of_it(tmp_path):
    """The only camera sees the back column's face only above the front column (its top 0.7 m): the rest of its
    surface is hidden (behind the front column, or behind its own face) and it is judged on what is in view:
    present (built or partly built: its top layer's voxels are crossed over it, a voxel's worth above its top)
    where, with every surface voxel counted, a site asking for 40 % of an element seen would call it unseen; not
    built when it does not stand (the rays to the wall behind cross where its top would be)."""
    plan = read_ifc(make_ifc(tmp_path / "hide.ifc", [("IfcSlab", "slab", (-8.0, -6.0, 0.0), (8.0, 6.0, 0.3)), FRONT, BACK]))
    p = ProgressParams(min_seen_fraction=0.4)
    built = _by_name(element_statuses(_hide_model(True), plan.elements, p))
    back = built["back"]
    assert back.hidden > back.voxels / 2
    assert (back.occupied + back.known_free) / back.voxels < p.min_seen_fraction  # all voxels counted: unseen
    assert back.status in ("built", "partly built") and back.seen_fraction >= p.min_seen_fraction, back
    assert back.observed_fraction >= 0.5 and back.cameras == ("low",)
    assert built["front"].status == "built"
    absent = _by_name(element_statuses(_hide_model(False), plan.elements, p))["back"]
    assert absent.status == "not built" and absent.hidden > 0 and absent.known_free > 0, absent
    assert absent.to_json()["hidden"] == absent.hidden
