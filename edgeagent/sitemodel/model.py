"""The live site model: a voxel map of the site frame fused from every accepted cloud (log-odds occupancy).

Each accepted cloud comes with its camera centre (site frame, m). Per frame, the voxels holding the cloud's
points get occupied evidence (``+l_hit``), and the voxels that the rays from the camera centre to those points
cross before their hit get free evidence (``l_miss``, negative): a camera that sees *through* a voxel that used
to be occupied lowers it (ray carving), so removed formwork disappears from the model. Log-odds are clamped to
``[l_min, l_max]`` so that old evidence can be overturned by a bounded number of frames. A voxel is occupied
while its log-odds is > 0.

Memory is bounded by the grid (the site AOI at ``voxel_m`` between ``z_min`` and ``z_max``): a dense int32
index over the grid, and one row per voxel that has ever held a point (or was seeded from a baseline). Free
evidence is kept only on those rows: a voxel that never held anything cannot become "removed", so empty air
costs nothing.

Per row: the flat voxel index, log-odds, the frames that hit it (``hits``), the frames that saw through it since
its last hit (``free``), the frames that saw through it since the row was created (``passes``, never reset by a
hit: with ``hits``, the share of the times it was seen that it was occupied; :data:`PASSES_UNKNOWN` on a row
loaded from a model saved before it was kept), first and last hit (UNIX s), the last occupied/free transition
(``changed``, UNIX s), the last turn to occupied (``risen``, UNIX s; kept when the row turns free again, so a
removed voxel still says how long it stood on end; NaN on a row loaded from a model saved before it was
kept), and three bitmasks of cameras (up to 32): those that ever hit it, those that saw
through it since its last hit, and those whose frames reached it only weakly (``weak_cams``, below).

**Weak hits.** A frame's points carry confidences (``weights``; a dense cloud's edge-band depths weigh less,
docs/sitemodel.md "Evidence of a rim"). A voxel whose points are enough by count but not by weight is a *weak
hit*: only the edge band reaches it, a rim or the background fattened beside a silhouette. Fattening is the
camera's own (it lies along that camera's rays beside the silhouette it sees, elsewhere for another camera); a
rim is where it is for every camera. So a weak hit counts as a hit once another camera has hit the voxel or
reached it weakly; until then it is no evidence either way: it records its camera in ``weak_cams``, casts no
ray (a fattened depth is nearer than what its pixel sees) and is not carved by its own frame.

**Seen through.** The ray walk casts at most ``max_rays`` rays a frame, to a sample of the hit voxels, so a
voxel is crossed only by the rays that happen to pass it: on a crane camera's frame (40 000-60 000 hit voxels)
an established voxel of something taken away was seen through by one frame in several, and its log-odds
barely fell. So every row also gets the *projective* test of depth-map fusion (:func:`seen_through`, as
KinectFusion-style TSDF integration and free-space change detection project each voxel into the depth image):
a row whose line of sight from the camera meets the frame's depth beyond it, by the carve margin, was seen
through by this frame and gets its one miss (with the walk's, one per frame). The depth is the frame's own
points binned by direction, each cell at its nearest point (any nearer point, a flying pixel or an edge,
vetoes); a cell needs ``see_through_min_points`` points, so a sparse cloud (pnp's tie points alone) gives
little evidence. Rows above the walk's top (``z_top``, below) are not tested, as they are not walked. The
depth includes the frame's *sight points* (``fuse(..., sight=)``), its points beyond the AOI, which the cloud
is cropped to: a thing near the AOI's edge is seen gone against the background behind it. A sight point is
depth only where its voxel (the grid's lattice, outside it) holds as many of the frame's points as a strong
hit needs (elsewhere it is left out); it hits nothing.

**Known free** (:meth:`SiteModel.first_crossed`): beside the rows, a second dense array over the grid holds,
per voxel, the first time (UNIX s, whole seconds) a camera's ray crossed it while that frame did not hit it:
the moment the voxel became *known empty*. Unknown is not free: a surface a low sun left without depth, or
ground behind an object, was never crossed, so seeing it later is newly *seen*, not newly *built*
(``changes`` asks for it, docs/sitemodel.md). The walk that records it runs to the grid's top (air above the
tallest structure is known empty too, so what grows above it counts); the free evidence on the rows stops at
the highest voxel two frames hit, as before. The history runs from ``carve_since`` (UNIX s; -inf for a model
built with it; the last update for a model saved before it existed).
"""

