"""Per-element status against the site model: pure functions, the model and the elements in, statuses out.

**Which voxels stand for an element** (:func:`surface_cells`): the voxels of its *visible surface*, not its
volume. A camera only ever sees the outside of a solid (a column's core stays unknown however long it is
watched), so counting interior voxels would hold a built column "unseen". The element's triangles are
sampled every ``voxel_m / 2`` (the centroids of sub-triangles: inside each face, never on an edge); each
sample moved ``NUDGE_M`` (1 cm) into the solid along the face's normal names an *inner* voxel (the element's
surface voxels are these), and moved 1 cm out of it an *outer* voxel: the same voxel, unless the face lies on
a voxel boundary (the sim's columns do), where a cloud's points of that face fall on either side. Left out:

* faces pointing down (normal z < -0.5): they rest on what carries the element (the ground, the slab below,
  formwork) and share its voxels; the cameras look down on the site;
* voxels that hold the surface of two elements or more (a column's foot in the slab's top layer): such a voxel
  cannot tell the two apart, so it counts for neither;
* voxels outside the model's grid.

**Per surface voxel**: *occupied* when it, or an outer voxel of its samples, has a row with log-odds > 0 and at
least one hit; *known free* when not occupied and a camera's ray crossed it at some time
(``SiteModel.first_crossed`` finite: a ray to what lies behind the planned element went through where it
would stand); else *unknown* (never hit, never crossed: unseen). Only the inner voxel's crossing counts:
the air in front of a built face is crossed by the rays that see it.
``seen_fraction = (occupied + known_free) / voxels``, ``observed_fraction = occupied / (occupied + known_free)``.

**Status** (:class:`ProgressParams`): ``unseen`` when ``seen_fraction < min_seen_fraction`` (or the element
has no voxel left: outside the grid, or all shared), never a guess; else ``built`` when ``observed_fraction >=
built_at``, ``not built`` when ``observed_fraction <= not_built_at``, else ``partly built``.

Known free is a proxy of visibility: a voxel whose ray a camera crossed *once* is counted free though a later
frame may see something there (it is then occupied, which wins); a per-camera ray cast against the planned
element (was its surface in view and unoccluded?) is not done yet (docs/progress.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["ProgressParams", "ElementStatus", "surface_cells", "status_counts", "element_statuses", "STATUSES", "NUDGE_M"]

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

    def to_json(self) -> dict:
        return {"global_id": self.global_id, "ifc_class": self.ifc_class, "name": self.name, "storey": self.storey,
                "status": self.status, "observed_fraction": self.observed_fraction,
                "seen_fraction": self.seen_fraction, "cameras": list(self.cameras), "first_seen": self.first_seen,
                "last_seen": self.last_seen, "voxels": self.voxels, "occupied": self.occupied,
                "known_free": self.known_free, "planned_date": self.planned_date, "behind_plan": self.behind_plan}


def _samples(vertices: np.ndarray, faces: np.ndarray, step: float, down_z: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``step`` (m) or closer on each triangle not pointing down, moved NUDGE_M inwards and
    outwards (two (N, 3) arrays)."""
    v = np.asarray(vertices, np.float64)
    tri = v[np.asarray(faces, np.int64)]
    if not len(tri):
        return np.zeros((0, 3)), np.zeros((0, 3))
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    keep = norm > 1e-12
    tri, n = tri[keep], n[keep] / norm[keep, None]
    # Outward normals for a closed mesh of either winding: flip all when its signed volume is negative.
    rel = tri - v.mean(0)
    if np.einsum("ij,ij->i", rel[:, 0], np.cross(rel[:, 1], rel[:, 2])).sum() < 0:
        n = -n
    up = n[:, 2] >= down_z
    tri, n = tri[up], n[up]
    inner, outer = [], []
    for t, nn in zip(tri, n, strict=True):
        edge = max(np.linalg.norm(t[1] - t[0]), np.linalg.norm(t[2] - t[1]), np.linalg.norm(t[0] - t[2]))
        k = max(1, math.ceil(edge / step))
        # The centroids of the k x k sub-triangles: inside the face, never on its edges (an edge on a voxel
        # boundary would give its samples to the voxel beside the element).
        i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
        up, down = i + j <= k - 1, i + j <= k - 2
        a = np.concatenate([i[up] + 1 / 3, i[down] + 2 / 3]) / k
        b = np.concatenate([j[up] + 1 / 3, j[down] + 2 / 3]) / k
        p = t[0] + a[:, None] * (t[1] - t[0]) + b[:, None] * (t[2] - t[0])
        inner.append(p - NUDGE_M * nn)
        outer.append(p + NUDGE_M * nn)
    if not inner:
        return np.zeros((0, 3)), np.zeros((0, 3))
    return np.concatenate(inner), np.concatenate(outer)


