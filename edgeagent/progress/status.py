"""Per-element status against the site model: pure functions, the model and the elements in, statuses out.

**Which voxels stand for an element** (:func:`surface_cells`): the voxels of its *visible surface*, not its
volume. A camera only ever sees the outside of a solid (a column's core stays unknown however long it is
watched), so counting interior voxels would hold a built column "unseen". The element's triangles are
sampled every ``voxel_m / 2`` along both edges from each one's apex (the vertex opposite its longest edge;
the centroids of the sub-triangles of that grid: inside each face, never on an edge; a triangle that reaches
into another element's bounding box every ``voxel_m / 2`` along its longest edge in both, a seam's sliver
sampled however thin: :func:`_sample_triangles`, the whole plan at once); each
sample moved ``NUDGE_M`` (1 cm) into the solid along the face's normal names an *inner* voxel (the element's
surface voxels are these), and moved 1 cm out of it an *outer* voxel: the same voxel, unless the face lies on
a voxel boundary (the sim's columns do), where a cloud's points of that face fall on either side. Left out:

* faces pointing down (normal z < -0.5): they rest on what carries the element (the ground, the slab below,
  formwork) and share its voxels; the cameras look down on the site;
* samples inside another element's body by more than NUDGE_M (a wall's faces where it runs through a column,
  the column's faces inside the wall: no camera sees them); only convex bodies are tested (a box, a straight
  wall, a column, a slab), a concave one hides nothing;
* voxels that hold the surface of two elements or more (a column's foot in the slab's top layer): such a voxel
  cannot tell the two apart, so it counts for neither; widened to the voxels another element *claims*
  ("Joints" below);
* voxels outside the model's grid.

**Per surface voxel**: *occupied* when it, or an outer voxel of its samples, has a row with log-odds > 0 and at
least one hit; *known free* when not occupied and a camera's ray crossed it at some time
(``SiteModel.first_crossed`` finite: a ray to what lies behind the planned element went through where it
would stand); else *unknown* (never hit, never crossed: unseen). Only the inner voxel's crossing counts:
the air in front of a built face is crossed by the rays that see it.
**Hidden**: an unknown voxel that no camera can see is not held against the element: from each camera's newest
centre (``SiteModel.centres``) the line of sight to the voxel's centre is walked every half voxel, and the
voxel is *hidden* when, for every camera, it enters an occupied voxel more than ``hidden_stop_voxels`` before
it (behind another element, a stack, the element's own near face; nearer is the surface itself and its noise).
Only never-crossed voxels are tested (a crossed one was in some ray's path). An element hidden behind another
is so judged on what the cameras see of it.
``seen_fraction = (occupied + known_free) / (voxels - hidden)``, ``observed_fraction = occupied / (occupied +
known_free)``.

**Status** (:class:`ProgressParams`): ``unseen`` when ``seen_fraction < min_seen_fraction`` (or the element
has no voxel left: outside the grid, or all shared), never a guess; else ``built`` when ``observed_fraction >=
built_at``, ``not built`` when ``observed_fraction <= not_built_at``, else ``partly built``.

**Temporary work in the element's place** (formwork, a stack, scaffolding: something that fills the surface
voxels but is not the element). An element the fractions call built or partly built is ``not built`` instead,
with its ``reason``, when the geometry says the surface seen is not the element's own:

* ``hollow`` (formwork or a shell): a solid element's top must be occupied where seen; a formwork shell is open
  at the top and cameras looking down see into it. Hollow when the *core of the top* (the voxels of faces
  pointing up, normal z > ``up_normal_z``, that are none of the side faces' voxels: away from the outline,
  where a voxel holding a sliver of the top may stay unhit) is seen and at most ``hollow_top_at`` of it
  occupied, while the *rim* (the side voxels of the top layer: side samples within one voxel of the element's
  top) is occupied as a built side is (observed >= ``built_at``). A column cast to part of its height has a
  free rim, so it stays partly built. A 0.5 m column has a core at 0.25 m voxels only when its faces lie inside
  voxels (3 x 3 top voxels, the middle one); one whose faces lie on voxel boundaries (2 x 2) has none.
* ``enclosed`` (a larger object in its place: closed formwork, a stack): a side face whose voxel (inner and
  outer) is not occupied and was never crossed (hidden) while its guard voxel (one voxel out along the normal)
  is occupied has something standing just outside it. Enclosed when such faces are at least ``enclosed_at``
  (a quarter: one side of a four-sided element) of the side samples with a surface seen at the face or one
  voxel out; side samples within one voxel of the element's base (the guard there is what carries it) or whose
  guard another element claims are left out. Depth noise puts the outside object's points into the face's
  voxel too, so on a noisy cloud this rarely fires (docs/progress.md, "Temporary work").
* ``low top`` (deck formwork, an earlier layer): an element's top must lie at its planned height. For the top
  voxels with the element's body below them (the voxel one layer down is none of the element's side voxels nor
  a voxel one voxel in from a side: a slab's top away from its edges; a 0.5 m column or a 0.2 m wall has none
  at 0.25 m voxels), at least ``low_top_min_voxels`` of them, the
  hits of the occupied voxels one layer below, in, and one layer above the top voxel are summed (``H-``, ``H0``,
  ``H+``); the surface seen lies ``(H+ - H-) / (H- + H0 + H+)`` voxels from the top voxels' centres (depth
  noise spreads a surface's points over the layers beside it; this centroid is its height to about a fifth of a
  voxel). A surface more than ``low_top_voxels`` voxels (default half a voxel) below the planned top face is not
  the element's top: deck formwork stands a slab's thickness (0.15 to 0.3 m, more than half of a 0.25 m voxel)
  lower than the slab's top.

What the model cannot tell at 0.25 m voxels from a noisy cloud: a closed box a little larger than the element
(0.11 m outside each face: within one voxel and within the depth noise), nor, with a pointmap's depth noise
(0.5 % of the range: 15 to 25 cm at a crane camera's 30 to 50 m), the open top of a column form as thin as the
simulator's (0.11 m walls on a 0.5 m column's faces): the form's own inner faces and rim fill the one core
voxel of its top (docs/progress.md, "What 0.25 m voxels cannot tell").

**Joints** (the shared-voxel rule above, widened by one voxel): a voxel that another element *claims* (its
inner, outer or *guard* voxel: a surface sample moved one voxel out along its face's normal) counts for
neither. Depth noise spreads a surface's points one voxel along its normal: a slab's top puts points in the
layer above it, where a wall or a column planned on the slab starts, and a column's faces in the voxels beside
it, where a wall that meets it runs.

Known free is a proxy of visibility: a voxel whose ray a camera crossed *once* is counted free though a later
frame may see something there (it is then occupied, which wins). The hidden test goes from each camera's
newest centre only: a crane camera that slewed is tested from where it is now, and whether a voxel lies in a
camera's field of view is not tested (the model keeps no orientation): an unknown voxel in plain line of sight
but out of every frame stays unknown (docs/progress.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["ProgressParams", "ElementStatus", "surface_cells", "status_counts", "element_statuses", "STATUSES", "NUDGE_M",
           "outward_triangles", "PlanGeometry", "plan_geometry"]

#: The statuses, in the order the table and the counts list them.
STATUSES = ("built", "partly built", "not built", "unseen")
#: How far (m) a surface sample is moved into the solid before its voxel is taken (module docstring).
NUDGE_M = 0.01


@dataclass(frozen=True)
class ProgressParams:
    """The rule's thresholds (module docstring); fractions in [0, 1]."""

    #: Below this share of an element's surface voxels seen (occupied or known free), it is ``unseen``.
    min_seen_fraction: float = 0.2
    #: At or above this share of its seen surface voxels occupied, an element is ``built``.
    built_at: float = 0.6
    #: At or below this share occupied, it is ``not built`` (between the two: ``partly built``).
    not_built_at: float = 0.15
    #: Faces whose normal's z is below this point down and are left out (module docstring).
    down_normal_z: float = -0.5
    #: Faces whose normal's z is above this point up: the element's top (the hollow and low-top rules).
    up_normal_z: float = 0.5
    #: Hollow (formwork or a shell): at most this share of the seen top voxels occupied, with the rim built.
    hollow_top_at: float = 0.5
    #: Enclosed: at least this share of the side samples with a surface seen at their face or one voxel out have
    #: it one voxel out with the face itself hidden (one side of a four-sided element: 0.25).
    enclosed_at: float = 0.25
    #: Low top: the surface seen more than this many voxels below the planned top face is not the element's.
    low_top_voxels: float = 0.5
    #: Low top: the rule needs at least this many top voxels with the body below them (a 2 x 2 patch: one voxel
    #: column's hits, a few frames' counts, are too few to place a surface).
    low_top_min_voxels: int = 4
    #: Hidden: an occupied voxel on a camera's line of sight hides a surface voxel when it lies more than this many
    #: voxels before it (nearer is the surface itself, its noise, a joint).
    hidden_stop_voxels: float = 1.5