from __future__ import annotations

import io
import json
import time as _time
import zipfile
import zlib
from dataclasses import asdict, dataclass, field

import numpy as np

from edgeagent.errors import SiteModelError
from edgeagent.sitemodel.grid import Grid, free_voxels, hit_voxels, hit_voxels_counted, seen_through

__all__ = ["SiteModelParams", "SiteModel", "FuseReport", "MAX_CAMERAS", "PASSES_UNKNOWN"]

#: Cameras tracked per voxel (a uint32 bitmask); later cameras share the last bit.
MAX_CAMERAS = 32
#: ``first_crossed`` of a voxel no ray has crossed yet.
NEVER_CROSSED = np.uint32(0xFFFFFFFF)
#: ``passes`` of a row whose count is unknown: loaded from a model saved before ``passes`` was kept (its frames
#: that saw through it before then were never counted). Counts saturate one below it.
PASSES_UNKNOWN = 0xFFFF
_FIELDS = ("keys", "logodds", "hits", "free", "passes", "first_seen", "last_seen", "changed", "hit_cams", "free_cams",
           "seeded", "weak_cams", "risen")
_DTYPES = {"keys": np.int64, "logodds": np.float32, "hits": np.uint16, "free": np.uint16, "passes": np.uint16,
           "first_seen": np.float64, "last_seen": np.float64, "changed": np.float64, "hit_cams": np.uint32,
           "free_cams": np.uint32, "seeded": np.uint8, "weak_cams": np.uint32, "risen": np.float64}  # fmt: skip
#: Row fields a model saved by an older edgeagent may lack, and what its rows get instead.
_OPTIONAL = {"passes": PASSES_UNKNOWN, "weak_cams": 0, "risen": np.nan}
#: Sight points further than this many voxels from the grid's origin on any axis (262 km at 0.25 m) are left
#: out: their voxel index packs into 21 bits an axis for one sort of flat keys.
_SIGHT_REACH = 1 << 20


@dataclass(frozen=True)
class SiteModelParams:
    """How the model fuses a cloud. Lengths in metres, log-odds in natural-log units."""

    voxel_m: float = 0.25
    z_min: float = -1.0
    z_max: float = 20.0
    #: Occupied evidence of one frame's hit (a voxel with ``min_points`` points or more).
    l_hit: float = 0.85
    #: Free evidence of one frame's ray crossing a voxel (negative).
    l_miss: float = -0.7
    l_min: float = -2.0
    l_max: float = 3.5
    #: Points (summed confidence weights) a voxel needs in one frame to count as hit: at least ``min_points``,
    #: and at least ``min_points_rel`` times the frame's median over its voxels (a dense cloud puts many points
    #: in each surface voxel; the one or two of its depth-noise tail that land a voxel off are not a surface).
    min_points: float = 1.0
    min_points_rel: float = 0.25
    #: A ray stops this far short of its hit (m) plus ``carve_margin_rel`` of its range (depth noise).
    carve_margin_m: float = 0.25
    carve_margin_rel: float = 0.01
    #: Rays carved per frame at most (to the hit voxels' centres, a seeded subset beyond it).
    max_rays: int = 10_000
    #: The projective test (module docstring, "Seen through"): the frame's depth binned by direction into cells
    #: this many times its points' mean angular spacing wide (at most two voxels at the frame's median range, so
    #: that a sparse cloud's cells stay nearly empty); 0: off, the ray walk alone (the model before it).
    see_through_cell: float = 2.0
    #: Points a cell needs to be a depth sample (fewer: a sparse cloud or a hole says nothing).
    see_through_min_points: int = 3
    #: Log-odds of a voxel seeded from a baseline (the survey's points) before any camera saw it.
    l_seed: float = 0.85


@dataclass(frozen=True)
class FuseReport:
    """What one :meth:`SiteModel.fuse` did: voxels hit, voxels given free evidence, new rows, transitions."""

    hit: int
    carved: int
    new: int
    became_occupied: int
    became_free: int
    seconds: float


