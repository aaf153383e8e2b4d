"""The progress picture (``edgeagent progress --png``): the plan's elements coloured by status, in a plan view
and an oblique view, drawn with matplotlib's Agg backend (no display needed).

**Colours** are fixed per status (:data:`STATUS_COLOURS`: built green, partly built amber, not built red,
unseen grey), the same in both panels; the legend below gives each status's count and the behind-plan count.
The site-map conventions of :mod:`edgeagent.maps` hold: site-frame metres, equal scale, a scale bar, a north
arrow (the site frame's +y is north), a title (the IFC's name) and a subtitle (the model's clouds and last
update, the as-of date), on white.

**Plan view** (left): each element's non-vertical faces projected to x/y and filled with its status colour,
elements drawn lowest first (by their top, then their bottom), so an upper storey lies over what stands below
it; then every element's outline (the boundary of its upward faces) over all the fills, so what an upper slab
covers still shows its place. An element behind plan has a thick black outline.

**Oblique view** (right): an orthographic view from the south-east (:data:`OBLIQUE_AZIMUTH_DEG` 135, compass),
:data:`OBLIQUE_ELEVATION_DEG` 35 above the horizon. Faces turned away from the viewer are culled; the rest
are filled with the status colour times a shade from their normal (:func:`shade`: 1 for a face pointing up,
so the tops carry the exact legend colour, darker for the sides) and drawn far to near (painter's order by
each face's centroid depth). Large faces are first cut into pieces of at most a 25th of the scene's size
(coarser where that would pass :data:`_MAX_PIECES`):
with whole faces, a slab's two big top triangles, whose centroids lie near the middle of the slab, would be
drawn over the columns standing on its far half. Painter's order can still err where two pieces of that size
interpenetrate; at the size of a site plan it does not show. Fills are not antialiased in either panel:
two abutting antialiased triangles leave a seam of what lies below them.

Why an own projection rather than mplot3d's ``Poly3DCollection``: the picture is a fixed view, and a plain 2-D
axes with an explicit orthographic projection gives an exact, testable data-to-pixel map
(:class:`ProgressPicture`), equal scale (mplot3d's perspective and box aspect do not keep it), no 3-D panes or
meaningless tick labels, and a depth order that is ours rather than mplot3d's per-collection sort.

:func:`render_progress` is pure but for the file it writes: elements (triangles, site frame) and statuses in,
the PNG and its pixel maps out; :func:`render_site_progress` draws a :class:`~edgeagent.progress.report.
SiteProgress`.
"""

from __future__ import annotations

import math
import os
import time as _time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from edgeagent.errors import ProgressError
from edgeagent.progress.status import STATUSES, outward_triangles

if TYPE_CHECKING:
    from edgeagent.progress.report import SiteProgress

__all__ = ["STATUS_COLOURS", "OBLIQUE_AZIMUTH_DEG", "OBLIQUE_ELEVATION_DEG", "ProgressPicture", "oblique_basis",
           "shade", "render_progress", "render_site_progress"]

#: RGB (0..1) per status.
STATUS_COLOURS: dict[str, tuple[float, float, float]] = {
    "built": (0.16, 0.63, 0.24),
    "partly built": (0.98, 0.69, 0.08),
    "not built": (0.84, 0.19, 0.15),
    "unseen": (0.62, 0.62, 0.66),
}
#: Where the oblique view's viewer stands: compass azimuth (degrees clockwise from north; 135 = south-east)
#: and elevation above the horizon (degrees).
OBLIQUE_AZIMUTH_DEG = 135.0
OBLIQUE_ELEVATION_DEG = 35.0
#: The horizontal light of the side faces' shade (site frame, towards the light): east-south-east, so the
#: east and south faces seen from the south-east differ.
_SIDE_LIGHT = np.array([1.0, -0.4, 0.0]) / math.hypot(1.0, 0.4)
#: Faces are cut into pieces of at most the scene's horizontal size over this (module docstring).
_PIECES_PER_SPAN = 25.0
#: Cap on the oblique view's pieces (a large model's faces are cut coarser).
_MAX_PIECES = 150_000


