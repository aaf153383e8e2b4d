"""Changes of the site model against a baseline: added and removed voxels, clustered into regions (pure).

Two baselines:

- **a time** ``T`` (UNIX s): the model as it was then, reconstructed from each voxel's history (a voxel
  occupied now was occupied at ``T`` if its last transition to occupied was at or before ``T``; a voxel free
  now was occupied at ``T`` if it was first hit at or before ``T`` and turned free after ``T``);
- **the survey's points** (site frame, m): the voxels holding them, grown by ``survey_dilate`` voxels (an SfM
  cloud is sparse, so a new voxel must be that far from every survey point to count as added); removal
  against the survey needs the survey voxels seeded into the model (:meth:`SiteModel.seed`).

Against a time, only voxels **known free** then can be added: a ray had crossed them at or before it
(:meth:`SiteModel.known_free_at`). A voxel seen for the first time later (a surface a low sun left without
depth, ground a truck stood on, a camera panning onto new ground) was *unknown*, not empty, so seeing it is
not building it. A model saved before the first-crossed times were kept falls back, for a time before its
history starts, to the (x, y) columns the model had seen by then (:func:`observed_columns`). Minimum evidence (with hysteresis): candidate voxels are the occupied ones not in the baseline (added) and the
baseline ones free now (removed: their log-odds went to 0 or below, which takes several frames seeing through
them); they are clustered (26-connected), and a region is reported only if at least ``min_voxels`` of its voxels
were hit by ``min_frames`` frames or more (added), or seen through by ``min_frames`` frames or more since their
last hit (removed; hit by ``min_frames`` frames before, too), and ``min_cameras`` cameras saw it. Only the voxels of reported regions are changes.

Persistence (docs/sitemodel.md, "Moving and parked things"): an added candidate is held back as *transient*
when ``min_frames`` frames saw through it since its last hit (gone), when its hits span less than
``min_persist_s`` (not permanent yet), or when it was occupied in less than ``min_occupied_share`` of the
frames that looked at it since it first held something (``hits / (hits + passes)``: a walking line, a lane).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from edgeagent.sitemodel.model import MAX_CAMERAS, PASSES_UNKNOWN, SiteModel

__all__ = ["ChangeParams", "ChangeRegion", "Changes", "extract_changes", "survey_baseline_keys", "occupied_at",
           "cluster", "column_volume", "observed_columns"]


@dataclass(frozen=True)
class ChangeParams:
    """Minimum evidence before a change is reported (frames, voxels, cameras), and the survey baseline's dilation."""

    min_frames: int = 3
    min_voxels: int = 4
    min_cameras: int = 1
    survey_dilate: int = 1
    #: Voxels within this many voxels of unchanged geometry are not changes (the depth-noise band).
    keep_out: int = 1
    #: Nothing below this height (m, site frame) is a change; None: below the ground layer (z < -voxel/2), where
    #: only depth noise behind the ground lands (no camera sees below it, so nothing ever carves it). Set it
    #: lower for an excavation.
    min_z: float | None = None
    #: A removed candidate closer than this (m) plus ``removed_band_rel`` of its range to geometry the frames
    #: show standing (occupied, established, hit again since the baseline) is that geometry's depth noise (seen
    #: a little nearer or farther from another view), not a removal. None: the model's own carve margin (``carve_margin_m``, ``carve_margin_rel``): the one depth
    #: noise assumption the carving already makes.
    removed_band_m: float | None = None
    removed_band_rel: float | None = None
    #: The time constant (s) of "permanent": an added voxel's hits must span at least this long (first to last
    #: hit), and a removed voxel must have stood this long on end before it went (its last turn to occupied to
    #: its last hit); 0: no such rule.
    #: A moving thing never holds a voxel that long, a briefly parked one not either (docs/sitemodel.md,
    #: "Moving and parked things"). Either way an added voxel that ``min_frames`` frames have seen through
    #: since its last hit is not added: what was there has gone.
    min_persist_s: float = 0.0
    #: An added voxel occupied in less than this share of the frames that saw it since it first held something
    #: (``hits / (hits + passes)``) is transient: air most of the time it is looked at, a walking line or a
    #: vehicle's lane, not something built (docs/sitemodel.md, "Moving and parked things"). 0.5: occupied more
    #: often than not; 0: off. Rows whose ``passes`` is unknown (a model saved before it was kept) are exempt.
    min_occupied_share: float = 0.5
    #: A region that nothing holds up is not construction: an added region, or a removed one as the baseline
    #: had it, whose solid neighbourhood (occupied voxels joined within ``support_gap_voxels``) never comes
    #: down to the lowest solid voxel of the (x, y) columns it covers — the ground, or whatever the cameras saw
    #: lowest there — is held back (kind ``floating``): a crane's hook and load hang from a cable no camera
    #: resolves, while what is built stands on the ground or on what was built before (docs/sitemodel.md,
    #: "Moving and parked things"). None: off.
    support_gap_voxels: int | None = 1