@dataclass(frozen=True)
class ElementStatus:
    """One element's status and its evidence."""

    global_id: str
    ifc_class: str
    name: str
    storey: str
    status: str
    #: Surface voxels counted (inner voxels, after the exclusions), and how many were occupied / known free.
    voxels: int
    occupied: int
    known_free: int
    #: occupied / (occupied + known free); None when nothing was seen.
    observed_fraction: float | None
    #: (occupied + known free) / voxels; 0 when no voxel.
    seen_fraction: float
    #: Cameras whose frames hit one of its voxels or saw through one (the rows' bitmasks), by name.
    cameras: tuple[str, ...]
    #: Earliest evidence (UNIX s): a hit, or the first ray crossing a known-free voxel; None without any.
    first_seen: float | None
    #: Latest hit on one of its voxels (UNIX s); None without one (crossing times are kept only first).
    last_seen: float | None
    #: The planned date (ISO ``YYYY-MM-DD``) from the 4D schedule or the schedule CSV; None without one
    #: (edgeagent.progress.schedule; not this module's business: filled in by the report).
    planned_date: str | None = None
    #: Due and not (fully) built; None when unseen or undated (edgeagent.progress.schedule.behind_plan).
    behind_plan: bool | None = None
    #: Why the element is ``not built`` though its surface voxels are occupied (module docstring): ``"hollow"``
    #: (formwork or a shell), ``"enclosed"`` (a larger object in its place) or ``"low top"`` (its top lies below
    #: the planned height: deck formwork, an earlier layer); None otherwise.
    reason: str | None = None
    #: Low top's measure: how far (m) the surface seen lies below the planned top face; None where the rule has
    #: no voxel to go by (no top with the body below it, or nothing occupied there).
    top_drop_m: float | None = None
    #: Of ``voxels``, the unknown ones no camera can see: every camera's line of sight to them (from its newest
    #: centre) runs through an occupied voxel first (module docstring, "Hidden"); not in ``seen_fraction``'s
    #: denominator.
    hidden: int = 0

    def to_json(self) -> dict:
        return {"global_id": self.global_id, "ifc_class": self.ifc_class, "name": self.name, "storey": self.storey,
                "status": self.status, "observed_fraction": self.observed_fraction,
                "seen_fraction": self.seen_fraction, "cameras": list(self.cameras), "first_seen": self.first_seen,
                "last_seen": self.last_seen, "voxels": self.voxels, "occupied": self.occupied,
                "known_free": self.known_free, "hidden": self.hidden, "planned_date": self.planned_date,
                "behind_plan": self.behind_plan, "reason": self.reason, "top_drop_m": self.top_drop_m}


