"""A busy site (``sim generate --busy``): actors move on their paths, the survey and the static ground truth
are those of the plain site, the per-frame masks say where the actors are (real renders of the tiny site)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from edgeagent.sim.actors import TRUCK_MPS, WALK_MPS, actor_boxes, busy_actors, composite
from edgeagent.sim.scene import BUILDING, build_site


def _centre(boxes) -> np.ndarray:
    lo = np.min([b.lo for b in boxes], axis=0)
    hi = np.max([b.hi for b in boxes], axis=0)
    return (lo + hi) / 2


@pytest.fixture(scope="module")
def actors():
    return {a.label: a for a in busy_actors(build_site(0), 0, duration_s=15.0)}


def test_actors_move_at_their_speeds_on_their_paths(actors):
    w = actors["worker_0"]
    a, b = _centre(actor_boxes(w, 1.0, 142.0)), _centre(actor_boxes(w, 1.5, 142.0))
    step = np.linalg.norm(a - b)
    assert 0 < step <= WALK_MPS * 1.1 * 0.5 + 1e-9
    # Workers stay on the slab, inside the building.
    bx0, by0, bx1, by1 = BUILDING
    for t in np.linspace(0, 15, 31):
        c = _centre(actor_boxes(w, t, 142.0))
        assert bx0 < c[0] < bx1 and by0 < c[1] < by1
    # The delivery truck: moving in, parked (the same place) between 0.25 T and 0.6 T, then driving out.
    truck = actors["delivery_truck"]
    parked = [_centre(actor_boxes(truck, t, 142.0)) for t in (4.0, 6.0, 8.5)]
    assert np.allclose(parked[0], parked[1]) and np.allclose(parked[1], parked[2])
    before = _centre(actor_boxes(truck, 3.0, 142.0))
    assert np.linalg.norm(before - parked[0]) == pytest.approx(TRUCK_MPS * 0.75)
    assert actor_boxes(truck, 100.0, 142.0) == []
    # The hook and load hang on the slewing jib: they turn with the crane.
    load = actors["hook_and_load"]
    c1, c2 = _centre(actor_boxes(load, 2.0, 142.0)), _centre(actor_boxes(load, 2.0, 100.0))
    assert np.linalg.norm(c1[:2] - c2[:2]) > 5.0
    # A van parked for most of the sequence, then gone.
    van = actors["parked_van"]
    assert actor_boxes(van, 7.0, 142.0) and not actor_boxes(van, 14.5, 142.0)


def test_composite_keeps_the_nearer_surface():
    static_rgb, actor_rgb = np.zeros((2, 2, 3), np.float32), np.ones((2, 2, 3), np.float32)
    static_depth = np.array([[10.0, 10.0], [0.0, 5.0]], np.float32)
    actor_depth = np.array([[4.0, 0.0], [7.0, 6.0]], np.float32)  # in front, none, over sky, behind
    box = np.zeros((2, 2), np.int32)
    rgb, depth, label = composite(static_rgb, static_depth, actor_rgb, actor_depth, box, np.array([3]))
    assert label.tolist() == [[3, 0], [3, 0]]
    assert depth.tolist() == [[4.0, 10.0], [7.0, 5.0]]
    assert rgb[0, 0, 0] == 1.0 and rgb[1, 1, 0] == 0.0


@pytest.fixture(scope="module")
def busy_tiny(tmp_path_factory) -> Path:
    from edgeagent.sim import generate

    return generate(tmp_path_factory.mktemp("busy") / "site", "tiny", seed=0, progress=False, busy=True)


def test_busy_site_keeps_the_survey_and_static_truth_and_masks_the_actors(busy_tiny, sim_tiny):
    busy, plain = Path(busy_tiny), Path(sim_tiny)
    # The survey and the static ground truth are the plain site's, byte for byte.
    for rel in sorted(p.relative_to(plain) for p in (plain / "survey").rglob("*") if p.is_file()):
        assert (busy / rel).read_bytes() == (plain / rel).read_bytes(), rel
    assert (busy / "gt" / "cloud_0.ply").read_bytes() == (plain / "gt" / "cloud_0.ply").read_bytes()
    meta, plain_meta = json.loads((busy / "sim.json").read_text()), json.loads((plain / "sim.json").read_text())
    assert "busy" not in plain_meta
    frames = meta["busy"]["frames"]["jib"]
    assert [f["index"] for f in frames] == list(range(6))
    kinds = {v["kind"] for f in frames for v in f["visible"]}
    assert {"worker", "truck", "crane_load"} <= kinds, kinds
    moved = 0
    for f in frames:
        idx = f["index"]
        label = cv2.imread(str(busy / "cameras" / "jib" / "gt" / "actors" / f"{idx:06d}.png"), cv2.IMREAD_UNCHANGED)
        depth = np.load(busy / "cameras" / "jib" / "gt" / "depth" / f"{idx:06d}.npy")
        depth0 = np.load(plain / "cameras" / "jib" / "gt" / "depth" / f"{idx:06d}.npy")
        img = cv2.imread(str(busy / "cameras" / "jib" / "frames" / f"{idx:06d}.png"))
        img0 = cv2.imread(str(plain / "cameras" / "jib" / "frames" / f"{idx:06d}.png"))
        on = label > 0
        # The actors stand in front of the static site where the mask says, and nowhere else.
        assert on.any()
        assert ((depth[on] < depth0[on]) | (depth0[on] == 0)).all()
        assert np.array_equal(depth[~on], depth0[~on])
        # The image too, away from the mask's edge (the lens blur spreads an actor over ~2 px).
        far = cv2.dilate(on.astype(np.uint8), np.ones((7, 7), np.uint8)) == 0
        assert np.array_equal(img[far], img0[far])
        assert not np.array_equal(img[on], img0[on])
        for v in f["visible"]:
            ys, xs = np.nonzero(label == v["actor"])
            assert v["pixels"] == len(xs) and v["box_px"] == [xs.min(), ys.min(), xs.max(), ys.max()]
        if idx:
            prev = cv2.imread(str(busy / "cameras" / "jib" / "gt" / "actors" / f"{idx - 1:06d}.png"), cv2.IMREAD_UNCHANGED)
            moved += int(not np.array_equal(prev > 0, on))
    assert moved >= 4  # the masks change from frame to frame: things move


def test_bench_actor_points_lie_on_the_actors(busy_tiny, sim_tiny):
    from edgeagent.bench.changes import _actor_points
    from edgeagent.bench.registration import Site

    meta = json.loads((Path(busy_tiny) / "sim.json").read_text())
    actors = busy_actors(build_site(0), 0, duration_s=6 / meta["cameras"][0]["fps"])
    frame = Site(Path(busy_tiny)).frames[3]
    pts = _actor_points(frame)
    assert len(pts) > 100
    slew = meta["cameras"][0]["frames"][3]["slew_deg"]  # the crane's, which the hook hangs from
    boxes = [b for a in actors for b in actor_boxes(a, frame["index"] / meta["cameras"][0]["fps"], slew)]
    lo = np.array([b.lo for b in boxes]) - 0.1
    hi = np.array([b.hi for b in boxes]) + 0.1
    inside = ((pts[:, None, :] >= lo[None]) & (pts[:, None, :] <= hi[None])).all(-1).any(1)
    assert inside.mean() > 0.8, inside.mean()
    assert len(_actor_points(Site(Path(sim_tiny)).frames[3])) == 0  # a plain site has none


def test_each_actor_says_how_long_it_stands_at_one_place():
    from edgeagent.sim.actors import stay_s

    recs = {a.label: a.todict() for a in busy_actors(build_site(0), 0, duration_s=9000.0)}
    stays = {label: stay_s(r) for label, r in recs.items()}
    assert stays["delivery_truck"] == pytest.approx(0.35 * 9000)  # parked 0.25 T to 0.6 T
    assert stays["parked_van"] == pytest.approx(0.7 * 9000)
    assert stays["excavator"] == float("inf")  # its tracks keep their spot in every stage; only the boom swings
    assert stays["passing_truck"] == stays["hook_and_load"] == stays["worker_0"] == 0.0
    # The same truck parks where stay_s says, for that long, on the actors' own clock.
    truck = next(a for a in busy_actors(build_site(0), 0, duration_s=9000.0) if a.label == "delivery_truck")
    at = [_centre(actor_boxes(truck, t, 142.0)) for t in (0.26 * 9000, 0.59 * 9000)]
    assert np.allclose(at[0], at[1])


def test_a_site_seen_at_a_capture_interval_runs_its_clock_and_actors_on_it(tmp_path, busy_tiny):
    from edgeagent.errors import SimError
    from edgeagent.sim import generate

    out = generate(tmp_path / "slow", "tiny", seed=0, progress=False, busy=True, interval_s=600.0)
    meta = json.loads((out / "sim.json").read_text())
    fast = json.loads((Path(busy_tiny) / "sim.json").read_text())
    cam = meta["cameras"][0]
    assert cam["interval_s"] == 600.0 and fast["cameras"][0]["interval_s"] == 0.5
    assert [f["time_s"] for f in cam["frames"]] == [600.0 * f["index"] for f in cam["frames"]]
    assert [f["time_s"] for f in meta["busy"]["frames"][cam["name"]]] == [600.0 * f["index"] for f in cam["frames"]]
    # The views are the same; the actors are where the 600-s clock puts them: workers 1.2 m/s x 600 s on.
    assert [f["centre"] for f in cam["frames"]] == [f["centre"] for f in fast["cameras"][0]["frames"]]
    workers = {a["id"] for a in meta["busy"]["actors"] if a["kind"] == "worker"}

    def boxes(m, i):
        return {v["actor"]: v["box_px"] for v in m["busy"]["frames"][cam["name"]][i]["visible"] if v["actor"] in workers}

    assert any(boxes(meta, i) != boxes(fast, i) for i in range(1, 6))
    # The stays, recorded per stage (the tiny preset has one): the van 0.7 of the 3600-s day, the excavator never leaves.
    assert meta["busy"]["stage_duration_s"] == {"0": 3600.0}
    van = next(a["id"] for a in meta["busy"]["actors"] if a["kind"] == "van")
    dig = next(a["id"] for a in meta["busy"]["actors"] if a["kind"] == "excavator")
    stays = meta["busy"]["stays_s"]["0"]
    assert stays[str(van)] == pytest.approx(0.7 * 3600) and stays[str(dig)] is None
    with pytest.raises(SimError, match="--interval"):
        generate(tmp_path / "bad", "tiny", seed=0, progress=False, interval_s=0.0)


def test_each_stage_is_a_day_of_its_own_on_the_actors_clock():
    from types import SimpleNamespace

    from edgeagent.sim.actors import BusyRun

    frames = [SimpleNamespace(index=i, stage=int(i >= 15), slew_deg=142.0) for i in range(30)]
    run = BusyRun.make(build_site(0), 0, {"fps": 2.0, "interval_s": 300.0}, {"jib": frames}, finish=None)
    assert run.durations == {0: 4500.0, 1: 4500.0}
    t14, acts0 = run.clock(frames[14])
    t15, acts1 = run.clock(frames[15])
    assert (t14, t15, run.clock(frames[29])[0]) == (4200.0, 0.0, 4200.0)  # stage 1's day starts at its first frame
    assert [a.label for a in acts0] == [a.label for a in acts1]  # the same actors come back each day
    truck = next(a for a in acts1 if a.label == "delivery_truck")
    assert truck.params["arrive_s"] == pytest.approx(0.25 * 4500)  # and park within the day