@dataclass(frozen=True)
class ChangeRegion:
    """A connected set of added or removed voxels (26-connected). Site frame, metres, UNIX seconds."""

    kind: str  # "added" | "removed" | "transient" (held back by the persistence rule) | "floating" (held up by nothing)
    voxels: int
    #: Volume under the region: per (x, y) column, from its lowest to its highest voxel (a camera sees surfaces,
    #: so the voxel count alone would miss a solid's inside), m^3.
    volume_m3: float
    bbox_min: tuple[float, float, float]
    bbox_max: tuple[float, float, float]
    cameras: tuple[str, ...]
    first_seen: float | None
    last_seen: float | None

    def to_json(self) -> dict[str, object]:
        return {"kind": self.kind, "voxels": self.voxels, "volume_m3": self.volume_m3, "bbox_min": list(self.bbox_min),
                "bbox_max": list(self.bbox_max), "cameras": list(self.cameras), "first_seen": self.first_seen,
                "last_seen": self.last_seen}


@dataclass(frozen=True)
class Changes:
    """The changes against one baseline: voxel centres (N,3) m added and removed, and their regions newest first."""

    baseline: str
    voxel_m: float
    added_xyz: np.ndarray
    removed_xyz: np.ndarray
    regions: list[ChangeRegion] = field(default_factory=list)
    #: Regions with an added change's evidence that the persistence rule held back (kind ``transient``): a
    #: moving or briefly parked thing, or one that has gone; and added or removed regions that nothing holds
    #: up (kind ``floating``: ``ChangeParams.support_gap_voxels``); never in ``regions`` nor in ``added_xyz``.
    transient: list[ChangeRegion] = field(default_factory=list)

    def to_json(self) -> dict[str, object]:
        return {"baseline": self.baseline, "voxel_m": self.voxel_m, "added_voxels": len(self.added_xyz),
                "removed_voxels": len(self.removed_xyz), "regions": [r.to_json() for r in self.regions]}


def occupied_at(model: SiteModel, when: float) -> np.ndarray:
    """Which rows (bool, per row) were occupied at UNIX time ``when`` (seeded, never-hit rows are not)."""
    r = model.rows()
    now = r["logodds"] > 0
    hit = r["hits"] > 0
    with np.errstate(invalid="ignore"):
        was_now = now & hit & (r["changed"] <= when)
        was_free = ~now & hit & (r["first_seen"] <= when) & (r["changed"] > when)
    return was_now | was_free


def near(model: SiteModel, rows: np.ndarray, r: int) -> np.ndarray:
    """Which rows (bool) lie within ``r`` voxels (26-neighbourhood for 1) of a row selected by ``rows`` (bool),
    the selected ones included."""
    from scipy import ndimage

    sel = model.rows()["keys"][rows]
    out = np.zeros(len(rows), bool)
    if r <= 0 or len(sel) == 0:
        out[rows] = True
        return out
    g = model.grid
    q = g.unflat(sel)
    allq = g.unflat(model.rows()["keys"])
    lo = np.minimum(q.min(0), allq.min(0))
    dims = tuple(np.maximum(q.max(0), allq.max(0)) - lo + 1)
    dense = np.zeros(dims, bool)
    dense[tuple((q - lo).T)] = True
    dense = ndimage.binary_dilation(dense, structure=np.ones((3, 3, 3), bool), iterations=r)
    return dense[tuple((allq - lo).T)]