def surface_cells(grid, vertices: np.ndarray, faces: np.ndarray,
                  params: ProgressParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The element's visible surface as cells of ``grid`` (a site model's Grid): unique pairs (inner voxel,
    outer voxel) of flat indices, the voxels just behind and just in front of each surface sample (the same
    voxel unless the face lies within NUDGE_M of a voxel boundary); before the exclusion of inner voxels
    shared with other elements (module docstring)."""
    p = params or ProgressParams()
    pin, pout = _samples(vertices, faces, grid.voxel_m / 2.0, p.down_normal_z)
    if not len(pin):
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    qi, inside = grid.ijk(pin)
    qo, outside_ok = grid.ijk(pout)
    qo = np.where(outside_ok[:, None], qo, qi)  # an outer voxel off the grid: the inner one alone
    n = np.int64(grid.n_voxels)
    pairs = np.unique(grid.flat(qi[inside]) * n + grid.flat(qo[inside]))  # one int64 per pair (n^2 < 2^63)
    return pairs // n, pairs % n


def _fraction(a: int, b: int) -> float | None:
    return None if b == 0 else round(a / b, 4)


def element_statuses(model, elements: Sequence, params: ProgressParams | None = None) -> list[ElementStatus]:
    """Each element's status against ``model`` (a :class:`~edgeagent.sitemodel.model.SiteModel`), in the order
    given; ``elements`` carry ``global_id, ifc_class, name, storey, vertices, faces`` (site frame, m), as
    :class:`edgeagent.progress.ifc.IfcElement` does."""
    p = params or ProgressParams()
    grid = model.grid
    cells = [surface_cells(grid, e.vertices, e.faces, p) for e in elements]
    if cells:
        # An inner voxel of two elements' surfaces counts for neither (module docstring).
        owners = np.concatenate([np.unique(ki) for ki, _ in cells])
        uniq, count = np.unique(owners, return_counts=True)
        shared = uniq[count > 1]
        cells = [(ki[~np.isin(ki, shared)], ko[~np.isin(ki, shared)]) for ki, ko in cells]
    rows = model.rows()
    n_rows = len(rows["keys"])
    order = np.argsort(rows["keys"]) if n_rows else np.zeros(0, np.int64)
    sorted_keys = rows["keys"][order]

    def row_of(k: np.ndarray) -> np.ndarray:
        if not n_rows:
            return np.full(len(k), -1, np.int64)
        pos = np.minimum(np.searchsorted(sorted_keys, k), n_rows - 1)
        return np.where(sorted_keys[pos] == k, order[pos], -1)

    def occupied(r: np.ndarray) -> np.ndarray:
        out = np.zeros(len(r), bool)
        have = r >= 0
        out[have] = (rows["logodds"][r[have]] > 0) & (rows["hits"][r[have]] > 0)
        return out

    out = []
    for e, (ki, ko) in zip(elements, cells, strict=True):
        ri, ro = row_of(ki), row_of(ko)
        occ_i, occ_o = occupied(ri), occupied(ro)
        # Per inner voxel: occupied when it or a voxel just in front of it (a face on the boundary) is.
        vox, inv = np.unique(ki, return_inverse=True)
        occ = np.zeros(len(vox), bool)
        np.logical_or.at(occ, inv, occ_i | occ_o)
        crossed = model.first_crossed(vox)
        free = ~occ & np.isfinite(crossed)
        n_occ, n_free, n = int(occ.sum()), int(free.sum()), len(vox)
        seen = n_occ + n_free
        seen_fraction = round(seen / n, 4) if n else 0.0
        observed = _fraction(n_occ, seen)
        if n == 0 or seen / n < p.min_seen_fraction:
            status = "unseen"
        elif observed >= p.built_at:
            status = "built"
        elif observed <= p.not_built_at:
            status = "not built"
        else:
            status = "partly built"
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
                                 last))
    return out


def status_counts(statuses: Sequence[ElementStatus]) -> dict[str, int]:
    """Elements per status, every status named (0 when none)."""
    return {s: sum(1 for e in statuses if e.status == s) for s in STATUSES}