def outward_triangles(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An element's non-degenerate triangles (T, 3, 3) and their outward unit normals (T, 3): a closed mesh of
    either winding is turned outward by its signed volume (all flipped when it is negative)."""
    v = np.asarray(vertices, np.float64)
    tri = v[np.asarray(faces, np.int64)].reshape(-1, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    keep = norm > 1e-12
    tri, n = tri[keep], n[keep] / norm[keep, None]
    rel = tri - v.mean(0)
    if np.einsum("ij,ij->i", rel[:, 0], np.cross(rel[:, 1], rel[:, 2])).sum() < 0:
        n = -n
    return tri, n


_PATTERNS: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}


def _pattern(k1: int, k2: int) -> tuple[np.ndarray, np.ndarray]:
    """Barycentric coordinates (a, b) along a triangle's two edges from its apex (``a`` along the first, ``b``
    along the second and longer): the second edge cut in ``k2`` columns, each column's middle line ``b_j =
    (j + 1/2) / k2`` inside the triangle (``0 < a < 1 - b_j``) cut in ``ceil((1 - b_j) k1)`` equal parts and their
    middles taken. Every point strictly inside the triangle (never on an edge: an edge on a voxel boundary
    would give its samples to the voxel beside the element), every column sampled however thin the triangle
    is there (its acute corners), and every point of the triangle within about half a column and half a part
    of a sample."""
    key = (k1, k2)
    if key not in _PATTERNS:
        b_mid = (np.arange(k2) + 0.5) / k2
        width = 1.0 - b_mid
        n = np.maximum(1, np.ceil(width * k1 - 1e-9)).astype(np.int64)
        col = np.repeat(np.arange(k2), n)
        part = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
        _PATTERNS[key] = ((part + 0.5) * width[col] / n[col], b_mid[col])
    return _PATTERNS[key]


def _sample_triangles(tri: np.ndarray, n: np.ndarray, step: float,
                      fine: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points every ``step`` (m) or closer along both edges from each triangle's apex (the vertex opposite its
    longest edge: the two edges from it are its shortest), on the triangles (T, 3, 3): (N, 3), their normals
    (N, 3) and triangle index (N,), triangle by triangle in order (:func:`_pattern`): a long thin face (a slab's
    side, half of a wall's) gets a few rows along its length, not the square of its length's count. The
    ``fine`` triangles (T,) bool are cut every ``step`` of their *longest* edge along both (a sliver of the
    face however thin gets samples). Triangles of one ``(k1, k2)`` at once."""
    if not len(tri):
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64)
    opposite = np.stack([np.linalg.norm(tri[:, 2] - tri[:, 1], axis=1), np.linalg.norm(tri[:, 0] - tri[:, 2], axis=1),
                         np.linalg.norm(tri[:, 1] - tri[:, 0], axis=1)], axis=1)
    apex = np.argmax(opposite, axis=1)
    # The apex first, then the ends of its shorter and of its longer edge.
    nxt, prv = (apex + 1) % 3, (apex + 2) % 3
    rows = np.arange(len(tri))
    # |apex - next| is the edge opposite prev, |apex - prev| the one opposite next.
    next_shorter = opposite[rows, prv] <= opposite[rows, nxt]
    first, second = np.where(next_shorter, nxt, prv), np.where(next_shorter, prv, nxt)
    tri = np.stack([tri[rows, apex], tri[rows, first], tri[rows, second]], axis=1)
    k1 = np.maximum(1, np.ceil(np.linalg.norm(tri[:, 1] - tri[:, 0], axis=1) / step)).astype(np.int64)
    k2 = np.maximum(1, np.ceil(np.linalg.norm(tri[:, 2] - tri[:, 0], axis=1) / step)).astype(np.int64)
    if fine is not None and fine.any():
        k1[fine] = k2[fine] = np.maximum(1, np.ceil(opposite[fine].max(axis=1) / step)).astype(np.int64)
    pair = k1 * (int(k2.max()) + 1) + k2
    counts = np.zeros(len(tri), np.int64)
    groups = []
    for key in np.unique(pair):
        sel = np.flatnonzero(pair == key)
        a, b = _pattern(int(k1[sel[0]]), int(k2[sel[0]]))
        counts[sel] = len(a)
        groups.append((sel, a, b))
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    total = int(counts.sum())
    pts, nrm = np.empty((total, 3)), np.empty((total, 3))
    for sel, a, b in groups:
        t = tri[sel]
        at = t[:, None, 0] + a[None, :, None] * (t[:, None, 1] - t[:, None, 0]) + b[None, :, None] * (t[:, None, 2] - t[:, None, 0])
        idx = (start[sel][:, None] + np.arange(len(a))).ravel()
        pts[idx] = at.reshape(-1, 3)
        nrm[idx] = np.repeat(n[sel], len(a), axis=0)
    return pts, nrm, np.repeat(np.arange(len(tri)), counts)