def observed_columns(model: SiteModel, when: float) -> np.ndarray:
    """Which rows (bool) lie in an (x, y) column of the grid that held a hit at or before UNIX time ``when``: a
    part of the site the cameras had seen by then. A voxel first hit later elsewhere (a camera panning onto
    ground it never saw) is newly *seen*, not newly *built*, and is not "added" against that time."""
    r = model.rows()
    col = r["keys"] // model.grid.shape[2]  # i * ny + j
    with np.errstate(invalid="ignore"):
        early = r["first_seen"] <= when
    return np.isin(col, np.unique(col[early]))


def survey_baseline_keys(model: SiteModel, xyz: np.ndarray, dilate: int) -> np.ndarray:
    """Flat indices (sorted, unique) of the grid voxels holding the survey points ``xyz`` (site frame, m), grown by
    ``dilate`` voxels in each direction."""
    g = model.grid
    q, inside = g.ijk(xyz)
    q = np.unique(q[inside], axis=0)
    if dilate > 0 and len(q):
        r = np.arange(-dilate, dilate + 1)
        offs = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
        q = (q[:, None, :] + offs[None, :, :]).reshape(-1, 3)
        q = q[np.all((q >= 0) & (q < np.asarray(g.shape)), axis=1)]
    return np.unique(g.flat(q))


def _standing(model: SiteModel, since: float | None, p: ChangeParams) -> np.ndarray:
    """Which rows (bool) the frames show standing since the baseline: occupied now, established (hit by
    ``min_frames`` frames or more, or seeded from the survey) and hit again after ``since`` (against the survey:
    hit by a camera at all). A removal is kept off this geometry's depth noise (:func:`_within_noise`). A voxel
    still occupied only because no ray has crossed it since (the uncarved remnant of what was taken away: the
    rays to the slab under it stop the carve margin short of it) shows nothing standing, and one that one or two
    noisy frames hit is no surface."""
    r = model.rows()
    established = (r["hits"] >= p.min_frames) | (r["seeded"] > 0)
    with np.errstate(invalid="ignore"):
        again = np.isfinite(r["last_seen"]) if since is None else r["last_seen"] > since
    return (r["logodds"] > 0) & established & again


def _within_noise(model: SiteModel, cand: np.ndarray, solid: np.ndarray, p: ChangeParams) -> np.ndarray:
    """Which rows (bool) of ``cand`` lie within the depth noise of a ``solid`` row: closer (m, centre to centre)
    than ``band_m + band_rel * range``, the range from the cameras that saw through the candidate."""
    from scipy import ndimage

    out = np.zeros(len(cand), bool)
    band_m = model.params.carve_margin_m if p.removed_band_m is None else p.removed_band_m
    band_rel = model.params.carve_margin_rel if p.removed_band_rel is None else p.removed_band_rel
    if not cand.any() or not solid.any() or (band_m <= 0 and band_rel <= 0):
        return out
    g, r = model.grid, model.rows()
    rows = np.flatnonzero(cand)
    qc, qs = g.unflat(r["keys"][rows]), g.unflat(r["keys"][solid])
    reach = band_m + band_rel * model.ranges(r["keys"][rows], r["free_cams"][rows])
    reach = np.where(np.isfinite(reach), reach, band_m)
    pad = int(np.ceil(reach.max() / g.voxel_m)) + 1
    lo = qc.min(0) - pad
    hi = qc.max(0) + pad
    inside = np.all((qs >= lo) & (qs <= hi), axis=1)
    if not inside.any():
        return out
    free = np.ones(tuple(hi - lo + 1), bool)
    free[tuple((qs[inside] - lo).T)] = False
    dist = ndimage.distance_transform_edt(free)[tuple((qc - lo).T)] * g.voxel_m
    out[rows] = dist <= reach + 1e-9
    return out


def _in_front_of_stronger(model: SiteModel, cand: np.ndarray, base: np.ndarray, p: ChangeParams) -> np.ndarray:
    """Which rows (bool) of ``cand`` lie within the depth noise *in front of* a baseline row hit by more frames:
    along the line from a camera that hit the candidate (its newest centre), deeper by at most ``band_m +
    band_rel * range`` (default: the carve margin). The rays of the frames that hit that stronger surface
    passed through the candidate but stopped short of carving it (the carve margin), so while the surface
    stood nothing could show the candidate to be air: it is the near side of that surface's depth noise, and
    its carving once the surface is gone is the surface's removal, not one of its own."""
    return _beside_stronger(model, cand, base, p, toward_camera=False)


