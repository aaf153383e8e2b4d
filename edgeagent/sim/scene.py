"""The synthetic construction site: axis-aligned boxes with materials, over construction stages.

Site frame: metres, z up, origin near the site centre. The site (inside the hoarding) spans
x in [-40, 40], y in [-30, 30]; the building under construction is 40 m x 25 m, x in [-22, 18],
y in [-10, 15]. A tower-crane mast stands at ``MAST_XY``; its jib is not modelled (it would be a moving
occluder, and the cameras ride on it).

Everything is an axis-aligned box, which keeps the ground truth exact (depth, cloud sampling) and lets
the solid textures be evaluated on the face planes (see :mod:`edgeagent.sim.textures`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edgeagent.sim.textures import MATERIALS

__all__ = ["Box", "Site", "build_site", "formwork_walls", "FORMWORK_WALL_M", "SITE_HALF", "BUILDING", "MAST_XY", "MAST_HEIGHT", "GROUND_HALF"]

#: Half extents (x, y) of the site inside the hoarding, metres.
SITE_HALF = (40.0, 30.0)
#: Building footprint (xmin, ymin, xmax, ymax), metres.
BUILDING = (-22.0, -10.0, 18.0, 15.0)
#: Tower-crane mast axis (x, y), metres, and mast height.
MAST_XY = (24.0, -20.0)
MAST_HEIGHT = 33.0
#: Half size of the ground plane, metres (large enough that oblique views see ground, not void).
GROUND_HALF = 400.0
SLAB_TOP = 0.3
STOREY = 3.2
#: Wall thickness of a column form (m): a plywood face (18 to 21 mm) on timber studs on edge (about 90 mm),
#: walers and clamps outside them; 0.11 m puts the form's outer face 0.72 m square around a 0.5 m column.
#: The form is open at the top (the concrete is poured in from there): docs/sim.md.
FORMWORK_WALL_M = 0.11

_BOX_TRIS = np.array(
    [
        [0, 2, 1], [0, 3, 2],  # z- (bottom)
        [4, 5, 6], [4, 6, 7],  # z+ (top)
        [0, 1, 5], [0, 5, 4],  # y-
        [2, 3, 7], [2, 7, 6],  # y+
        [1, 2, 6], [1, 6, 5],  # x+
        [3, 0, 4], [3, 4, 7],  # x-
    ],
    dtype=np.int32,
)  # fmt: skip


@dataclass(frozen=True)
class Box:
    """One axis-aligned box: corners ``lo``/``hi`` (metres, site frame), a material, a tint.

    Present from stage ``first`` up to and including ``last`` (``-1`` = to the end).
    """

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    material: str
    tint: tuple[float, float, float]
    label: str
    first: int = 0
    last: int = -1

    def present(self, stage: int) -> bool:
        return self.first <= stage and (self.last < 0 or stage <= self.last)

    def vertices(self) -> np.ndarray:
        (x0, y0, z0), (x1, y1, z1) = self.lo, self.hi
        return np.array(
            [[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0], [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]],
            dtype=np.float64,
        )


@dataclass(frozen=True)
class Site:
    """The whole site: boxes (the ground is box 0) and stage names."""

    boxes: tuple[Box, ...]
    stage_names: tuple[str, ...]

    def stage_boxes(self, stage: int) -> list[int]:
        """Indices of the boxes present at ``stage``."""
        return [i for i, b in enumerate(self.boxes) if b.present(stage)]

    def mesh(self, stage: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(vertices (V,3) float32, triangles (T,3) uint32, box index per triangle (T,) int32)``."""
        idx = self.stage_boxes(stage)
        verts = np.concatenate([self.boxes[i].vertices() for i in idx]).astype(np.float32)
        tris = np.concatenate([_BOX_TRIS + 8 * k for k in range(len(idx))]).astype(np.uint32)
        owner = np.repeat(np.asarray(idx, np.int32), 12)
        return verts, tris, owner

    def material_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per box: material id (B,) int32, tint (B, 3) float32, noise key (B,) int32."""
        mat = np.array([MATERIALS[b.material] for b in self.boxes], np.int32)
        tint = np.array([b.tint for b in self.boxes], np.float32)
        key = np.arange(len(self.boxes), dtype=np.int32) % 61
        return mat, tint, key


def formwork_walls(lo, hi, wall: float) -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
    """The four walls ``(lo, hi)`` of an open-topped column form around the column box ``lo``-``hi`` (pure): each
    wall ``wall`` thick, its inner face on a face of the column (the form shapes the concrete), as tall as the
    column, no top and no bottom (it stands on the slab). The walls on the -y and +y sides run the form's whole
    outer width along x, those on the -x and +x sides fit between them: no two walls overlap."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    ox0, ox1, oy0, oy1 = x0 - wall, x1 + wall, y0 - wall, y1 + wall
    return [((ox0, oy0, z0), (ox1, y0, z1)), ((ox0, y1, z0), (ox1, oy1, z1)),
            ((ox0, y0, z0), (x0, y1, z1)), ((x1, y0, z0), (ox1, y1, z1))]