@dataclass(frozen=True)
class ProgressPicture:
    """The PNG written and where things lie in it: ``plan_affine`` maps site (x, y, 1) in metres to PNG
    (column, row, 1) in pixels (row 0 at the top), ``oblique_affine`` the oblique view's screen (u, v, 1) to
    PNG pixels, ``oblique_basis`` site xyz to (u, v, depth) (rows: right, up, towards the viewer).
    ``plan_box`` / ``oblique_box``: each panel's axes as (col0, row0, col1, row1) pixels."""

    path: Path
    #: (width, height) in pixels.
    size: tuple[int, int]
    plan_affine: np.ndarray = field(repr=False)
    oblique_affine: np.ndarray = field(repr=False)
    oblique_basis: np.ndarray = field(repr=False)
    plan_box: tuple[int, int, int, int] = (0, 0, 0, 0)
    oblique_box: tuple[int, int, int, int] = (0, 0, 0, 0)

    def plan_pixel(self, xy: np.ndarray) -> np.ndarray:
        """Site (x, y) metres (N, 2) -> PNG (column, row) pixels (N, 2) in the plan panel (floats)."""
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        return xy @ self.plan_affine[:2, :2].T + self.plan_affine[:2, 2]

    def oblique_pixel(self, xyz: np.ndarray) -> np.ndarray:
        """Site xyz metres (N, 3) -> PNG (column, row) pixels (N, 2) in the oblique panel (floats)."""
        uv = np.asarray(xyz, np.float64).reshape(-1, 3) @ self.oblique_basis[:2].T
        return uv @ self.oblique_affine[:2, :2].T + self.oblique_affine[:2, 2]


def oblique_basis(azimuth_deg: float = OBLIQUE_AZIMUTH_DEG, elevation_deg: float = OBLIQUE_ELEVATION_DEG) -> np.ndarray:
    """The orthographic view's basis (3, 3), rows: screen right, screen up, towards the viewer (unit vectors,
    site frame), for a viewer at compass ``azimuth_deg`` and ``elevation_deg`` above the horizon (pure)."""
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    towards = np.array([math.cos(el) * math.sin(az), math.cos(el) * math.cos(az), math.sin(el)])
    right = np.cross(-towards, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, -towards)
    return np.stack([right, up, towards])


def shade(normals: np.ndarray) -> np.ndarray:
    """A face's brightness factor from its unit outward normal (N, 3) -> (N,) in [0.35, 1]: 1 for a face
    pointing up, 0.62 +- 0.18 for a vertical one by its side to :data:`_SIDE_LIGHT` (pure)."""
    n = np.asarray(normals, np.float64).reshape(-1, 3)
    return np.clip(0.62 + 0.38 * n[:, 2] + 0.18 * (n @ _SIDE_LIGHT) * (1.0 - np.abs(n[:, 2])), 0.35, 1.0)


def _triangles(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The element's non-degenerate triangles (T, 3, 3) and their unit outward normals (T, 3): a closed mesh
    of either winding is turned outward by its signed volume (:func:`~edgeagent.progress.status.outward_triangles`)."""
    return outward_triangles(vertices, faces)


def _subdivide(tri: np.ndarray, max_edge: float) -> tuple[np.ndarray, np.ndarray]:
    """Each triangle (T, 3, 3) cut into k x k similar pieces, k = ceil(longest edge / max_edge); the pieces
    and, per piece, the index of its triangle."""
    edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(1)
    ks = np.maximum(1, np.ceil(edges / max_edge)).astype(np.int64)
    pieces, owner = [], []
    for k in np.unique(ks):
        sel = np.flatnonzero(ks == k)
        # The barycentric weights of the k^2 pieces' corners: the "up" pieces (i, j), (i+1, j), (i, j+1)
        # and the "down" pieces (i+1, j), (i+1, j+1), (i, j+1) of the grid i + j <= k.
        i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
        up, down = (i + j <= k - 1), (i + j <= k - 2)
        corners = [np.stack([i[up], j[up]], -1), np.stack([i[up] + 1, j[up]], -1), np.stack([i[up], j[up] + 1], -1)]
        dcorners = [np.stack([i[down] + 1, j[down]], -1), np.stack([i[down] + 1, j[down] + 1], -1),
                    np.stack([i[down], j[down] + 1], -1)]
        ab = np.concatenate([np.stack(corners, 1), np.stack(dcorners, 1)]) / k  # (P, 3, 2): weights of v1, v2
        w = np.concatenate([1.0 - ab.sum(-1, keepdims=True), ab], -1)  # (P, 3, 3) weights of v0, v1, v2
        pieces.append(np.einsum("pcv,tvd->tpcd", w, tri[sel]).reshape(-1, 3, 3))
        owner.append(np.repeat(sel, len(w)))
    return np.concatenate(pieces), np.concatenate(owner)


def _outline(tri: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """The plan outline of an element: the edges (E, 2, 2) in x/y that bound its upward faces (an edge of
    one upward triangle only; a box's top gives its four sides, not the diagonal)."""
    top = tri[normals[:, 2] > 0.05]
    if not len(top):
        return np.zeros((0, 2, 2))
    e = np.concatenate([top[:, [0, 1]], top[:, [1, 2]], top[:, [2, 0]]])[:, :, :2]
    key = np.round(e * 1e4).astype(np.int64).reshape(-1, 4)  # 0.1 mm: the two triangles' copies of an edge meet
    swap = (key[:, 0] > key[:, 2]) | ((key[:, 0] == key[:, 2]) & (key[:, 1] > key[:, 3]))
    canon = np.where(swap[:, None], key[:, [2, 3, 0, 1]], key)
    _, inv, count = np.unique(canon, axis=0, return_inverse=True, return_counts=True)
    return e[count[inv.ravel()] == 1]


def _affine(ax, height: int) -> np.ndarray:
    """The axes' data -> PNG pixel map (3, 3): matplotlib's display frame has its origin at the bottom."""
    flip = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, float(height)], [0.0, 0.0, 1.0]])
    return flip @ ax.transData.get_affine().get_matrix()