@dataclass(frozen=True)
class _Cells:
    """One element's voxels (flat indices of the grid): per surface sample inside the grid, its inner and outer
    voxel, its guard voxel (one voxel out along the normal; the inner voxel where that leaves the grid), its
    voxel one voxel in (the inner voxel where that leaves the grid), whether its face points up (the top) or
    sideways, and its height; and the element's top height (m)."""

    inner: np.ndarray
    outer: np.ndarray
    guard: np.ndarray
    deep: np.ndarray
    top: np.ndarray
    side: np.ndarray
    z: np.ndarray
    z_top: float
    z_base: float
    #: The samples themselves (N, 3), for the test against the other elements' bodies.
    points: np.ndarray


def _plan_cells(grid, bodies: Sequence[tuple[np.ndarray, np.ndarray]],
                p: ProgressParams) -> tuple[list[_Cells], np.ndarray]:
    """Every body's (``(vertices, faces)`` per element) :class:`_Cells`, the whole plan's samples at once (one
    pass over all the triangles, one voxel lookup per offset), and each sample's element (in the cells'
    order, concatenated)."""
    tris, norms, owner = [np.zeros((0, 3, 3))], [np.zeros((0, 3))], [np.zeros(0, np.int64)]
    for i, (vertices, faces) in enumerate(bodies):
        if not len(faces):
            continue
        tri, n = outward_triangles(vertices, faces)
        up = n[:, 2] >= p.down_normal_z  # faces pointing down are left out
        tris.append(tri[up])
        norms.append(n[up])
        owner.append(np.full(int(up.sum()), i, np.int64))
    tri_owner = np.concatenate(owner)
    tri = np.concatenate(tris)
    # Seams: a triangle that reaches into another element's bounding box is sampled finely (the k * k similar
    # sub-triangles of its longest edge's k, as every triangle once was): where a face runs into another body,
    # its visible part beside that body may be a sliver (a column's face within NUDGE_M of the wall that runs
    # through it) whose voxel is a joint (module docstring); any other face every voxel_m / 2 along its edges.
    t_lo, t_hi = tri.min(axis=1), tri.max(axis=1)
    fine = np.zeros(len(tri), bool)
    for i, (vertices, _) in enumerate(bodies):
        if len(vertices):
            v = np.asarray(vertices, np.float64)
            fine |= np.all((t_hi > v.min(0)) & (t_lo < v.max(0)), axis=1) & (tri_owner != i)
    pts, nrm, t_of = _sample_triangles(tri, np.concatenate(norms), grid.voxel_m / 2.0, fine)
    who = tri_owner[t_of]
    qi, inside = grid.ijk(pts - NUDGE_M * nrm)
    qo, outside_ok = grid.ijk(pts + NUDGE_M * nrm)
    qg, guard_ok = grid.ijk(pts + grid.voxel_m * nrm)
    qd, deep_ok = grid.ijk(pts - grid.voxel_m * nrm)
    fi = grid.flat(qi[inside])
    fo = np.where(outside_ok[inside], grid.flat(np.where(outside_ok[:, None], qo, qi)[inside]), fi)
    fg = np.where(guard_ok[inside], grid.flat(np.where(guard_ok[:, None], qg, qi)[inside]), fi)
    fd = np.where(deep_ok[inside], grid.flat(np.where(deep_ok[:, None], qd, qi)[inside]), fi)
    nz, z, pin, win = nrm[inside, 2], pts[inside, 2], pts[inside], who[inside]
    top, side = nz > p.up_normal_z, np.abs(nz) <= p.up_normal_z
    bounds = np.searchsorted(win, np.arange(len(bodies) + 1))
    cells = []
    for i, (vertices, _) in enumerate(bodies):
        a, b = bounds[i], bounds[i + 1]
        v = np.asarray(vertices, np.float64)
        z_top = float(v[:, 2].max()) if len(v) else 0.0
        z_base = float(v[:, 2].min()) if len(v) else 0.0
        cells.append(_Cells(fi[a:b], fo[a:b], fg[a:b], fd[a:b], top[a:b], side[a:b], z[a:b], z_top, z_base, pin[a:b]))
    return cells, win