def _tint(rng: np.random.Generator, base, spread: float = 0.05) -> tuple[float, float, float]:
    t = np.clip(np.asarray(base) * rng.normal(1.0, spread, 3), 0.02, 1.0)
    return (float(t[0]), float(t[1]), float(t[2]))


def _overlaps(lo, hi, taken: list[tuple[tuple, tuple]], margin: float) -> bool:
    for tlo, thi in taken:
        if lo[0] < thi[0] + margin and hi[0] > tlo[0] - margin and lo[1] < thi[1] + margin and hi[1] > tlo[1] - margin:
            return True
    return False


def build_site(seed: int, removals: bool = False) -> Site:
    """Lay the site out for ``seed``: the same seed gives the same site in every preset. ``removals``: some
    things the crane cameras see at stage 0 are gone at stage 1 (the upper site cabin taken away, the inner
    block wall wall_2 taken down, timber stack 11 used up), for measuring removal (the ``small-removal``
    preset); stage 0, and so the survey, is the same either way."""
    rng = np.random.default_rng([seed, 0x517E])
    boxes: list[Box] = []

    def add(lo, hi, material, tint, label, first=0, last=-1):
        boxes.append(Box(tuple(map(float, lo)), tuple(map(float, hi)), material, tint, label, first, last))

    g = GROUND_HALF
    add((-g, -g, -1.0), (g, g, 0.0), "ground", (1.0, 1.0, 1.0), "ground")
    bx0, by0, bx1, by1 = BUILDING
    add((bx0, by0, 0.0), (bx1, by1, SLAB_TOP), "concrete", _tint(rng, (1, 1, 0.98)), "slab")

    # Column grid: 9 x 6 columns, 0.5 m square, one storey; repetition is deliberate (hard for 3D features).
    xs = np.linspace(bx0 + 0.25, bx1 - 0.25, 9)
    ys = np.linspace(by0 + 0.25, by1 - 0.25, 6)
    top1 = SLAB_TOP + STOREY
    for i, x in enumerate(xs):
        for j, y in enumerate(ys):
            first = 0 if i <= 4 else 1
            add((x - 0.25, y - 0.25, SLAB_TOP), (x + 0.25, y + 0.25, top1), "concrete", _tint(rng, (1, 1, 0.98), 0.03),
                f"column_{i}_{j}", first)
            if i == 5 and j % 2 == 0:
                # Column formwork standing at stage 0, struck (removed) once the column is cast: an open-topped
                # shell of four walls (FORMWORK_WALL_M), one tint (one draw of rng, as the closed box had).
                form_tint = _tint(rng, (0.78, 0.50, 0.24))
                for lo, hi in formwork_walls((x - 0.25, y - 0.25, SLAB_TOP), (x + 0.25, y + 0.25, top1), FORMWORK_WALL_M):
                    add(lo, hi, "formwork", form_tint, f"column_formwork_{i}_{j}", 0, 0)

    # Partial block walls on the perimeter and inside, growing with the stages.
    t = 0.2
    walls = [
        ((bx0 + 0.5, by0 + 0.05, SLAB_TOP), (bx0 + 14.0, by0 + 0.05 + t, SLAB_TOP + 2.1), 0),
        ((bx0 + 0.05, by0 + 0.5, SLAB_TOP), (bx0 + 0.05 + t, by0 + 15.0, SLAB_TOP + 1.5), 0),
        ((bx0 + 10.0, by0 + 8.0, SLAB_TOP), (bx0 + 10.0 + t, by0 + 16.0, SLAB_TOP + 2.6), 0),
        ((bx0 + 0.5, by1 - 0.25, SLAB_TOP), (bx0 + 20.0, by1 - 0.05, SLAB_TOP + 3.0), 1),
        ((bx0 + 15.0, by0 + 0.05, SLAB_TOP), (bx0 + 28.0, by0 + 0.05 + t, SLAB_TOP + 1.2), 1),
        ((bx0 + 25.0, by0 + 4.0, SLAB_TOP), (bx0 + 25.0 + t, by0 + 12.0, SLAB_TOP + 3.0), 1),
    ]
    for k, (lo, hi, first) in enumerate(walls):
        add(lo, hi, "blockwall", _tint(rng, (0.95, 0.93, 0.9), 0.04), f"wall_{k}", first, 0 if removals and k == 2 else -1)

    # Stage 1: deck formwork for the second slab over the first bays; stage 2: the second slab cast there.
    add((bx0, by0, top1), (xs[3] + 0.25, by1, top1 + 0.05), "formwork", _tint(rng, (0.85, 0.66, 0.26)),
        "deck_formwork", 1, 1)
    add((bx0, by0, top1), (xs[4] + 0.25, by1, top1 + 0.3), "concrete", _tint(rng, (1, 1, 0.98)), "slab_2", 2)
    for i, x in enumerate(xs[:4]):
        for j, y in enumerate(ys):
            add((x - 0.25, y - 0.25, top1 + 0.3), (x + 0.25, y + 0.25, top1 + 0.3 + STOREY), "concrete",
                _tint(rng, (1, 1, 0.98), 0.03), f"column2_{i}_{j}", 2)

    taken: list[tuple[tuple, tuple]] = [((bx0, by0), (bx1, by1))]

    # Crane mast: four chords and horizontal struts (lattice), on a concrete base.
    mx, my = MAST_XY
    h = 0.8
    add((mx - 2, my - 2, 0.0), (mx + 2, my + 2, 1.0), "concrete", _tint(rng, (0.9, 0.9, 0.88)), "mast_base")
    for sx in (-1, 1):
        for sy in (-1, 1):
            cx, cy = mx + sx * h, my + sy * h
            add((cx - 0.1, cy - 0.1, 1.0), (cx + 0.1, cy + 0.1, MAST_HEIGHT), "steel", (0.86, 0.70, 0.12), "mast_chord")
    for z in np.arange(3.0, MAST_HEIGHT, 2.5):
        add((mx - h, my - h - 0.06, z), (mx + h, my - h + 0.06, z + 0.12), "steel", (0.86, 0.70, 0.12), "mast_strut")
        add((mx - h, my + h - 0.06, z), (mx + h, my + h + 0.06, z + 0.12), "steel", (0.86, 0.70, 0.12), "mast_strut")
        add((mx - h - 0.06, my - h, z), (mx - h + 0.06, my + h, z + 0.12), "steel", (0.86, 0.70, 0.12), "mast_strut")
        add((mx + h - 0.06, my - h, z), (mx + h + 0.06, my + h, z + 0.12), "steel", (0.86, 0.70, 0.12), "mast_strut")
    taken.append(((mx - 3, my - 3), (mx + 3, my + 3)))

    # Containers along the east edge, one stacked; site cabins in the north-west corner.
    colours = [(0.62, 0.16, 0.10), (0.12, 0.30, 0.55), (0.15, 0.42, 0.22), (0.80, 0.78, 0.72), (0.70, 0.40, 0.10)]
    for k in range(4):
        y0 = 4.0 + 7.0 * k
        lo, hi = (31.0, y0, 0.0), (33.44, y0 + 6.06, 2.59)
        add(lo, hi, "container", _tint(rng, colours[k % 5]), f"container_{k}")
        taken.append(((lo[0], lo[1]), (hi[0], hi[1])))
    add((31.0, 4.0, 2.59), (33.44, 10.06, 5.18), "container", _tint(rng, colours[4]), "container_stacked")
    for k in range(3):
        lo = (-37.0 + 3.2 * k, 20.0, 0.0)
        add(lo, (lo[0] + 3.0, 26.0, 2.8), "cabin", _tint(rng, (0.88, 0.88, 0.85), 0.02), f"cabin_{k}")
    add((-37.0, 20.0, 2.8), (-31.0, 26.0, 5.6), "cabin", _tint(rng, (0.88, 0.88, 0.85), 0.02), "cabin_upper", 0,
        0 if removals else -1)
    taken.append(((-38.0, 19.0), (-27.0, 27.0)))

    # Material stacks in the yard: timber, rebar bundles, pallets of blocks, formwork panel stacks.
    kinds = [
        ("timber", (1.2, 3.6), (0.3, 0.9), (0.70, 0.52, 0.33)),
        ("rebar", (0.6, 6.0), (0.2, 0.5), (0.38, 0.24, 0.16)),
        ("blockwall", (1.0, 1.2), (0.8, 1.1), (0.85, 0.83, 0.8)),
        ("formwork", (1.22, 2.44), (0.4, 1.0), (0.80, 0.52, 0.25)),
    ]
    placed, tries = 0, 0
    while placed < 22 and tries < 2000:
        tries += 1
        mat, (w, ln), (h0, h1), base = kinds[int(rng.integers(len(kinds)))]
        if rng.random() < 0.5:
            w, ln = ln, w
        x = rng.uniform(-37.0, 37.0 - w)
        y = rng.uniform(-27.0, 27.0 - ln)
        lo, hi = (x, y), (x + w, y + ln)
        if _overlaps(lo, hi, taken, 1.5):
            continue
        add((x, y, 0.0), (x + w, y + ln, rng.uniform(h0, h1)), mat, _tint(rng, base), f"stack_{placed}_{mat}",
            0 if placed < 16 else 1, 0 if removals and placed == 11 else -1)
        taken.append((lo, hi))
        placed += 1
    # Small clutter (barrels, boxes, cones) for texture-poor gaps.
    for k in range(30):
        s = rng.uniform(0.3, 0.8)
        x, y = rng.uniform(-38, 38), rng.uniform(-28, 28)
        if _overlaps((x, y), (x + s, y + s), taken, 0.3):
            continue
        mat = ["container", "steel", "timber"][k % 3]
        base = [(0.2, 0.35, 0.6), (0.9, 0.45, 0.1), (0.6, 0.45, 0.3)][k % 3]
        add((x, y, 0.0), (x + s, y + s, rng.uniform(0.4, 1.0)), mat, _tint(rng, base), f"clutter_{k}")
        taken.append(((x, y), (x + s, y + s)))

    # Hoarding (2.2 m site fence) with a gate gap on the south side.
    sx, sy = SITE_HALF
    th = 0.05
    tint = _tint(rng, (0.20, 0.45, 0.30))
    add((-sx, -sy - th, 0.0), (-6.0, -sy, 2.2), "hoarding", tint, "hoarding_s1")
    add((6.0, -sy - th, 0.0), (sx, -sy, 2.2), "hoarding", tint, "hoarding_s2")
    add((-sx, sy, 0.0), (sx, sy + th, 2.2), "hoarding", tint, "hoarding_n")
    add((-sx - th, -sy, 0.0), (-sx, sy, 2.2), "hoarding", tint, "hoarding_w")
    add((sx, -sy, 0.0), (sx + th, sy, 2.2), "hoarding", tint, "hoarding_e")

    return Site(tuple(boxes), ("slab and first columns", "full column grid, walls, deck formwork", "second slab"))