def _box(ax, height: int) -> tuple[int, int, int, int]:
    b = ax.get_window_extent()
    return (int(math.floor(b.x0)), int(math.floor(height - b.y1)), int(math.ceil(b.x1)), int(math.ceil(height - b.y0)))


def render_progress(out: str | os.PathLike, elements: Sequence, statuses: Sequence[str], *, title: str,
                    subtitle: str = "", behind: Sequence[bool | None] | None = None, dpi: int = 150) -> ProgressPicture:
    """Write the PNG of ``elements`` (each with ``vertices`` (V, 3) site-frame metres and ``faces`` (F, 3), as
    :class:`~edgeagent.progress.ifc.IfcElement`) coloured by ``statuses`` (one of :data:`STATUSES` each, in
    the same order; ``behind``: the behind-plan flags, same order) to ``out`` (module docstring). ProgressError
    naming the file when it cannot be written."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection, PolyCollection
    from matplotlib.patches import Patch

    from edgeagent.maps import add_north_arrow, add_scale_bar

    out = Path(out)
    if len(elements) != len(statuses):
        raise ValueError(f"{len(elements)} elements, {len(statuses)} statuses")
    behind = list(behind) if behind is not None else [None] * len(elements)
    for s in statuses:
        if s not in STATUS_COLOURS:
            raise ValueError(f"unknown status {s!r} (expected one of {', '.join(STATUSES)})")
    meshes = [_triangles(e.vertices, e.faces) for e in elements]
    allv = np.concatenate([np.asarray(e.vertices, np.float64).reshape(-1, 3) for e in elements]) \
        if len(elements) else np.zeros((1, 3))
    lo, hi = allv.min(0), allv.max(0)
    span = max(float(hi[0] - lo[0]), float(hi[1] - lo[1]), 1.0)

    fig, (ax, ob) = plt.subplots(1, 2, figsize=(14, 7), dpi=dpi, gridspec_kw={"width_ratios": [1, 1]})
    fig.patch.set_facecolor("white")

    # Plan view: lowest first, then every outline over the fills.
    order = sorted(range(len(elements)), key=lambda i: (float(np.max(meshes[i][0][..., 2], initial=-np.inf)),
                                                        float(np.min(meshes[i][0][..., 2], initial=np.inf))))
    polys, colours, outlines, behind_lines = [], [], [], []
    for i in order:
        tri, n = meshes[i]
        flat = tri[np.abs(n[:, 2]) > 1e-3]
        polys.extend(flat[:, :, :2])
        colours.extend([STATUS_COLOURS[statuses[i]]] * len(flat))
        edge = _outline(tri, n)
        (behind_lines if behind[i] else outlines).extend(edge)
    if polys:
        # Not antialiased: two abutting antialiased triangles leave a seam of what lies below them.
        ax.add_collection(PolyCollection(polys, facecolors=colours, edgecolors=colours, linewidths=0.3, zorder=2,
                                         antialiased=False))
    if outlines:
        ax.add_collection(LineCollection(outlines, colors="0.2", linewidths=0.5, zorder=3))
    if behind_lines:
        ax.add_collection(LineCollection(behind_lines, colors="black", linewidths=1.6, zorder=4))
    pad = 0.12 * span
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal", adjustable="box")
    ax.grid(True, color="0.88", linewidth=0.5, zorder=0)
    ax.set_axisbelow(True)
    ax.set_xlabel("x (m, site frame; east)")
    ax.set_ylabel("y (m, site frame; north)")
    ax.set_title("plan view (upper storeys over lower)", fontsize=9)
    add_scale_bar(ax, span)
    add_north_arrow(ax)

    # Oblique view: front faces cut into pieces, shaded, far to near.
    basis = oblique_basis()
    towards = basis[2]
    tris = []
    max_edge = max(span / _PIECES_PER_SPAN, 0.05)
    for i, (tri, n) in enumerate(meshes):
        front = n @ towards > 1e-9
        if not front.any():
            continue
        tris.append((tri[front], n[front], i))
    # A big model: coarser pieces, so that their count stays within _MAX_PIECES.
    est = sum(float(np.sum(np.ceil(np.linalg.norm(t - np.roll(t, 1, axis=1), axis=2).max(1) / max_edge) ** 2))
              for t, _, _ in tris)
    max_edge *= math.sqrt(max(1.0, est / _MAX_PIECES))
    pieces, face_col = [], []
    for tri, n, i in tris:
        p, owner = _subdivide(tri, max_edge)
        base = np.asarray(STATUS_COLOURS[statuses[i]])
        pieces.append(p @ basis.T)
        face_col.append(np.clip(base[None, :] * shade(n)[owner, None], 0.0, 1.0))
    if pieces:
        uvd = np.concatenate(pieces)
        depth = uvd[:, :, 2].mean(1)
        far_first = np.argsort(depth, kind="stable")
        fc = np.concatenate(face_col)[far_first]
        ob.add_collection(PolyCollection(uvd[far_first, :, :2], facecolors=fc, edgecolors=fc, linewidths=0.3,
                                         zorder=2, antialiased=False))
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    uv = corners @ basis[:2].T
    ulo, uhi = uv.min(0), uv.max(0)
    upad = 0.08 * max(float(np.ptp(uv[:, 0])), 1.0)
    ob.set_xlim(ulo[0] - upad, uhi[0] + upad)
    ob.set_ylim(ulo[1] - upad, uhi[1] + upad)
    ob.set_aspect("equal", adjustable="box")
    ob.set_xticks([])
    ob.set_yticks([])
    ob.set_title(f"oblique view from the south-east ({OBLIQUE_ELEVATION_DEG:g}° above the horizon)", fontsize=9)
    # Lengths across the view (level, at right angles to the line of sight) are true in an orthographic view.
    add_scale_bar(ob, float(np.ptp(uv[:, 0])) or 1.0, label="{:g} m (level, across the view)", loc="upper left")
    north = basis[:2] @ np.array([0.0, 1.0, 0.0])
    add_north_arrow(ob, (float(north[0]), float(north[1])))

    counts = {s: sum(1 for x in statuses if x == s) for s in STATUSES}
    handles = [Patch(facecolor=STATUS_COLOURS[s], edgecolor="0.2", label=f"{s} ({counts[s]})") for s in STATUSES]
    n_behind = sum(1 for b in behind if b)
    if any(b is not None for b in behind):
        from matplotlib.lines import Line2D

        handles.append(Line2D([], [], color="black", linewidth=1.6, label=f"behind plan ({n_behind})"))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=9, frameon=False)
    fig.suptitle(title, fontsize=12, fontweight="bold")
    if subtitle:
        fig.text(0.5, 0.925, subtitle, ha="center", va="center", fontsize=9, color="0.25")
    fig.tight_layout(rect=(0.0, 0.05, 1.0, 0.91))
    try:
        fig.savefig(out, format="png", facecolor="white")
        w, h = (int(round(v)) for v in fig.canvas.get_width_height())
        pic = ProgressPicture(out, (w, h), _affine(ax, h), _affine(ob, h), basis, _box(ax, h), _box(ob, h))
    except OSError as exc:
        raise ProgressError(f"{out}: could not write the PNG ({exc})") from None
    finally:
        plt.close(fig)
    return pic


def render_site_progress(result: SiteProgress, out: str | os.PathLike) -> ProgressPicture:
    """The PNG of a progress report (:func:`render_progress`): titled with the IFC's name, the model's clouds
    and last update, and the as-of date of the plan dates."""
    plan, m = result.plan, result.model
    if [e.global_id for e in plan.elements] != [e.global_id for e in result.elements]:
        raise ValueError("the report's statuses are not in the plan's element order")
    updated = "never" if m.updated is None else _time.strftime("%Y-%m-%d %H:%M UTC", _time.gmtime(m.updated))
    sub = f"site model: {m.n_clouds} clouds, updated {updated} ({result.how}); {plan.placement}"
    if result.dates is not None and result.dates.dates:
        sub += f"; plan dates as of {result.dates.as_of.isoformat()}"
    return render_progress(out, plan.elements, [e.status for e in result.elements],
                           behind=[e.behind_plan for e in result.elements],
                           title=f"{Path(plan.path).name}: progress against the site model", subtitle=sub)