def _behind_stronger(model: SiteModel, cand: np.ndarray, base: np.ndarray, p: ChangeParams) -> np.ndarray:
    """Which rows (bool) of ``cand`` lie within the depth noise *behind* a baseline row hit by more frames, for
    every camera that hit the candidate: along the line from each such camera, nearer to it by at most
    ``band_m + band_rel * range`` and not one of the candidate's 26 neighbours (toward the camera along a
    surface seen at a grazing angle, the next voxel of that same surface lies in front). A camera does not see
    behind an opaque surface; its hits there are that surface's depth noise (the inside of a cabin under its
    roof), so the candidate's carving once the surface is gone is the surface's removal, not one of its own.
    A voxel that some camera hit as its first surface (the far face of the thing, seen from the other side)
    is not."""
    return _beside_stronger(model, cand, base, p, toward_camera=True)


def _beside_stronger(model: SiteModel, cand: np.ndarray, base: np.ndarray, p: ChangeParams, *,
                     toward_camera: bool) -> np.ndarray:
    """:func:`_in_front_of_stronger` (the stronger row deeper, for any camera) or :func:`_behind_stronger`
    (the stronger row nearer the camera, for every camera that hit the candidate)."""
    out = np.zeros(len(cand), bool)
    band_m = model.params.carve_margin_m if p.removed_band_m is None else p.removed_band_m
    band_rel = model.params.carve_margin_rel if p.removed_band_rel is None else p.removed_band_rel
    if not cand.any() or (band_m <= 0 and band_rel <= 0):
        return out
    g, r = model.grid, model.rows()
    hits_base = np.where(base, r["hits"], 0).astype(np.int64)
    rows = np.flatnonzero(cand)
    c = g.centres(r["keys"][rows])
    own = r["hits"][rows].astype(np.int64)
    masks = r["hit_cams"][rows].astype(np.int64)
    step = 0.5 * g.voxel_m
    sign = -1.0 if toward_camera else 1.0
    own_ijk = g.unflat(r["keys"][rows])
    # Behind: every camera that hit the candidate must see the stronger row in front of it (a camera with no
    # known centre cannot say, so it keeps the candidate).
    every = np.ones(len(rows), bool) if toward_camera else None
    for i, name in enumerate(model.cameras):
        where = model.centres.get(name)
        sel = np.flatnonzero(((masks >> min(i, MAX_CAMERAS - 1)) & 1) > 0)
        if not len(sel):
            continue
        if where is None:
            if every is not None:
                every[sel] = False
            continue
        d = c[sel] - np.asarray(where, np.float64)
        rng = np.linalg.norm(d, axis=1)
        u = d / np.maximum(rng, 1e-9)[:, None]
        reach = band_m + band_rel * rng
        found = np.zeros(len(sel), bool)
        for t in np.arange(step, float(reach.max()) + 1e-9, step):
            live = np.flatnonzero(t <= reach + 1e-9)
            q, inside = g.ijk(c[sel[live]] + sign * t * u[live])
            live, q = live[inside], q[inside]
            if toward_camera:
                # Not the candidate's own neighbours: toward the camera along a surface seen at a grazing
                # angle, the next voxel of that surface lies in front; only a surface apart from it hides it.
                apart = np.abs(q - own_ijk[sel[live]]).max(axis=1) > 1
                live, q = live[apart], q[apart]
            row = model._index[g.flat(q)]
            stronger = (row >= 0) & (hits_base[np.maximum(row, 0)] > own[sel[live]])
            found[live[stronger]] = True
        if every is None:
            out[rows[sel[found]]] = True
        else:
            every[sel[~found]] = False
    if every is not None:
        out[rows] = every & (masks != 0)
    return out


def column_floors(model: SiteModel) -> tuple[np.ndarray, np.ndarray]:
    """The lowest voxel with any evidence (hit, or seeded from the survey) in each (x, y) column of the grid:
    the columns (``i * ny + j``, sorted) and the k index of that voxel in each."""
    r, g = model.rows(), model.grid
    seen = (r["hits"] > 0) | (r["seeded"] > 0)
    q_seen = g.unflat(r["keys"][seen])
    col_seen = q_seen[:, 0] * g.shape[1] + q_seen[:, 1]
    order = np.lexsort((q_seen[:, 2], col_seen))
    first = np.r_[True, col_seen[order][1:] != col_seen[order][:-1]]
    return col_seen[order][first], q_seen[order][first, 2]


