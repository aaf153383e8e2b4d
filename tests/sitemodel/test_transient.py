"""Moving and parked things are not site changes (tests/sitemodel/scene.py, real SiteModel): a truck parked for
less than the time constant, one that drove away, a worker walking through; a box that stays is added."""

from __future__ import annotations

import numpy as np

from edgeagent.sitemodel import ChangeParams, SiteModel, extract_changes
from tests.sitemodel.scene import AOI, BOX, CAM_A, CAM_B, see
from tests.sitemodel.test_model import PARAMS

TAU = 600.0  # s: the time constant of these tests
STEP = 60.0  # s between two frames of a camera


def _run(model: SiteModel, scene_at, t0: float, n: int) -> float:
    """Fuse ``n`` rounds of both cameras; ``scene_at(t)`` gives the boxes at time t."""
    t = t0
    for i in range(n):
        t += STEP
        for cam, name in ((CAM_A, "a"), (CAM_B, "b")):
            model.fuse(see(cam, scene_at(t), noise_m=0.02, seed=int(t) + len(name)), cam[0], t, name, seed=i)
    return t


def _added(model: SiteModel, since: float, tau: float = TAU):
    ch = extract_changes(model, since=since, params=ChangeParams(min_persist_s=tau))
    return [r for r in ch.regions if r.kind == "added"], ch.transient, [r for r in ch.regions if r.kind == "removed"]


def test_a_box_that_stays_longer_than_the_time_constant_is_added():
    model = SiteModel.create(AOI, PARAMS)
    t = _run(model, lambda t: [], 0.0, 3)
    between = t + 1.0
    _run(model, lambda t: [BOX], t, 15)  # 15 minutes
    added, transient, _ = _added(model, between)
    assert len(added) == 1
    # A few edge voxels that grazing rays turned free and a later hit turned back have stood less than the time
    # constant on end since (7 of the box's voxels when written): held back, inside the box, until they have.
    lo, hi = BOX
    assert all(np.all(np.asarray(r.bbox_min) >= lo - 0.25) and np.all(np.asarray(r.bbox_max) <= hi + 0.25) for r in transient)
    assert sum(r.voxels for r in transient) <= 0.1 * added[0].voxels


def test_a_truck_parked_less_than_the_time_constant_is_transient_not_added():
    model = SiteModel.create(AOI, PARAMS)
    t = _run(model, lambda t: [], 0.0, 3)
    between = t + 1.0
    t = _run(model, lambda t: [BOX], t, 6)  # parked for 5 minutes (hits span 300 s < 600 s), still there
    added, transient, removed = _added(model, between)
    assert not added and not removed
    assert len(transient) == 1 and transient[0].kind == "transient"
    # Without the time constant the same evidence is an added region: the rule is what holds it back.
    assert len(_added(model, between, tau=0.0)[0]) == 1


def test_a_truck_that_drove_away_is_not_added_nor_removed():
    model = SiteModel.create(AOI, PARAMS)
    t = _run(model, lambda t: [], 0.0, 3)
    between = t + 1.0
    t = _run(model, lambda t: [BOX], t, 15)  # 14 minutes parked ...
    t = _run(model, lambda t: [], t, 2)  # ... then gone: 4 frames saw through it, its log-odds still > 0
    assert (model.rows()["logodds"] > 0).sum() > 0
    added, _, removed = _added(model, between, tau=0.0)
    assert not added  # seen through since its last hit: gone, even with no time constant
    assert not removed  # it was never in the baseline


def test_a_worker_walking_through_is_never_a_change():
    model = SiteModel.create(AOI, PARAMS)
    t = _run(model, lambda t: [], 0.0, 3)
    between = t + 1.0
    t0 = t

    def walker(t):  # 0.5 x 0.4 x 1.75 m, 1.2 m/s along x: 72 m a minute, so frames see it at a new place
        x = -8.0 + ((t - t0) / STEP) * 1.5
        return [(np.array([x, -2.0, 0.0]), np.array([x + 0.5, -1.6, 1.75]))]

    _run(model, walker, t, 10)
    added, transient, removed = _added(model, between)
    assert not added and not removed and not transient


def test_a_truck_that_parks_on_one_spot_every_day_for_less_than_the_time_constant_is_never_added():
    # Day 1: parked 5 minutes, then gone (seen through); day 2, a day later: the same spot, 5 minutes again. Its
    # hits span a day, but it never stood the 10 minutes on end; a box that then stays 15 minutes is added.
    model = SiteModel.create(AOI, PARAMS)
    t = _run(model, lambda t: [], 0.0, 3)
    t = _run(model, lambda t: [BOX], t, 6)
    t = _run(model, lambda t: [], t, 8)
    between = t + 1.0
    t = _run(model, lambda t: [], 86_400.0, 2)
    t = _run(model, lambda t: [BOX], t, 6)
    added, transient, _ = _added(model, between)
    assert not added and any(r.kind == "transient" for r in transient)
    r = model.rows()
    assert np.nanmax(r["last_seen"][r["logodds"] > 0] - r["first_seen"][r["logodds"] > 0]) > 86_000.0
    _run(model, lambda t: [BOX], t, 10)
    assert len(_added(model, between)[0]) == 1


def test_a_spot_a_truck_parks_on_each_day_for_less_than_the_time_constant_is_not_removed_when_it_leaves():
    # Day 1: the truck parks 8 minutes and leaves (its spot seen through, free again); the baseline; day 2: the
    # same spot 8 minutes again, then empty. Its hits span both days (over tau), neither stay lasts tau.
    model = SiteModel.create(AOI, PARAMS)
    t = _run(model, lambda t: [BOX], 0.0, 8)
    t = _run(model, lambda t: [], t, 10)
    assert not (model.rows()["logodds"][model.rows()["hits"] > 3] > 0).all()  # the spot went free on day 1
    between = t + 1.0
    t = _run(model, lambda t: [], t + 86_400.0, 2)
    t = _run(model, lambda t: [BOX], t, 8)
    t = _run(model, lambda t: [], t, 10)
    _, _, removed = _added(model, between)
    assert not removed
    # ... while a box that stood over the time constant on end before it went is removed
    model = SiteModel.create(AOI, PARAMS)
    t = _run(model, lambda t: [BOX], 0.0, 15)
    between = t + 1.0
    t = _run(model, lambda t: [], t, 10)
    assert len(_added(model, between)[2]) == 1


def test_the_last_turn_to_occupied_survives_a_save_and_a_model_saved_before_it_loads_without_it():
    model = SiteModel.create(AOI, PARAMS)
    t = _run(model, lambda t: [BOX], 0.0, 4)
    _run(model, lambda t: [], t, 10)
    r = model.rows()
    went = (r["hits"] >= 3) & ~(r["logodds"] > 0)
    assert went.any() and np.isfinite(r["risen"][went]).all() and (r["risen"][went] <= r["changed"][went]).all()
    again = SiteModel.from_bytes(*model.to_bytes()).rows()
    np.testing.assert_array_equal(again["risen"], r["risen"])
    import io

    meta, data = model.to_bytes()
    with np.load(io.BytesIO(data)) as z:
        old = {k: z[k] for k in z.files if k != "risen"}
    buf = io.BytesIO()
    np.savez_compressed(buf, **old)
    assert np.isnan(SiteModel.from_bytes(meta, buf.getvalue()).rows()["risen"]).all()
