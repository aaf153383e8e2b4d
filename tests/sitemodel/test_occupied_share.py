"""The occupied-share rule (``ChangeParams.min_occupied_share``): a voxel seen through in most of the frames
that looked at it is a walking line, not something built (real SiteModel, tests/sitemodel/corridor.py).

The model saved before ``passes`` was kept (``data/model_before_passes.{json,npz}``) was written by edgeagent
7f5f5a9 with ``corridor_rounds`` on ``SiteModel.create(scene.AOI, SiteModelParams(voxel_m=0.25, z_max=6.0))``
and ``SiteModel.to_bytes()`` (meta JSON, rows ``.npz``), the same frames as the tests here.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from edgeagent.config import parse_config
from edgeagent.errors import ConfigError
from edgeagent.sitemodel import ChangeParams, SiteModel, extract_changes
from edgeagent.sitemodel.model import PASSES_UNKNOWN
from tests.sitemodel.corridor import BEFORE, STEP, WALL, WORKER, corridor_rounds
from tests.sitemodel.scene import AOI, CAM_A, CAM_B, see
from tests.sitemodel.test_model import PARAMS

DATA = Path(__file__).parent / "data"
V = PARAMS.voxel_m
OFF = ChangeParams(min_occupied_share=0.0)


def _inside(xyz: np.ndarray, box, pad: float = V) -> np.ndarray:
    lo, hi = box
    return np.all((xyz >= lo - pad) & (xyz <= hi + pad), axis=1)


def _overlaps(region, box, pad: float = V) -> bool:
    lo, hi = box
    return bool(np.all(np.asarray(region.bbox_min) <= hi + pad) and np.all(np.asarray(region.bbox_max) >= lo - pad))


def _share(model: SiteModel, xyz: np.ndarray) -> np.ndarray:
    r = model.rows()
    rows = model._index[model.grid.flat(model.grid.ijk(xyz)[0])]
    h, p = r["hits"][rows].astype(float), r["passes"][rows].astype(float)
    return h / (h + p)


def test_passes_count_every_frame_that_saw_through_and_a_hit_does_not_reset_them():
    model = SiteModel.create(AOI, PARAMS)
    g = model.grid
    spot = np.array([[-2.9, 0.7, 1.25]])  # on the worker's face towards camera a
    key = g.flat(g.ijk(spot)[0])
    # (Two frames first: nothing above the highest voxel two frames hit is carved.)
    for i, boxes in enumerate(([WORKER], [WORKER], [], [], [WORKER], [])):
        model.fuse(see(CAM_A, boxes), CAM_A[0], 60.0 * i, "a")
    row = model._index[key][0]
    r = model.rows()
    assert (r["hits"][row], r["free"][row], r["passes"][row]) == (3, 1, 3)
    # A new row (created by this frame's hit) starts with no passes: rays before it existed are not counted.
    model.fuse(see(CAM_A, [WALL]), CAM_A[0], 400.0, "a")
    wall = model._index[g.flat(g.ijk(np.array([[1.0, 1.75, 0.75]]))[0])][0]
    assert wall >= 0 and model.rows()["passes"][wall] == 0


def test_a_walking_line_is_transient_while_a_wall_built_meanwhile_is_added():
    model = SiteModel.create(AOI, PARAMS)
    since = corridor_rounds(model)
    ch = extract_changes(model, since=since)
    added = [r for r in ch.regions if r.kind == "added"]
    assert len(added) == 1 and _overlaps(added[0], WALL) and not _overlaps(added[0], WORKER)
    assert not _inside(ch.added_xyz, WORKER).any() and _inside(ch.added_xyz, WALL).sum() >= 20
    assert any(_overlaps(t, WORKER) for t in ch.transient)
    # The worker's voxels were occupied in about a quarter of the frames that saw them, the wall's in all.
    assert np.median(_share(model, ch.added_xyz)) == 1.0
    spot = model.grid.centres(model.rows()["keys"][(model.rows()["hits"] >= 3)])
    assert np.median(_share(model, spot[_inside(spot, WORKER, 0.0) & (spot[:, 2] > 0.5)])) < 0.4
    # Without the rule the same frames put the walking line among the added regions: the rule is what holds it
    # back (it stood there in the last three rounds: its log-odds is above 0 and nothing saw through it since).
    off = extract_changes(model, since=since, params=OFF)
    assert any(_overlaps(r, WORKER) for r in off.regions if r.kind == "added")
    assert _inside(off.added_xyz, WORKER).sum() >= 4
    # Grazing rays of the other view clip the voxels the wall only half fills: the rule costs a few of those
    # (6 of 227 when measured), never the wall.
    assert _inside(ch.added_xyz, WALL).sum() >= 0.95 * _inside(off.added_xyz, WALL).sum()


def test_a_wall_built_on_a_former_walking_line_is_added_once_seen_more_often_than_seen_through():
    # A worker crosses the spot in rounds 3, 8 and 13 (its rows were created then, and seen through in between);
    # from round 14 on a pillar of the worker's size stands there: the same voxels.
    model = SiteModel.create(AOI, PARAMS)
    kw = dict(worker_rounds={3, 8, 13}, wall_from=14, wall=WORKER)
    since = corridor_rounds(model, range(17), **kw)
    early = extract_changes(model, since=since)
    assert not _inside(early.added_xyz, WORKER).any()  # hit in 6 rounds, seen through in 8: not yet
    assert any(_overlaps(t, WORKER) for t in early.transient)
    corridor_rounds(model, range(17, 35), **kw)
    late = extract_changes(model, since=since)
    added = [r for r in late.regions if r.kind == "added"]
    assert len(added) == 1 and _overlaps(added[0], WORKER)
    assert _inside(late.added_xyz, WORKER).sum() >= 10


def test_a_load_hung_over_the_sky_is_no_evidence_for_the_rule_and_the_time_constant_holds_it_back():
    # A low camera sees a load 3-4 m up against the sky: no ray ever passes behind it, so nothing counts against
    # it while it hangs nor after it has gone (no passes, no "gone"); only the time constant knows it was brief.
    low = (np.array([-9.0, -9.0, 1.0]), np.array([0.0, 0.0, 3.0]))
    load = (np.array([-4.0, -4.0, 3.0]), np.array([-3.0, -3.0, 4.0]))
    model = SiteModel.create(AOI, PARAMS)
    for i, boxes in enumerate([[]] * 3 + [[load]] * 3 + [[]] * 3):
        model.fuse(see(low, boxes, noise_m=0.02, seed=i), low[0], STEP * i, "low", seed=i)
    ground = see(low, [])
    ch = extract_changes(model, survey_xyz=ground)
    assert [r for r in ch.regions if r.kind == "added" and _overlaps(r, load)]
    r = model.rows()
    strong = r["hits"] >= 3
    assert np.all(r["passes"][strong][_inside(model.grid.centres(r["keys"][strong]), load)] == 0)
    held = extract_changes(model, survey_xyz=ground, params=ChangeParams(min_persist_s=600.0))
    assert not [r for r in held.regions if r.kind == "added"] and any(_overlaps(t, load) for t in held.transient)


def _saved_before_passes() -> SiteModel:
    return SiteModel.from_bytes((DATA / "model_before_passes.json").read_text(),
                                (DATA / "model_before_passes.npz").read_bytes(), where="model_before_passes")


def test_a_model_saved_before_passes_loads_and_the_rule_spares_its_rows(tmp_path):
    old = _saved_before_passes()
    assert old.n_clouds == 50 and len(old) > 0
    assert np.all(old.rows()["passes"] == PASSES_UNKNOWN)  # unknown, not "never seen through"
    since = BEFORE * STEP + 30.0
    # Its rows are exempt: the walking line is added as the edgeagent that saved it reported it ...
    ch = extract_changes(old, since=since)
    assert _inside(ch.added_xyz, WORKER).sum() >= 4
    assert extract_changes(old, since=since, params=OFF).to_json() == ch.to_json()
    # ... while the same frames fused now hold it back (without the projective test, which came after that
    # model and would add misses of its own: the rows must match the old fuse's).
    model = SiteModel.create(AOI, dataclasses.replace(PARAMS, see_through_cell=0.0))
    corridor_rounds(model)
    assert not _inside(extract_changes(model, since=since).added_xyz, WORKER).any()
    for k in ("keys", "hits", "free", "logodds"):
        np.testing.assert_array_equal(old.rows()[k], model.rows()[k], err_msg=k)
    # Fusing on: its rows stay unknown, rows created since count, and both survive a save.
    n = len(old)
    old.fuse(see(CAM_A, [WALL, (np.array([-6.0, -4.0, 0.0]), np.array([-5.0, -3.0, 1.0]))]), CAM_A[0], 2000.0, "a")
    old.fuse(see(CAM_A, [WALL]), CAM_A[0], 2060.0, "a")
    back = SiteModel.from_bytes(*old.to_bytes())
    p = back.rows()["passes"]
    assert np.all(p[:n] == PASSES_UNKNOWN) and len(back) > n and np.all(p[n:] < PASSES_UNKNOWN) and p[n:].max() >= 1


def test_min_occupied_share_is_a_validated_config_key():
    assert parse_config("[sitemodel]\n").sitemodel.min_occupied_share == 0.5
    assert parse_config("[sitemodel]\nmin_occupied_share = 0.0\n").sitemodel.min_occupied_share == 0.0
    with pytest.raises(ConfigError, match=r"sitemodel\.min_occupied_share: expected a number in \[0, 1\], got 1\.5"):
        parse_config("[sitemodel]\nmin_occupied_share = 1.5\n")
    assert ChangeParams().min_occupied_share == parse_config("[sitemodel]\n").sitemodel.min_occupied_share


def test_a_walking_line_emptied_is_no_removal_while_a_wall_taken_down_is():
    # The wall stands from the start; a worker crosses his spot now and then, then works there for the two
    # rounds before the baseline; after it the wall is taken down and the worker has moved on: both emptied.
    model = SiteModel.create(AOI, PARAMS)
    worker_rounds = {2, 5, 10, 11}
    for i in range(20):
        t = (i + 1) * STEP
        boxes = ([WORKER] if i in worker_rounds else []) + ([WALL] if i < 12 else [])
        for cam, name in ((CAM_A, "a"), (CAM_B, "b")):
            model.fuse(see(cam, boxes, noise_m=0.02, seed=int(t) + len(name)), cam[0], t, name, seed=i)
    since = 12 * STEP + 30.0
    ch = extract_changes(model, since=since)
    removed = [r for r in ch.regions if r.kind == "removed"]
    assert any(_overlaps(r, WALL) for r in removed) and _inside(ch.removed_xyz, WALL).sum() >= 20
    assert not _inside(ch.removed_xyz, WORKER).any() and not any(_overlaps(r, WORKER, 0.0) for r in removed)
    # The worker's voxels were seen full in fewer than half the looks they had while he came and went; without
    # the rule the same model reports his spot removed.
    off = extract_changes(model, since=since, params=OFF)
    assert _inside(off.removed_xyz, WORKER).sum() >= 4
    # Grazing rays cost the rule an edge voxel of the wall or so (141 of 142 when written), never the wall.
    assert _inside(ch.removed_xyz, WALL).sum() >= 0.95 * _inside(off.removed_xyz, WALL).sum()