def held_up(model: SiteModel, solid: np.ndarray, gap: int,
            floors: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Which rows (bool) of ``solid`` (bool per row) belong to solid geometry that comes down to the ground:
    the ``solid`` voxels, joined into components when within ``gap`` voxels of each other (26-connected
    after a dilation by ``gap``), a component being held up when one of its voxels is the lowest voxel with
    any evidence (hit, or seeded from the survey) in its (x, y) column (``floors``: :func:`column_floors`,
    computed when not given). Where the cameras never saw below something, it is its column's lowest and so
    held up: the rule only drops what they saw the air under."""
    from scipy import ndimage

    out = np.zeros(len(solid), bool)
    r = model.rows()
    if not solid.any():
        return out
    g = model.grid
    ground_cols, ground_k = column_floors(model) if floors is None else floors
    if not len(ground_cols):
        return out
    rows = np.flatnonzero(solid)
    q = g.unflat(r["keys"][rows])
    lo = q.min(0) - gap
    dims = tuple(q.max(0) + gap - lo + 1)
    dense = np.zeros(dims, bool)
    dense[tuple((q - lo).T)] = True
    if gap > 0:
        dense = ndimage.binary_dilation(dense, structure=np.ones((3, 3, 3), bool), iterations=gap)
    labels, _ = ndimage.label(dense, structure=np.ones((3, 3, 3), bool))
    lab = labels[tuple((q - lo).T)]
    col = q[:, 0] * g.shape[1] + q[:, 1]
    at = np.minimum(np.searchsorted(ground_cols, col), len(ground_cols) - 1)
    lowest = (ground_cols[at] == col) & (q[:, 2] <= ground_k[at] + gap)
    grounded = np.unique(lab[lowest])
    out[rows] = np.isin(lab, grounded)
    return out


def cluster(ijk: np.ndarray) -> np.ndarray:
    """Labels (N,) 0..L-1 of 26-connected components of voxel coordinates ``ijk`` (N,3) int."""
    from scipy import ndimage

    if len(ijk) == 0:
        return np.zeros(0, np.int64)
    lo = ijk.min(0)
    q = ijk - lo
    grid = np.zeros(tuple(q.max(0) + 1), bool)
    grid[q[:, 0], q[:, 1], q[:, 2]] = True
    labels, _ = ndimage.label(grid, structure=np.ones((3, 3, 3), bool))
    return labels[q[:, 0], q[:, 1], q[:, 2]].astype(np.int64) - 1


def column_volume(ijk: np.ndarray, voxel_m: float) -> float:
    """Volume (m^3) under voxels (N,3): per (x, y) column, its lowest to its highest voxel."""
    cols: dict[tuple[int, int], tuple[int, int]] = {}
    for i, j, k in ijk.tolist():
        lo, hi = cols.get((i, j), (k, k))
        cols[(i, j)] = (min(lo, k), max(hi, k))
    return float(sum(hi - lo + 1 for lo, hi in cols.values()) * voxel_m**3)


def _regions(
    model: SiteModel, kind: str, weak: np.ndarray, strong: np.ndarray, cams: np.ndarray, p: ChangeParams,
    enough: np.ndarray | None = None, held: np.ndarray | None = None, floating: list[ChangeRegion] | None = None,
) -> tuple[list[ChangeRegion], np.ndarray]:
    """Regions of the ``weak`` rows (26-connected) holding at least ``min_voxels`` ``strong`` rows (hysteresis:
    the weak voxels join a region that the evidence holds up, single-frame noise alone never makes one).
    Only the rows of a region that have ``enough`` evidence themselves (default: all) are reported: a voxel
    that one or two frames hit is not a change because it touches one. A region none of whose rows is
    ``held`` up (:func:`held_up`; default, or without a ``floating`` list: all are) goes to ``floating``
    (kind ``floating``) instead.
    Returns the regions and the rows they cover."""
    g = model.grid
    r = model.rows()
    rows = np.flatnonzero(weak)
    ijk = g.unflat(r["keys"][rows])
    labels = cluster(ijk)
    out, kept = [], []
    n_strong = np.bincount(labels, weights=strong[rows].astype(np.float64)) if len(rows) else np.zeros(0)
    ok = np.ones(len(rows), bool) if enough is None else enough[rows]
    for lab in np.flatnonzero(n_strong >= p.min_voxels):
        sel = (labels == lab) & ok
        mask = int(np.bitwise_or.reduce(cams[rows[sel]]))
        names = tuple(model.camera_names(mask))
        if len(names) < p.min_cameras:
            continue
        q = ijk[sel]
        lo = g.lo + q.min(0) * g.voxel_m
        hi = g.lo + (q.max(0) + 1) * g.voxel_m
        fs = r["first_seen"][rows[sel]]
        ls = r["last_seen"][rows[sel]] if kind == "added" else r["changed"][rows[sel]]
        aloft = held is not None and floating is not None and not held[rows[sel]].any()
        (floating if aloft else out).append(ChangeRegion(
            kind="floating" if aloft else kind, voxels=int(sel.sum()), volume_m3=column_volume(q, g.voxel_m),
            bbox_min=tuple(float(v) for v in lo), bbox_max=tuple(float(v) for v in hi), cameras=names,
            first_seen=float(np.nanmin(fs)) if np.isfinite(fs).any() else None,
            last_seen=float(np.nanmax(ls)) if np.isfinite(ls).any() else None,
        ))  # fmt: skip
        if not aloft:
            kept.append(rows[sel])
    return out, (np.concatenate(kept) if kept else np.zeros(0, np.int64))


def extract_changes(
    model: SiteModel,
    *,
    since: float | None = None,
    survey_xyz: np.ndarray | None = None,
    params: ChangeParams | None = None,
) -> Changes:
    """Voxels added and removed against the model at UNIX time ``since``, or against ``survey_xyz`` (site frame,
    m), exactly one of the two; regions newest first (by last seen)."""
    p = params or ChangeParams()
    if (since is None) == (survey_xyz is None):
        raise ValueError("extract_changes: give exactly one baseline, since= or survey_xyz=")
    r = model.rows()
    now = r["logodds"] > 0
    observed = np.ones(len(r["keys"]), bool)
    if since is not None:
        base = occupied_at(model, since)
        label = f"model at {since:.0f}"
        known = model.known_free_at(r["keys"], since)
        observed = observed_columns(model, since) if known is None else known
    else:
        keys = survey_baseline_keys(model, survey_xyz, p.survey_dilate)
        base = np.isin(r["keys"], keys, assume_unique=False) | (r["seeded"] > 0)
        label = "survey"
    # Depth noise thickens every surface by about a voxel: candidates within ``keep_out`` voxels of unchanged
    # geometry (the band) never start a region; they join one only next to its core (so a new wall keeps its
    # lowest layer on the slab), never run along a surface.
    min_z = -0.5 * model.grid.voxel_m if p.min_z is None else p.min_z
    above = model.grid.centres(r["keys"])[:, 2] >= min_z
    new = now & ~base & (r["hits"] > 0) & observed & above
    # Persistence (evidence over time and across cameras): an added voxel that min_frames frames (of any camera)
    # saw through since its last hit has gone; one whose hits span less than min_persist_s is not permanent yet.
    with np.errstate(invalid="ignore"):
        # A removed voxel must have stood min_persist_s on end before it went: from its last turn to occupied
        # (``risen``, kept through its turn to free) to its last hit. A truck that parks on one spot for less
        # than that each day has hits spanning days, yet went free in between and never stood that long; a
        # row from a model saved before ``risen`` was kept is judged on its first hit, as before.
        risen = np.where(np.isnan(r["risen"]), r["first_seen"], r["risen"])
        lasted = (r["last_seen"] - np.fmax(r["first_seen"], risen)) >= p.min_persist_s
        # An added voxel must have stood min_persist_s on end: from its last turn to occupied (``changed``) to its
        # last hit, not from a first hit on an earlier day (so its hits span it too). A truck that parks on one
        # spot for less than the time constant every day is never there that long at a stretch; a slab cast stays.
        stood = (r["last_seen"] - np.fmax(r["first_seen"], r["changed"])) >= p.min_persist_s
    # ... and one seen through in most of the frames that looked at it since it first held something is air
    # that things cross (its share of occupied looks is below min_occupied_share; unknown counts are exempt).
    looks = r["hits"].astype(np.int64) + r["passes"].astype(np.int64)
    seldom = (r["passes"] != PASSES_UNKNOWN) & (r["hits"] < p.min_occupied_share * looks)
    passing = new & ((r["free"] >= p.min_frames) | ~stood | seldom)
    new &= ~passing
    gone = ~now & base & (r["free"] > 0) & above
    new_core = new & ~near(model, base, p.keep_out)
    # Removed candidates in the carve margin's blind spot in front of a stronger baseline surface are that
    # surface's depth noise: they neither start nor join a removed region ...
    gone &= ~_in_front_of_stronger(model, gone, base, p)
    # ... and so are those within its depth noise behind it, for every camera that hit them: no camera sees
    # behind an opaque surface (the inside of a cabin under its roof held only its faces' noise).
    gone &= ~_behind_stronger(model, gone, base, p)
    # Geometry the frames show standing since the baseline keeps the removed candidates within its depth noise
    # (the keep-out band and the carve margin) out of a region's core; a remnant nothing has seen since, or a
    # voxel one noisy frame hit, does not: what was taken away is carved only in part, and its uncarved rest,
    # occupied but unseen, would hold every carved voxel beside it out of the change.
    standing = _standing(model, since, p)
    gone_core = gone & ~near(model, standing & base, p.keep_out) & ~_within_noise(model, gone, standing, p)
    new = new_core | (new & near(model, new_core, 1))
    gone = gone_core | (gone & near(model, gone_core, 1))
    # Every reported voxel carries the minimum evidence itself (hit by min_frames frames; removed: established
    # so, and seen through by min_frames frames since): the one- or two-frame depth-noise shell around a new
    # object joins its cluster, but it is not part of the change.
    hit_enough = r["hits"] >= p.min_frames
    # Held up by something (gravity): the added voxels with what stands now, the removed ones with what the
    # baseline had; every voxel with evidence counts as support (weak reconstructions leave holes in it).
    evidence = (r["hits"] > 0) | (r["seeded"] > 0)
    floating: list[ChangeRegion] = []
    held_now = held_base = None
    if p.support_gap_voxels is not None:
        floors = column_floors(model)
        held_now = held_up(model, (now & evidence & above) | new, p.support_gap_voxels, floors)
        held_base = held_up(model, (base & evidence & above) | gone, p.support_gap_voxels, floors)
    reg_a, added = _regions(model, "added", new, new_core & hit_enough, r["hit_cams"], p, enough=hit_enough,
                            held=held_now, floating=floating)
    # A removed voxel must have been established first (hit by min_frames frames): pointmap noise that one
    # frame put in the air and the next saw through is not a removal (a survey-seeded voxel is established).
    # ... and occupied in at least min_occupied_share of the looks it had while it stood (its hits against the
    # frames that saw through it before its last hit): a walking line or the air a load swings through was
    # crossed more often than it was seen full, so its emptiness now is no removal.
    looks_before = r["hits"].astype(np.int64) + np.maximum(r["passes"].astype(np.int64) - r["free"].astype(np.int64), 0)
    seldom_before = (r["passes"] != PASSES_UNKNOWN) & (r["hits"] < p.min_occupied_share * looks_before)
    gone_enough = (r["free"] >= p.min_frames) & ((hit_enough & lasted & ~seldom_before) | (r["seeded"] > 0))
    reg_r, removed = _regions(model, "removed", gone, gone_core & gone_enough, r["free_cams"], p, enough=gone_enough,
                              held=held_base, floating=floating)
    regions = reg_a + reg_r
    regions.sort(key=lambda g: -(g.last_seen or 0.0))
    # What the persistence rule held back, clustered with the same evidence as an added region.
    passing_core = passing & ~near(model, base, p.keep_out)
    reg_t, _ = _regions(model, "transient", passing, passing_core & hit_enough, r["hit_cams"], p, enough=hit_enough)
    g = model.grid
    return Changes(label, g.voxel_m, g.centres(r["keys"][added]), g.centres(r["keys"][removed]), regions,
                   reg_t + floating)
