"""A busy site (``sim generate --busy``): workers, trucks, an excavator, the crane's hook and load, and a
parked van, moving over the crane cameras' frames, with their ground truth per frame.

Every actor is made of axis-aligned boxes (like :mod:`edgeagent.sim.scene`) whose positions are a pure
function of the frame time ``t`` (seconds from the frame's stage's first frame, ``x interval_s``: ``sim generate
--interval``, else the preset's ``1 / fps``; the same clock for every camera, so that two cameras see an actor
at the same place in their frames of the same index). Each construction stage is a day of its own: the same
actors come back and their timelines are fractions of the stage's duration ``T``, so that every preset, the
6-frame tiny one included, sees each kind:

- **workers** (hi-vis, 0.5 x 0.4 x 1.75 m) walk to and fro at 1.2 m/s (a typical walking speed on site)
  on the slab along the lines midway between column rows, the whole sequence;
- **delivery truck** (2.5 m wide, 8 m long, 3.2 m high: cab and bed) drives in at the south gate at
  3 m/s, parks south of the building from 0.25 T to 0.6 T (briefly parked) and drives out again;
- **passing truck** crosses the yard east to west at 3 m/s along a lane south of the building, at x = 0
  at 0.55 T, never stopping;
- **excavator** (tracks, body, boom, bucket) at a free spot of the yard swings its boom between east and
  west and dips its bucket, a 15 s dig-swing cycle;
- **crane hook and load** (a 1.2 x 2.4 x 0.8 m bundle under a hook block on a cable from the jib) hangs
  from the trolley on the slewing jib (the crane cameras' own slew, so it stays in the jib and cab
  cameras' views), the trolley running to and fro between 20 and 28 m at 0.8 m/s, the load hoisted
  between 6 and 14 m above the ground at 0.6 m/s and swinging as a pendulum (period ``2 pi sqrt(L / g)`` for the cable length L, amplitude 0.8 m);
- **parked van** (2 x 5 x 2 m) stands by the site cabins from 0.15 T to 0.85 T (stays a while).

The survey is not changed (it is flown before: a bundle of the plain site of the same preset and seed
serves). The static ground truth (clouds, meshes) holds none of them: they are not the site's geometry.
Shadows: actors shade one another but cast none on the static scene (a documented simplification).

Ground truth per frame (``cameras/<name>/gt/actors/NNNNNN.png``): an 8-bit label image, 0 = no actor,
``k`` = actor ``k`` (ids in ``sim.json["busy"]["actors"]``); the frame's depth map (``gt/depth``) is what
the camera sees, actors included. ``sim.json["busy"]["frames"][camera]`` lists, per frame, each visible
actor's id, kind, pixel count and pixel box ``[x0, y0, x1, y1]`` (inclusive).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edgeagent.sim.scene import BUILDING, MAST_HEIGHT, MAST_XY, SLAB_TOP, Box, Site

__all__ = ["Actor", "ActorBox", "busy_actors", "actor_boxes", "composite", "frame_record", "stay_s", "WALK_MPS", "TRUCK_MPS"]

#: Walking speed of a worker (m/s) and a truck's speed on site (m/s, ~11 km/h, below the usual 15-20 km/h
#: site limits).
WALK_MPS = 1.2
TRUCK_MPS = 3.0
#: Standard gravity (m/s^2), for the load's pendulum.
G = 9.81
HIVIS = (0.95, 0.50, 0.05)
#: An excavator's dig-swing-dump cycle (s; 15-20 s for a mid-size excavator's 90-degree swing cycle), a
#: tower crane's trolley and hoist speeds (m/s; a small tower crane's lower gears: 0.5-1 m/s).
EXCAVATOR_CYCLE_S = 15.0
TROLLEY_MPS = 0.8
HOIST_MPS = 0.6


@dataclass(frozen=True)
class Actor:
    """One moving or parked thing: ``id`` (1..255, its label in the masks), ``kind`` (worker, truck,
    excavator, crane_load, van), ``label``, and the parameters its boxes are computed from."""

    id: int
    kind: str
    label: str
    params: dict

    def todict(self) -> dict:
        return {"id": self.id, "kind": self.kind, "label": self.label,
                **{k: (np.round(np.asarray(v, float), 4).tolist() if isinstance(v, (tuple, list, np.ndarray)) else v)
                   for k, v in self.params.items()}}


@dataclass(frozen=True)
class ActorBox:
    box: Box
    actor: int


def _free(lo, hi, site: Site, margin: float = 0.3) -> bool:
    """No static box other than the ground and the slab overlaps the footprint ``lo``-``hi`` (x, y)."""
    for b in site.boxes:
        if b.label in ("ground", "slab") or b.label.startswith("hoarding"):
            continue
        if lo[0] < b.hi[0] + margin and hi[0] > b.lo[0] - margin and lo[1] < b.hi[1] + margin and hi[1] > b.lo[1] - margin:
            return False
    return True


def _clear_x(site: Site, candidates, y0: float, y1: float, half_w: float) -> float:
    """The candidate x whose corridor ``[x - half_w, x + half_w] x [y0, y1]`` is free (else the first)."""
    for x in candidates:
        if _free((x - half_w, y0), (x + half_w, y1), site):
            return float(x)
    return float(candidates[0])


def _clear_y(site: Site, candidates, x0: float, x1: float, half_w: float) -> float:
    for y in candidates:
        if _free((x0, y - half_w), (x1, y + half_w), site):
            return float(y)
    return float(candidates[0])


def busy_actors(site: Site, seed: int, duration_s: float) -> list[Actor]:
    """The actors of a busy site for ``seed``, over a sequence of ``duration_s`` seconds."""
    rng = np.random.default_rng([seed, 0xAC7])
    T = max(float(duration_s), 1e-6)
    bx0, by0, bx1, by1 = BUILDING
    actors: list[Actor] = []

    # Workers on the slab, walking along x = const lines between column rows (no column or wall on them).
    xs = np.linspace(bx0 + 0.25, bx1 - 0.25, 9)
    lanes = (xs[:-1] + xs[1:]) / 2
    for k in range(6):
        x = float(lanes[int(rng.integers(len(lanes)))]) + float(rng.uniform(-0.4, 0.4))
        y0, y1 = by0 + 1.5, by1 - 1.5
        actors.append(Actor(len(actors) + 1, "worker", f"worker_{k}", {
            "x": x, "y_range": (y0, y1), "phase_m": float(rng.uniform(0, 2 * (y1 - y0))),
            "speed_mps": WALK_MPS * float(rng.uniform(0.8, 1.1))}))

    # Delivery truck: in at the south gate (x in [-6, 6] at y = -30), parks short of the building, out again.
    tx = _clear_x(site, [0.0, -2.5, 2.5, -4.0, 4.0], -36.0, by0 - 1.0, 1.6)
    park_y = by0 - 1.5 - 4.0  # its centre, the truck's front 1.5 m from the building's edge
    start_y = -38.0
    drive = (park_y - start_y) / TRUCK_MPS
    actors.append(Actor(len(actors) + 1, "truck", "delivery_truck", {
        "x": tx, "start_y": start_y, "park_y": park_y, "arrive_s": 0.25 * T, "leave_s": 0.6 * T, "drive_s": drive}))

    # Passing truck: east to west along a lane south of the building, at x = 0 at 0.55 T.
    ly = _clear_y(site, [-22.0, -24.0, -20.0, -26.0, -15.0], -36.0, 36.0, 1.6)
    actors.append(Actor(len(actors) + 1, "truck", "passing_truck", {"y": ly, "x_mid": 0.0, "t_mid": 0.55 * T}))

    # Excavator: the first free 7 x 7 m spot of a few in the yard.
    spots = [(-30.0, -20.0), (-15.0, -20.0), (10.0, -24.0), (-30.0, 5.0), (28.0, -5.0)]
    ex = next((s for s in spots if _free((s[0] - 3.5, s[1] - 3.5), (s[0] + 3.5, s[1] + 3.5), site)), spots[0])
    actors.append(Actor(len(actors) + 1, "excavator", "excavator", {
        "xy": ex, "period_s": EXCAVATOR_CYCLE_S, "phase": float(rng.uniform(0, 2 * np.pi))}))

    # The crane's hook and load.
    actors.append(Actor(len(actors) + 1, "crane_load", "hook_and_load", {
        "trolley_m": (20.0, 28.0), "load_z": (6.0, 14.0), "swing_m": 0.8, "swing_phase": float(rng.uniform(0, 2 * np.pi)),
        "trolley_phase_m": float(rng.uniform(0, 16.0)), "hoist_phase_m": float(rng.uniform(0, 16.0))}))

    # A van parked by the site cabins for most of the sequence.
    vy = _clear_y(site, [17.0, 16.5, 28.0], -36.0, -31.0, 1.1)
    actors.append(Actor(len(actors) + 1, "van", "parked_van", {"xy": (-33.5, vy), "from_s": 0.15 * T, "to_s": 0.85 * T}))
    return actors


def stay_s(actor: dict) -> float:
    """The longest time (s) ``actor`` (its ``sim.json["busy"]["actors"]`` record) stands at one place: 0 for
    what keeps moving (workers, the passing truck, the crane's hook and load), the parked time for the delivery
    truck and the van, ``inf`` for the excavator (its tracks and body keep one spot in every stage; only the
    boom swings). Ground truth, for scoring only: what a change report may show is what stayed longer than
    the site model's time constant."""
    kind = actor["kind"]
    if kind == "truck" and "park_y" in actor:
        return max(0.0, float(actor["leave_s"]) - float(actor["arrive_s"]))
    if kind == "van":
        return max(0.0, float(actor["to_s"]) - float(actor["from_s"]))
    if kind == "excavator":
        return float("inf")
    return 0.0


def _finite(v: float) -> float | None:
    return None if not np.isfinite(v) else round(float(v), 6)


def _pingpong(s: float, span: float) -> float:
    """Distance ``s`` travelled to and fro over ``[0, span]`` -> the position in it."""
    s = s % (2 * span)
    return s if s <= span else 2 * span - s


def _b(lo, hi, material: str, tint, label: str) -> Box:
    return Box(tuple(float(v) for v in lo), tuple(float(v) for v in hi), material, tuple(float(v) for v in tint), label)


def _truck(cx: float, cy: float, along_y: bool, heading: float, label: str) -> list[Box]:
    """A truck centred at (cx, cy), 8 m long along y (or x), cab at the ``heading`` (+1/-1) end."""
    half_l, half_w = 4.0, 1.25
    cab_c = heading * (half_l - 1.0)
    bed_c = -heading * 1.0
    def span(c, h):
        return (c - h, c + h)
    if along_y:
        cab = _b((cx - half_w, cy + span(cab_c, 1.0)[0], 0.4), (cx + half_w, cy + span(cab_c, 1.0)[1], 3.2), "container",
                 (0.85, 0.85, 0.82), f"{label}_cab")
        bed = _b((cx - half_w, cy + span(bed_c, 3.0)[0], 0.4), (cx + half_w, cy + span(bed_c, 3.0)[1], 1.6), "steel",
                 (0.35, 0.36, 0.4), f"{label}_bed")
        chassis = _b((cx - half_w + 0.2, cy - half_l, 0.0), (cx + half_w - 0.2, cy + half_l, 0.4), "steel",
                     (0.08, 0.08, 0.08), f"{label}_wheels")
    else:
        cab = _b((cx + span(cab_c, 1.0)[0], cy - half_w, 0.4), (cx + span(cab_c, 1.0)[1], cy + half_w, 3.2), "container",
                 (0.75, 0.15, 0.1), f"{label}_cab")
        bed = _b((cx + span(bed_c, 3.0)[0], cy - half_w, 0.4), (cx + span(bed_c, 3.0)[1], cy + half_w, 1.6), "steel",
                 (0.35, 0.36, 0.4), f"{label}_bed")
        chassis = _b((cx - half_l, cy - half_w + 0.2, 0.0), (cx + half_l, cy + half_w - 0.2, 0.4), "steel",
                     (0.08, 0.08, 0.08), f"{label}_wheels")
    return [cab, bed, chassis]


def actor_boxes(actor: Actor, t: float, slew_deg: float) -> list[Box]:
    """The boxes of ``actor`` at frame time ``t`` (s); ``slew_deg``: the crane's slew angle then (the
    azimuth of the jib, degrees counter-clockwise from +x). Empty when it is not on site."""
    p = actor.params
    if actor.kind == "worker":
        y0, y1 = p["y_range"]
        y = y0 + _pingpong(p["phase_m"] + p["speed_mps"] * t, y1 - y0)
        x = p["x"]
        z = SLAB_TOP
        return [_b((x - 0.25, y - 0.2, z), (x + 0.25, y + 0.2, z + 1.45), "cabin", HIVIS, f"{actor.label}_body"),
                _b((x - 0.13, y - 0.13, z + 1.45), (x + 0.13, y + 0.13, z + 1.75), "cabin", (0.95, 0.9, 0.2),
                   f"{actor.label}_helmet")]
    if actor.kind == "truck" and "park_y" in p:
        arrive, leave, drive = p["arrive_s"], p["leave_s"], p["drive_s"]
        if t < arrive - drive or t > leave + drive:
            return []
        if t < arrive:
            y = p["park_y"] - TRUCK_MPS * (arrive - t)
        elif t <= leave:
            y = p["park_y"]
        else:
            y = p["park_y"] - TRUCK_MPS * (t - leave)
        return _truck(p["x"], y, True, +1.0, actor.label)
    if actor.kind == "truck":
        x = p["x_mid"] - TRUCK_MPS * (t - p["t_mid"])
        if abs(x) > 42.0:
            return []
        return _truck(x, p["y"], False, -1.0, actor.label)
    if actor.kind == "excavator":
        x, y = p["xy"]
        ph = 2 * np.pi * t / p["period_s"] + p["phase"]
        side = 1.0 if np.sin(ph) >= 0 else -1.0  # the boom points east or west (boxes stay axis-aligned)
        dip = 0.5 * (1 + np.cos(2 * ph))  # 0..1: the bucket down at each swing's middle
        boxes = [_b((x - 1.8, y - 2.2, 0.0), (x + 1.8, y + 2.2, 0.8), "steel", (0.1, 0.1, 0.1), "excavator_tracks"),
                 _b((x - 1.4, y - 1.4, 0.8), (x + 1.4, y + 1.4, 2.8), "container", (0.92, 0.72, 0.1), "excavator_body")]
        bx = x + side * 1.4
        boxes.append(_b((min(bx, bx + side * 3.2), y - 0.3, 2.0), (max(bx, bx + side * 3.2), y + 0.3, 2.6), "steel",
                        (0.92, 0.72, 0.1), "excavator_boom"))
        tip = bx + side * 3.2
        zb = 0.1 + 1.6 * (1 - dip)
        boxes.append(_b((min(tip, tip + side * 0.9), y - 0.5, zb), (max(tip, tip + side * 0.9), y + 0.5, zb + 0.8), "steel",
                        (0.3, 0.3, 0.3), "excavator_bucket"))
        return boxes
    if actor.kind == "crane_load":
        r0, r1 = p["trolley_m"]
        r = r0 + _pingpong(p["trolley_phase_m"] + TROLLEY_MPS * t, r1 - r0)
        z0, z1 = p["load_z"]
        zl = z0 + _pingpong(p["hoist_phase_m"] + HOIST_MPS * t, z1 - z0)
        jib_z = MAST_HEIGHT + 1.0
        length = jib_z - zl
        w = np.sqrt(G / max(length, 1.0))
        az = np.radians(slew_deg)
        radial = np.array([np.cos(az), np.sin(az)])
        tangent = np.array([-radial[1], radial[0]])
        swing = p["swing_m"] * np.sin(w * t + p["swing_phase"])
        hx, hy = np.asarray(MAST_XY) + r * radial + swing * tangent
        return [_b((hx - 0.03, hy - 0.03, zl + 1.6), (hx + 0.03, hy + 0.03, jib_z), "steel", (0.2, 0.2, 0.2), "crane_cable"),
                _b((hx - 0.25, hy - 0.25, zl + 1.0), (hx + 0.25, hy + 0.25, zl + 1.6), "container", (0.95, 0.75, 0.05),
                   "crane_hook"),
                _b((hx - 0.6, hy - 1.2, zl), (hx + 0.6, hy + 1.2, zl + 0.8), "rebar", (0.38, 0.24, 0.16), "crane_load")]
    if actor.kind == "van":
        if not p["from_s"] <= t <= p["to_s"]:
            return []
        x, y = p["xy"]
        return [_b((x - 1.0, y - 2.5, 0.0), (x + 1.0, y + 2.5, 2.0), "cabin", (0.9, 0.9, 0.92), "van_body")]
    raise ValueError(f"unknown actor kind {actor.kind!r}")


def scene_at(actors: list[Actor], t: float, slew_deg: float) -> tuple[Site, np.ndarray]:
    """The actors at ``t`` as a :class:`~edgeagent.sim.scene.Site` of their boxes (None when none is on
    site) and the actor id of each box."""
    boxes: list[Box] = []
    ids: list[int] = []
    for a in actors:
        for b in actor_boxes(a, t, slew_deg):
            boxes.append(b)
            ids.append(a.id)
    return Site(tuple(boxes), ("busy",)), np.asarray(ids, np.int32)


def composite(static_rgb: np.ndarray, static_depth: np.ndarray, actor_rgb: np.ndarray, actor_depth: np.ndarray,
              actor_box: np.ndarray, box_actor: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The frame with the actors in front of the static site: rgb (H,W,3) float32, z-depth (H,W) float32
    (0 = sky) and the actor label (H,W) uint8 (0 = none). Pure: per pixel, the nearer hit wins."""
    hit = actor_depth > 0
    front = hit & ((static_depth <= 0) | (actor_depth < static_depth))
    rgb = np.where(front[..., None], actor_rgb, static_rgb).astype(np.float32)
    depth = np.where(front, actor_depth, static_depth).astype(np.float32)
    label = np.zeros(static_depth.shape, np.uint8)
    label[front] = box_actor[actor_box[front]].astype(np.uint8)
    return rgb, depth, label


def frame_record(index: int, label: np.ndarray, actors: list[Actor]) -> dict:
    """sim.json record of one frame's visible actors: id, kind, pixels, box ``[x0, y0, x1, y1]`` (pixels,
    inclusive; (0, 0) = the top-left pixel)."""
    kinds = {a.id: a.kind for a in actors}
    vis = []
    for aid in np.unique(label[label > 0]):
        ys, xs = np.nonzero(label == aid)
        vis.append({"actor": int(aid), "kind": kinds[int(aid)], "pixels": int(len(xs)),
                    "box_px": [int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max())]})
    return {"index": int(index), "visible": vis}


def render_actors(static, K, pose, t: float, slew_deg: float, actors: list[Actor], bank, sun) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One busy frame: ``static`` (the site's :class:`~edgeagent.sim.render.RenderResult` for this pose)
    with the actors at time ``t`` rendered in front of it (:func:`composite`): rgb, depth, label."""
    from edgeagent.sim.render import Renderer

    scene, box_actor = scene_at(actors, t, slew_deg)
    if not scene.boxes:
        return static.rgb, static.depth, np.zeros(static.depth.shape, np.uint8)
    res = Renderer(scene, 0, bank, sun).render(K, pose)
    return composite(static.rgb, static.depth, res.rgb, res.depth, res.box, box_actor)


class BusyRun:
    """The busy frames of one ``generate`` run: the actors, the crane's slew per frame index, and the
    per-frame records (filled by :meth:`frame` from the render threads)."""

    def __init__(self, actors: dict[int, list[Actor]], slew: dict[int, float], interval_s: float, seed: int, finish,
                 first: dict[int, int], durations: dict[int, float]):
        #: Per stage: its actors (the same ids, labels and paths; the timelines of that stage's day), its first
        #: frame index (the stage's clock starts there) and its duration (s).
        self.by_stage, self.first, self.durations = actors, first, durations
        self.actors = actors[min(actors)]
        self.slew, self.interval_s, self.seed, self._finish = slew, interval_s, seed, finish
        self.frames: dict[str, dict[int, dict]] = {}

    @classmethod
    def make(cls, site: Site, seed: int, cfg: dict, cam_frames: dict, finish) -> BusyRun:
        from edgeagent.sim.generate import frame_interval_s
        from edgeagent.sim.presets import CAMERAS

        interval = frame_interval_s(cfg)
        # Each construction stage is its own day on site: its frames' clock starts at the stage's first frame,
        # and the trucks, the van and the workers come and go within it (the excavator keeps its spot).
        frames = max(cam_frames.values(), key=len)
        first: dict[int, int] = {}
        count: dict[int, int] = {}
        for f in frames:
            first[f.stage] = min(first.get(f.stage, f.index), f.index)
            count[f.stage] = count.get(f.stage, 0) + 1
        # The slewing part's azimuth per frame index: a crane-mounted camera's slew (all of them ride on it).
        crane = next((nm for nm in cam_frames if CAMERAS[nm]["mount"] == "crane"), None)
        slew = {f.index: float(f.slew_deg) for f in cam_frames[crane]} if crane else {}
        durations = {st: n * interval for st, n in count.items()}
        actors = {st: busy_actors(site, seed, d) for st, d in durations.items()}
        return cls(actors, slew, interval, seed, finish, first, durations)

    def clock(self, f) -> tuple[float, list[Actor]]:
        """Frame ``f``'s time on its stage's clock (s) and that stage's actors."""
        return (f.index - self.first[f.stage]) * self.interval_s, self.by_stage[f.stage]

    def frame(self, cdir, name: str, ci: int, f, static, K, bank, sun) -> np.ndarray:
        """Render, finish and write frame ``f`` of camera ``name`` (PNG, depth, label); its 8-bit image."""
        import cv2

        from edgeagent.errors import SimError

        t, actors = self.clock(f)
        rgb, depth, label = render_actors(static, K, f.pose, t, self.slew.get(f.index, 142.0), actors, bank, sun)
        img = self._finish(rgb, np.random.default_rng([self.seed, 4, ci, f.index]), 0.6, 2.0, 1.0)
        path = cdir / "frames" / f"{f.index:06d}.png"
        if not cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
            raise SimError(f"{path}: cannot write frame")
        np.save(cdir / "gt" / "depth" / f"{f.index:06d}.npy", depth)
        (cdir / "gt" / "actors").mkdir(parents=True, exist_ok=True)
        mpath = cdir / "gt" / "actors" / f"{f.index:06d}.png"
        if not cv2.imwrite(str(mpath), label):
            raise SimError(f"{mpath}: cannot write the actor mask")
        self.frames.setdefault(name, {})[f.index] = {**frame_record(f.index, label, actors), "time_s": round(t, 6)}
        return img

    def record(self) -> dict:
        """``sim.json["busy"]``: the actors, the clock, the mask layout and each camera's frames."""
        return {
            "clock": ("t = (frame index - its stage's first index) x the camera's interval_s (s), the same for every "
                      "camera: each stage is its own day, its actors' timelines fractions of its duration"),
            "stage_duration_s": {str(st): round(d, 6) for st, d in sorted(self.durations.items())},
            # How long each stands at one place in each stage's day (s; null: it never leaves). Ground truth.
            "stays_s": {str(st): {str(a.id): _finite(stay_s(a.todict())) for a in acts}
                        for st, acts in sorted(self.by_stage.items())},
            "masks": "cameras/<name>/gt/actors/NNNNNN.png: uint8, 0 = no actor, k = actor id",
            "actors": [a.todict() for a in self.actors],
            "frames": {cam: [fr[i] for i in sorted(fr)] for cam, fr in sorted(self.frames.items())},
        }