def _convex_planes(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray | None:
    """The planes (K, 4: outward unit normal, offset) of a closed convex body, None when it is not convex (every
    vertex must lie on or behind every face's plane, within 1 mm)."""
    v = np.asarray(vertices, np.float64)
    if not len(faces):
        return None
    tri, n = outward_triangles(v, faces)
    planes = np.unique(np.round(np.c_[n, np.einsum("ij,ij->i", n, tri[:, 0])], 9), axis=0)
    if np.any(v @ planes[:, :3].T - planes[:, 3] > 1e-3):
        return None
    return planes


def _inside_others(cells: list[_Cells], elements: Sequence) -> list[np.ndarray]:
    """Per element, which of its samples lie inside another element's body by more than NUDGE_M (a wall's face
    running through a column is no visible surface); only convex bodies are tested (a box, a straight wall, a
    column, a slab: the usual case), a concave one hides nothing. Only pairs whose bounding boxes overlap are
    tested, and of an element's samples only those within the other's x range (its samples sorted by x)."""
    boxes = np.array([(np.asarray(e.vertices, np.float64).min(0), np.asarray(e.vertices, np.float64).max(0))
                      if len(e.vertices) else (np.zeros(3), -np.ones(3)) for e in elements]).reshape(-1, 2, 3)
    lo, hi = boxes[:, 0], boxes[:, 1]
    overlap = np.all((lo[:, None] < hi[None]) & (hi[:, None] > lo[None]), axis=2)
    np.fill_diagonal(overlap, False)
    planes: dict[int, np.ndarray | None] = {}
    out = []
    for a, c in enumerate(cells):
        hidden = np.zeros(len(c.points), bool)
        others = np.flatnonzero(overlap[a]) if len(c.points) else ()
        if len(others):
            order = np.argsort(c.points[:, 0], kind="stable")
            xs = c.points[order, 0]
        for b in others:
            cand = order[np.searchsorted(xs, lo[b, 0], "right"):np.searchsorted(xs, hi[b, 0], "left")]
            near = cand[np.all((c.points[cand] > lo[b]) & (c.points[cand] < hi[b]), axis=1)]
            if not len(near):
                continue
            if b not in planes:
                planes[b] = _convex_planes(elements[b].vertices, elements[b].faces)
            pl = planes[b]
            if pl is None:
                continue
            d = c.points[near] @ pl[:, :3].T - pl[:, 3]
            hidden[near[np.all(d < -NUDGE_M, axis=1)]] = True
        out.append(hidden)
    return out


def _pairs(inner: np.ndarray, outer: np.ndarray, n_voxels: int) -> tuple[np.ndarray, np.ndarray]:
    n = np.int64(n_voxels)
    pairs = np.unique(inner * n + outer)  # one int64 per pair (n^2 < 2^63)
    return pairs // n, pairs % n


def surface_cells(grid, vertices: np.ndarray, faces: np.ndarray,
                  params: ProgressParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The element's visible surface as cells of ``grid`` (a site model's Grid): unique pairs (inner voxel,
    outer voxel) of flat indices, the voxels just behind and just in front of each surface sample (the same
    voxel unless the face lies within NUDGE_M of a voxel boundary); before the exclusion of inner voxels
    claimed by other elements (module docstring)."""
    c = _plan_cells(grid, [(vertices, faces)], params or ProgressParams())[0][0]
    return _pairs(c.inner, c.outer, grid.n_voxels)


def _fraction(a: int, b: int) -> float | None:
    return None if b == 0 else round(a / b, 4)


@dataclass(frozen=True)
class PlanGeometry:
    """What the rule needs of the plan's elements on one grid, the model aside: each element's cells, which of
    its samples are visible surface, and the voxels two elements claim. It depends on the elements, the grid
    and the parameters only, so a daemon judging one plan again and again computes it once
    (:func:`plan_geometry`)."""

    grid: object
    params: ProgressParams
    cells: tuple[_Cells, ...]
    visible: tuple[np.ndarray, ...]
    #: Per voxel of the grid (flat index), whether two elements claim it.
    claimed: np.ndarray


def plan_geometry(grid, elements: Sequence, params: ProgressParams | None = None) -> PlanGeometry:
    """The :class:`PlanGeometry` of ``elements`` (as :func:`element_statuses` takes them) on ``grid``."""
    p = params or ProgressParams()
    cells, _ = _plan_cells(grid, [(e.vertices, e.faces) for e in elements], p)
    # Samples inside another element's body are no surface (module docstring): out before anything else.
    visible = [~h for h in _inside_others(cells, elements)]
    claimed = np.zeros(grid.n_voxels, bool)
    if cells:
        # A voxel that two elements claim (inner, outer or guard voxel) counts for neither (module docstring):
        # each element's voxels once, counted over the grid.
        owners = np.concatenate([np.unique(np.concatenate([c.inner[s], c.outer[s], c.guard[s]]))
                                 for c, s in zip(cells, visible, strict=True)])
        claimed = np.bincount(owners, minlength=grid.n_voxels) > 1
    return PlanGeometry(grid, p, tuple(cells), tuple(visible), claimed)


def element_statuses(model, elements: Sequence, params: ProgressParams | None = None,
                     geometry: PlanGeometry | None = None) -> list[ElementStatus]:
    """Each element's status against ``model`` (a :class:`~edgeagent.sitemodel.model.SiteModel`), in the order
    given; ``elements`` carry ``global_id, ifc_class, name, storey, vertices, faces`` (site frame, m), as
    :class:`edgeagent.progress.ifc.IfcElement` does. ``geometry``: their :func:`plan_geometry` on the model's
    grid with these parameters, when the caller keeps it (computed here when None, or for another grid)."""
    p = params or ProgressParams()
    grid = model.grid
    v = grid.voxel_m
    nz = grid.shape[2]
    if geometry is None or geometry.grid != grid or geometry.params != p or len(geometry.cells) != len(elements):
        geometry = plan_geometry(grid, elements, p)
    cells, visible, claimed = geometry.cells, geometry.visible, geometry.claimed
    rows = model.rows()
    row_of = model.row_of
    # Hidden (module docstring): the plan's never-crossed surface voxels that every camera sees only through an
    # occupied voxel; an element is judged on the rest.
    occupied_mask = np.zeros(grid.n_voxels, bool)
    occupied_mask[rows["keys"][(rows["logodds"] > 0) & (rows["hits"] > 0)]] = True
    surface = np.unique(np.concatenate([np.zeros(0, np.int64)] + [c.inner[vis & ~claimed[c.inner]]
                                                                   for c, vis in zip(cells, visible, strict=True)]))
    surface = surface[~occupied_mask[surface] & ~np.isfinite(model.first_crossed(surface))]
    hidden_mask = np.zeros(grid.n_voxels, bool)
    hidden_mask[surface[_hidden_from_cameras(grid, occupied_mask, list(model.centres.values()), surface,
                                             p.hidden_stop_voxels * v)]] = True

    def occupied(r: np.ndarray) -> np.ndarray:
        out = np.zeros(len(r), bool)
        have = r >= 0
        out[have] = (rows["logodds"][r[have]] > 0) & (rows["hits"][r[have]] > 0)
        return out

    def occupied_hits(k: np.ndarray) -> np.ndarray:
        r = row_of(k)
        return np.where(occupied(r), rows["hits"][np.maximum(r, 0)].astype(np.int64), 0)

    def state(ki: np.ndarray, ko: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per unique inner voxel of the pairs (ki, ko): the voxel, occupied (it or an outer voxel), known free."""
        vox, inv = np.unique(ki, return_inverse=True)
        occ = np.zeros(len(vox), bool)
        np.logical_or.at(occ, inv, occupied(row_of(ki)) | occupied(row_of(ko)))
        return vox, occ, ~occ & np.isfinite(model.first_crossed(vox))

    out = []
    for e, c, vis in zip(elements, cells, visible, strict=True):
        keep = vis & ~claimed[c.inner]
        ki, ko = _pairs(c.inner[keep], c.outer[keep], grid.n_voxels)
        ri, ro = row_of(ki), row_of(ko)
        occ_i, occ_o = occupied(ri), occupied(ro)
        vox, occ, free = state(ki, ko)
        crossed = model.first_crossed(vox)
        n_occ, n_free, n = int(occ.sum()), int(free.sum()), len(vox)
        n_hidden = int((hidden_mask[vox] & ~occ & ~free).sum())
        seen, in_view = n_occ + n_free, n - n_hidden
        seen_fraction = round(seen / in_view, 4) if in_view else 0.0
        observed = _fraction(n_occ, seen)
        reason, drop = None, None
        if in_view == 0 or seen / in_view < p.min_seen_fraction:
            status = "unseen"
        else:
            status = ("built" if observed >= p.built_at else "not built" if observed <= p.not_built_at
                      else "partly built")
            reason, drop = _temporary_work(c, keep, claimed[c.guard], state, occupied_hits, lambda k: occupied(row_of(k)),
                                           model.first_crossed, float(grid.lo[2]), v, nz, p)
            if reason is not None and status != "not built":
                status = "not built"
            elif reason is not None:
                reason = None  # not built by its fractions already: nothing to overrule
        rr = np.unique(np.concatenate([ri[ri >= 0], ro[ro >= 0]]))
        occ_rows = np.unique(np.concatenate([ri[occ_i], ro[occ_o]]))
        mask = 0
        if len(rr):
            mask = int(np.bitwise_or.reduce(rows["hit_cams"][rr] | rows["free_cams"][rr]))
        firsts = [float(np.nanmin(rows["first_seen"][occ_rows]))] if len(occ_rows) else []
        if n_free:
            firsts.append(float(crossed[free].min()))
        last = float(np.nanmax(rows["last_seen"][occ_rows])) if len(occ_rows) else None
        out.append(ElementStatus(e.global_id, e.ifc_class, e.name, e.storey, status, n, n_occ, n_free, observed,
                                 seen_fraction, tuple(model.camera_names(mask)), min(firsts) if firsts else None,
                                 last, reason=reason, top_drop_m=drop, hidden=n_hidden))
    return out


def _hidden_from_cameras(grid, occupied: np.ndarray, centres: list, vox: np.ndarray, stop_m: float) -> np.ndarray:
    """Which of the voxels ``vox`` (flat) no camera sees: from every centre (site frame, m) the line of sight to
    the voxel's centre, walked every half voxel, enters an ``occupied`` voxel (a grid-sized mask) more than
    ``stop_m`` before it (nearer than that is the element's own surface and its noise). All False without a
    centre."""
    out = np.zeros(len(vox), bool)
    if not centres or not len(vox):
        return out
    out[:] = True
    target = grid.centres(vox)
    step = grid.voxel_m / 2.0
    for centre in centres:
        c = np.asarray(centre, np.float64)
        d = target - c
        dist = np.linalg.norm(d, axis=1)
        u = d / np.maximum(dist, 1e-9)[:, None]
        n_steps = np.floor((dist - stop_m) / step).astype(np.int64)
        blocked = np.zeros(len(vox), bool)
        todo = np.flatnonzero(out & (n_steps > 0))
        for s0 in range(1, int(n_steps.max(initial=0)) + 1, 32):
            todo = todo[~blocked[todo] & (n_steps[todo] >= s0)]
            if not len(todo):
                break
            s = np.arange(s0, s0 + 32) * step
            pts = c + u[todo, None, :] * s[None, :, None]  # (M, 32, 3)
            q, inside = grid.ijk(pts)
            ok = inside.reshape(len(todo), 32) & (np.arange(s0, s0 + 32)[None] <= n_steps[todo, None])
            hit = np.zeros(ok.shape, bool)
            hit[ok] = occupied[grid.flat(q[ok.ravel()])]
            blocked[todo[hit.any(axis=1)]] = True
        out &= blocked
    return out


def _temporary_work(c: _Cells, keep: np.ndarray, guard_claimed: np.ndarray, state, occupied_hits, state_rows, crossed, z0: float, v: float,
                    nz: int, p: ProgressParams) -> tuple[str | None, float | None]:
    """The hollow and low-top rules (module docstring) on one element's cells (``keep``: its samples whose inner
    voxel no other element claims): (reason or None, the low top's drop in m or None)."""
    top, side = c.top & keep, c.side & keep
    hollow = False
    outline = np.concatenate([c.inner[c.side], c.outer[c.side]])
    core = top & ~np.isin(c.inner, outline)
    if core.any():
        _, t_occ, t_free = state(c.inner[core], c.outer[core])
        rim = side & (c.z >= c.z_top - v)
        _, r_occ, r_free = state(c.inner[rim], c.outer[rim])
        t_seen, r_seen = int(t_occ.sum() + t_free.sum()), int(r_occ.sum() + r_free.sum())
        hollow = (t_seen > 0 and r_seen > 0 and t_occ.sum() <= p.hollow_top_at * t_seen
                  and r_occ.sum() >= p.built_at * r_seen)
    drop = None
    if top.any():
        # The top voxels with the element's body below them: the voxel one layer down is none of its side voxels
        # nor one voxel in from a side (a side's depth noise reaches that far).
        own_side = np.concatenate([c.inner[c.side], c.outer[c.side], c.deep[c.side]])
        k = np.unique(c.inner[top])
        layer = k % nz
        k = k[(layer > 0) & (layer < nz - 1) & ~np.isin(k - 1, own_side)]
        if len(k) >= p.low_top_min_voxels:
            below, at, above = occupied_hits(k - 1).sum(), occupied_hits(k).sum(), occupied_hits(k + 1).sum()
            total = below + at + above
            if total > 0:
                z_seen = z0 + (float(np.mean(k % nz)) + 0.5) * v + (above - below) / total * v
                z_plan = float(np.mean(c.z[top & np.isin(c.inner, k)]))
                drop = round(z_plan - z_seen, 4)
    # Enclosed: side samples whose face voxel (inner and outer) is not occupied and was never crossed (hidden)
    # while the voxel one voxel out (the guard) is occupied: something stands just outside the planned face.
    # Not within one voxel of the element's base (the guard there is what carries it: the ground, a slab), nor
    # where the guard voxel is another element's.
    enclosed = False
    lifted = side & (c.z >= c.z_base + v) & ~guard_claimed
    if lifted.any():
        r = state_rows(c.inner[lifted]), state_rows(c.outer[lifted]), state_rows(c.guard[lifted])
        face = r[0] | r[1]
        hidden = ~face & ~np.isfinite(crossed(c.inner[lifted])) & (c.guard[lifted] != c.outer[lifted]) & r[2]
        evidence = int((face | hidden).sum())
        enclosed = evidence > 0 and hidden.sum() >= p.enclosed_at * evidence
    if hollow:
        return "hollow", drop
    if enclosed:
        return "enclosed", drop
    if drop is not None and drop > p.low_top_voxels * v:
        return "low top", drop
    return None, drop


def status_counts(statuses: Sequence[ElementStatus]) -> dict[str, int]:
    """Elements per status, every status named (0 when none)."""
    return {s: sum(1 for e in statuses if e.status == s) for s in STATUSES}