@dataclass
class SiteModel:
    """The voxel map (see the module docstring). Build with :meth:`SiteModel.create`, feed with :meth:`fuse`."""

    grid: Grid
    params: SiteModelParams
    cameras: list[str] = field(default_factory=list)
    #: Each camera's newest centre (site frame, m): the range at which it sees a voxel (depth noise grows with it).
    centres: dict[str, list[float]] = field(default_factory=dict)
    n_clouds: int = 0
    updated: float | None = None
    _n: int = 0
    _rows: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    _index: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32), repr=False)
    _k_top: int = field(default=-1, repr=False)
    #: Per grid voxel, the first time (UNIX s, floor) a ray crossed it (NEVER_CROSSED: never).
    _crossed: np.ndarray = field(default_factory=lambda: np.zeros(0, np.uint32), repr=False)
    #: Since when (UNIX s) ``_crossed`` has been recorded (module docstring).
    carve_since: float = -np.inf

    # ------------------------------------------------------------------ build

    @classmethod
    def create(cls, aoi: tuple[float, ...], params: SiteModelParams | None = None) -> SiteModel:
        """An empty model over ``aoi`` = ``[xmin, ymin, xmax, ymax]`` (site frame, m)."""
        p = params or SiteModelParams()
        grid = Grid.from_aoi(aoi, p.z_min, p.z_max, p.voxel_m)
        m = cls(grid, p)
        m._index = np.full(grid.n_voxels, -1, np.int32)
        m._crossed = np.full(grid.n_voxels, NEVER_CROSSED, np.uint32)
        m._rows = {k: np.zeros(1024, _DTYPES[k]) for k in _FIELDS}
        return m

    def __len__(self) -> int:
        return self._n

    def _col(self, name: str) -> np.ndarray:
        return self._rows[name][: self._n]

    def rows(self) -> dict[str, np.ndarray]:
        """The rows as read-only views (see the module docstring for the fields)."""
        out = {}
        for k in _FIELDS:
            v = self._col(k).view()
            v.flags.writeable = False
            out[k] = v
        return out

    @property
    def nbytes(self) -> int:
        """Memory held by the model's arrays (bytes): the dense index and first-crossed times plus the rows'
        capacity."""
        return int(self._index.nbytes + self._crossed.nbytes + sum(a.nbytes for a in self._rows.values()))

    def row_of(self, keys: np.ndarray) -> np.ndarray:
        """The row (int64, an index into :meth:`rows`' arrays) of each voxel of ``keys`` (flat indices); -1 for a
        voxel without a row."""
        return self._index[np.asarray(keys, np.int64)].astype(np.int64)

    def first_crossed(self, keys: np.ndarray) -> np.ndarray:
        """UNIX time (float64, s) at which a ray first crossed each voxel of ``keys`` (flat indices) without that
        frame hitting it; +inf for a voxel never crossed since ``carve_since``."""
        t = self._crossed[np.asarray(keys, np.int64)]
        return np.where(t == NEVER_CROSSED, np.inf, t.astype(np.float64))

    def known_free_at(self, keys: np.ndarray, when: float) -> np.ndarray:
        """Which voxels of ``keys`` a ray had crossed at or before UNIX time ``when`` (bool); None when the
        history does not reach back to ``when`` (a model saved before it was kept)."""
        if when < self.carve_since:
            return None
        return self.first_crossed(keys) <= when

    def _add_rows(self, keys: np.ndarray) -> np.ndarray:
        """Append rows for ``keys`` (flat indices not in the model yet); return their row numbers."""
        n_new = len(keys)
        need = self._n + n_new
        cap = len(self._rows["keys"])
        if need > cap:
            cap = max(need, cap * 2)
            for k, a in self._rows.items():
                b = np.zeros(cap, a.dtype)
                b[: self._n] = a[: self._n]
                self._rows[k] = b
        rows = np.arange(self._n, need, dtype=np.int64)
        self._rows["keys"][rows] = keys
        for k in ("first_seen", "last_seen", "changed", "risen"):
            self._rows[k][rows] = np.nan
        self._index[keys] = rows.astype(np.int32)
        self._n = need
        return rows

    def camera_bit(self, camera: str) -> int:
        """The camera's bit in the per-voxel bitmasks (registering a new camera)."""
        if camera not in self.cameras:
            self.cameras.append(camera)
        return 1 << min(self.cameras.index(camera), MAX_CAMERAS - 1)

    def ranges(self, keys: np.ndarray, masks: np.ndarray) -> np.ndarray:
        """Distance (m) from each voxel ``keys`` (flat) to the nearest centre of the cameras in its bitmask
        ``masks`` (their newest centres); inf where none of them has a known centre."""
        out = np.full(len(keys), np.inf)
        if not len(keys):
            return out
        c = self.grid.centres(keys)
        masks = np.asarray(masks, np.int64)
        for i, name in enumerate(self.cameras):
            where = self.centres.get(name)
            sel = ((masks >> min(i, MAX_CAMERAS - 1)) & 1) > 0
            if where is None or not sel.any():
                continue
            out[sel] = np.minimum(out[sel], np.linalg.norm(c[sel] - np.asarray(where, np.float64), axis=1))
        return out

    def camera_names(self, mask: int) -> list[str]:
        """Camera names of a bitmask."""
        return [c for i, c in enumerate(self.cameras) if mask & (1 << min(i, MAX_CAMERAS - 1))]

    # ------------------------------------------------------------------ evidence

    def seed(self, xyz: np.ndarray) -> int:
        """Seed the voxels holding ``xyz`` (site frame, m: a baseline such as the survey's points) as occupied
        before any camera saw them (``l_seed``, ``seeded`` = 1, no hits), so that cameras seeing through them
        later can mark them removed. Returns the rows added."""
        keys, _ = hit_voxels(self.grid, xyz)
        new = keys[self._index[keys] < 0]
        rows = self._add_rows(new)
        self._rows["logodds"][rows] = self.params.l_seed
        self._rows["seeded"][rows] = 1
        if len(new):
            self._k_top = max(self._k_top, int(self.grid.unflat(new)[:, 2].max()))
        return len(rows)

    def fuse(
        self,
        xyz: np.ndarray,
        centre: np.ndarray,
        when: float,
        camera: str,
        weights: np.ndarray | None = None,
        *,
        seed: int = 0,
        sight: np.ndarray | None = None,
    ) -> FuseReport:
        """Fuse one accepted cloud: ``xyz`` (N,3) site frame m, seen from camera centre ``centre`` (3,) m at UNIX
        time ``when`` by ``camera``; ``weights`` (N,) are per-point confidences in [0, 1] (default 1). ``sight``
        (M,3) m, the frame's points beyond the AOI (:func:`edgeagent.cloudops.sight_points`), are depth for
        the projective free-space test only (module docstring, "Seen through"): they hit nothing."""
        t0 = _time.perf_counter()
        p = self.params
        xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
        centre = np.asarray(centre, np.float64).reshape(3)
        if not np.all(np.isfinite(centre)):
            raise SiteModelError(f"camera {camera!r}: camera centre {centre.tolist()} is not finite")
        finite = np.all(np.isfinite(xyz), axis=1)
        xyz = xyz[finite]
        if weights is not None:
            weights = np.clip(np.asarray(weights, np.float64).reshape(-1)[finite], 0.0, 1.0)
        bit = self.camera_bit(camera)
        self.centres[camera] = [float(v) for v in centre]
        all_keys, w, count = hit_voxels_counted(self.grid, xyz, weights)
        need = max(p.min_points, p.min_points_rel * float(np.median(w))) if len(w) else p.min_points
        strong = w >= need
        keys, weak_keys = all_keys[strong], all_keys[:0]
        if weights is not None and len(all_keys):
            # Weak hits (module docstring): enough points by count, not by weight; a hit where another camera has
            # hit the voxel or reached it weakly before, else only recorded.
            weak = ~strong & (count >= max(p.min_points, p.min_points_rel * float(np.median(count))))
            cand = all_keys[weak]
            rows_c = self._index[cand].astype(np.int64)
            seen_by = np.zeros(len(cand), np.uint32)
            has = rows_c >= 0
            seen_by[has] = self._rows["hit_cams"][rows_c[has]] | self._rows["weak_cams"][rows_c[has]]
            other = (seen_by & ~np.uint32(bit)) != 0
            keys = np.sort(np.concatenate([keys, cand[other]]))
            weak_keys = cand[~other]
        touched = np.concatenate([keys, weak_keys])
        # Rays to the hit voxels' centres (one per voxel: the points of a voxel carve nearly the same voxels); none
        # to a weak hit's (module docstring).
        targets = keys
        if len(targets) > p.max_rays:
            targets = np.sort(np.random.default_rng(seed).choice(targets, p.max_rays, replace=False))
        new_keys = touched[self._index[touched] < 0]
        self._add_rows(new_keys)
        hit_rows = self._index[keys].astype(np.int64)
        weak_rows = self._index[weak_keys].astype(np.int64)
        # Nothing above the highest voxel that two frames or more have hit can be carved: the walk stops there
        # (a one-frame outlier high in the air neither raises it nor could ever make a change).
        z_top = self.grid.lo[2] + (self._k_top + 1) * self.grid.voxel_m
        tc = self.grid.centres(targets)
        crossed = free_voxels(self.grid, centre, tc, margin_m=p.carve_margin_m, margin_rel=p.carve_margin_rel,
                              z_top=z_top, unique=False)
        # The first-crossed times also take the walk's part above z_top (known-empty air over the tallest
        # structure, where what grows above it will stand; no row there gets free evidence), the same rays at
        # a whole-voxel step: a voxel a ray only clips may stay unknown, which errs on the side of "not built".
        above = free_voxels(self.grid, centre, tc, margin_m=p.carve_margin_m, margin_rel=p.carve_margin_rel,
                            step_frac=1.0, z_bottom=z_top, unique=False)
        free_rows = self._index[crossed]
        is_hit = np.zeros(self._n + 1, bool)  # per row (the last entry stands for "no row": never hit)
        is_hit[hit_rows] = True
        is_hit[weak_rows] = True
        self._mark_crossed(crossed[~is_hit[free_rows]], when)
        self._mark_crossed(above[~is_hit[self._index[above]]], when)
        free_rows = free_rows[free_rows >= 0]
        free_rows = np.concatenate([free_rows, self._seen_through(xyz, centre, hit_rows, is_hit, sight, need)])
        # One miss per voxel and frame; a voxel hit in this frame is not carved by it (grazing rays pass
        # through the surface voxels they run along).
        mark = np.zeros(self._n, bool)
        mark[free_rows] = True
        mark[hit_rows] = False
        mark[weak_rows] = False
        free_rows = np.flatnonzero(mark)
        r = self._rows
        before = r["logodds"][: self._n] > 0
        r["logodds"][hit_rows] = np.minimum(r["logodds"][hit_rows] + p.l_hit, p.l_max)
        r["logodds"][free_rows] = np.maximum(r["logodds"][free_rows] + p.l_miss, p.l_min)
        r["hits"][hit_rows] = np.minimum(r["hits"][hit_rows].astype(np.int64) + 1, 65535)
        second = hit_rows[r["hits"][hit_rows] == 2]
        if len(second):
            self._k_top = max(self._k_top, int(self.grid.unflat(r["keys"][second])[:, 2].max()))
        r["free"][hit_rows] = 0
        r["free_cams"][hit_rows] = 0
        r["free"][free_rows] = np.minimum(r["free"][free_rows].astype(np.int64) + 1, 65535)
        passes = r["passes"][free_rows].astype(np.int64)
        r["passes"][free_rows] = np.where(passes == PASSES_UNKNOWN, PASSES_UNKNOWN,
                                          np.minimum(passes + 1, PASSES_UNKNOWN - 1))
        fs = r["first_seen"][hit_rows]
        r["first_seen"][hit_rows] = np.where(np.isnan(fs), when, fs)
        r["last_seen"][hit_rows] = when
        r["hit_cams"][hit_rows] |= np.uint32(bit)
        r["weak_cams"][weak_rows] |= np.uint32(bit)
        r["free_cams"][free_rows] |= np.uint32(bit)
        after = r["logodds"][: self._n] > 0
        flipped = np.flatnonzero(before != after)
        r["changed"][flipped] = when
        r["risen"][flipped[after[flipped]]] = when
        self.n_clouds += 1
        self.updated = float(when)
        return FuseReport(hit=len(hit_rows), carved=len(free_rows), new=len(new_keys),
                          became_occupied=int((after & ~before).sum()), became_free=int((before & ~after).sum()),
                          seconds=time_since(t0))

    def _seen_through(self, xyz: np.ndarray, centre: np.ndarray, hit_rows: np.ndarray, is_hit: np.ndarray,
                      sight: np.ndarray | None = None, need: float = 1.0) -> np.ndarray:
        """Rows the frame's depth shows empty (module docstring, "Seen through"): rows at or below the walk's top
        in the box spanned by the camera and its points, not hit by this frame (``is_hit``, per row and one for
        "no row"; ``hit_rows``: its strong hits). ``sight``: the frame's points beyond the AOI, depth where
        their voxel holds ``need`` of them (the points a strong hit needs), left out elsewhere."""
        p = self.params
        if not (p.see_through_cell > 0 and self._n and len(hit_rows)):
            return np.zeros(0, np.int64)
        g = self.grid
        _, ny, nz = g.shape
        n_own = len(xyz)
        if sight is not None and len(sight):
            sight = np.asarray(sight, np.float64).reshape(-1, 3)
            sight = sight[np.all(np.isfinite(sight), axis=1)]
            # Outside the grid, the voxels on the grid's own lattice: a sight point is depth where its voxel
            # holds as many of the frame's points as a strong hit needs; the others (stray far points) are
            # left out, so they neither fill a cell nor widen the cells.
            # Voxel indices that pack into 21 bits an axis (judged before the cast: a wild far point must not
            # wrap around in int64).
            packs = np.all(np.abs((sight - g.lo) / g.voxel_m) < _SIGHT_REACH - 1, axis=1)
            sight = sight[packs]
            q = g.ijk(sight)[0] + _SIGHT_REACH
            _, inv, cnt = np.unique((q[:, 0] << 42) | (q[:, 1] << 21) | q[:, 2], return_inverse=True,
                                    return_counts=True)
            xyz = np.concatenate([xyz, sight[cnt[inv.reshape(-1)] >= need]])
        k = self._col("keys")
        lo = np.minimum(g.ijk(xyz.min(axis=0))[0][0], g.ijk(centre)[0][0])
        hi = np.maximum(g.ijk(xyz.max(axis=0))[0][0], g.ijk(centre)[0][0])
        hi[2] = min(hi[2], self._k_top)
        # The rows in that box, column by column on the flat keys (i, j, k of the grid).
        i = k // (ny * nz)
        cand = np.flatnonzero((i >= lo[0]) & (i <= hi[0]))
        rest = k[cand] - i[cand] * (ny * nz)
        j, kk = rest // nz, rest % nz
        sel = (j >= lo[1]) & (j <= hi[1]) & (kk >= lo[2]) & (kk <= hi[2])
        cand, ijk = cand[sel], np.stack([i[cand[sel]], j[sel], kk[sel]], axis=1)
        if not len(cand):
            return cand
        fresh = ~is_hit[cand]
        cand, ijk = cand[fresh], ijk[fresh]
        # A point is a strong hit when its voxel's row is one of this frame's (strong) hits.
        strong_row = np.zeros(self._n + 1, bool)  # the last entry: "no row", never a hit
        strong_row[hit_rows] = True
        qp, in_grid = g.ijk(xyz)
        strong = np.zeros(len(xyz), bool)
        strong[in_grid] = strong_row[self._index[g.flat(qp[in_grid])]]
        strong[n_own:] = True
        seen = seen_through(centre, xyz, g.lo + (ijk + 0.5) * g.voxel_m, spacings=p.see_through_cell,
                            max_cell_m=2.0 * g.voxel_m, margin_m=p.carve_margin_m, margin_rel=p.carve_margin_rel,
                            min_points=p.see_through_min_points, depth_ok=strong)
        return cand[seen]

    def _mark_crossed(self, crossed: np.ndarray, when: float) -> None:
        """Record ``when`` as the first-crossed time of the voxels ``crossed`` (flat, repeats allowed; the
        caller leaves out those its frame hit: a grazing ray runs along the surface it sees) that have none yet."""
        stamp = np.uint32(min(max(np.floor(when), 0.0), float(NEVER_CROSSED) - 1.0))
        crossed = crossed[self._crossed[crossed] > stamp]
        self._crossed[crossed] = stamp

    # ------------------------------------------------------------------ persistence

    def to_bytes(self) -> tuple[str, bytes]:
        """(meta JSON, data) for the store: the rows as a compressed ``.npz`` (the index is rebuilt on load), and
        the first-crossed times of the voxels that have one (``crossed_step``: the gaps between their sorted
        flat indices, which deflate to little; ``crossed_at``: their times)."""
        meta = {"format": "sitemodel/1", "grid": self.grid.to_json(), "params": asdict(self.params),
                "cameras": list(self.cameras), "centres": dict(self.centres), "n_clouds": self.n_clouds, "updated": self.updated, "rows": self._n,
                "carve_since": None if not np.isfinite(self.carve_since) else float(self.carve_since)}
        keys = np.flatnonzero(self._crossed != NEVER_CROSSED)
        buf = io.BytesIO()
        np.savez_compressed(buf, **{k: self._col(k) for k in _FIELDS},
                            crossed_step=np.diff(keys, prepend=0).astype(np.uint32), crossed_at=self._crossed[keys])
        return json.dumps(meta), buf.getvalue()

    @staticmethod
    def grid_of(meta_json: str, where: str = "site model") -> Grid:
        """The grid a stored model's meta JSON names (nothing allocated); SiteModelError when unreadable."""
        try:
            return Grid.from_json(json.loads(meta_json)["grid"])
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            raise SiteModelError(f"{where}: cannot read the stored site model ({type(exc).__name__}: {exc})") from None

    @classmethod
    def from_bytes(cls, meta_json: str, data: bytes, where: str = "site model") -> SiteModel:
        """The model written by :meth:`to_bytes` (``where`` names its origin in errors)."""
        try:
            meta = json.loads(meta_json)
            if meta.get("format") != "sitemodel/1":
                raise ValueError(f"format {meta.get('format')!r} is not sitemodel/1")
            grid = Grid.from_json(meta["grid"])
            grid.check_size(where)
            params = SiteModelParams(**meta["params"])
            with np.load(io.BytesIO(data)) as z:
                # A field an older edgeagent did not save (``_OPTIONAL``) is unknown on its rows.
                arrays = {k: np.asarray(z[k], _DTYPES[k]) for k in _FIELDS if k in z.files or k not in _OPTIONAL}
                for k, unknown in _OPTIONAL.items():
                    if k not in arrays:
                        arrays[k] = np.full(len(arrays["keys"]), unknown, _DTYPES[k])
                crossed = None
                if "crossed_step" in z.files:  # a model saved before the first-crossed times has none
                    ck = np.cumsum(np.asarray(z["crossed_step"], np.int64))
                    ct = np.asarray(z["crossed_at"], np.uint32)
                    if len(ck) != len(ct) or (len(ck) and (ck[0] < 0 or ck[-1] >= grid.n_voxels)):
                        raise ValueError(f"its first-crossed voxels fall outside its grid {grid.shape} or differ in length")
                    crossed = (ck, ct)
            m = cls(grid, params, cameras=list(meta["cameras"]), centres=dict(meta.get("centres", {})),
                    n_clouds=int(meta["n_clouds"]), updated=meta["updated"])
            n = len(arrays["keys"])
            if any(len(a) != n for a in arrays.values()):
                raise ValueError("its columns differ in length")
            if n and (arrays["keys"].min() < 0 or arrays["keys"].max() >= grid.n_voxels):
                raise ValueError(f"stored voxel indices fall outside its grid {grid.shape}")
        except SiteModelError:
            raise
        except (ValueError, KeyError, TypeError, AttributeError, IndexError, OSError, EOFError, zipfile.BadZipFile,
                zlib.error) as exc:
            raise SiteModelError(f"{where}: cannot read the stored site model ({type(exc).__name__}: {exc})") from None
        m._rows = {k: np.concatenate([a, np.zeros(max(1024 - n, 0), a.dtype)]) for k, a in arrays.items()}
        m._n = n
        m._index = np.full(grid.n_voxels, -1, np.int32)
        m._index[arrays["keys"]] = np.arange(n, dtype=np.int32)
        m._crossed = np.full(grid.n_voxels, NEVER_CROSSED, np.uint32)
        if crossed is not None:
            m._crossed[crossed[0]] = crossed[1]
            since = meta.get("carve_since")
            m.carve_since = -np.inf if since is None else float(since)
        else:  # the history starts now: nothing is known free before the model's last update
            m.carve_since = float(meta["updated"]) if meta.get("updated") is not None else -np.inf
        tall = arrays["keys"][(arrays["hits"] >= 2) | (arrays["seeded"] > 0)]
        m._k_top = int(grid.unflat(tall)[:, 2].max()) if len(tall) else -1
        return m

    def compatible(self, aoi: tuple[float, ...], params: SiteModelParams) -> bool:
        """Whether this (loaded) model has the grid that ``aoi`` and ``params`` would give."""
        return self.grid == Grid.from_aoi(aoi, params.z_min, params.z_max, params.voxel_m)


def time_since(t0: float) -> float:
    return _time.perf_counter() - t0
