"""The site model through a real SQLite file: a restart keeps the model; a model rebuilt from stored clouds."""

from __future__ import annotations

import numpy as np

from edgeagent.config import CameraConfig
from edgeagent.registration.result import RegistrationResult
from edgeagent.sitemodel import SiteModel, SiteModelParams, extract_changes
from edgeagent.sitemodel.persist import build_from_store, load_model, load_or_build, save_model
from edgeagent.store import Store
from edgeagent.store.reader import StoreReader
from tests.sitemodel.scene import AOI, BOX, CAM_A, CAM_B, CAM_OUT, EDGE_BOX, see, see_cropped

PARAMS = SiteModelParams(voxel_m=0.25, z_max=6.0)


def _result(cam, cloud: np.ndarray) -> RegistrationResult:
    m = np.eye(4)
    m[:3, 3] = cam[0]  # only the centre matters to the site model
    return RegistrationResult(status="ok", method="pnp", world_from_camera=m, n_inliers=50, inlier_ratio=0.5,
                              cloud_xyz=cloud.astype(np.float32), cloud_rgb=np.zeros((len(cloud), 3), np.uint8))


def _filled_store(path) -> float:
    """Three frames per camera of the ground, then three with the box, frames 20 minutes apart (the box stays
    longer than sitemodel.min_persist_s, an hour); returns a time between the two."""
    with Store.open(path) as s:
        for name in ("a", "b"):
            s.upsert_camera(CameraConfig(name=name, url="rtsp://127.0.0.1/x"))
        t = 1000.0
        for boxes in ([], [BOX]):
            for _ in range(3):
                for cam, name in ((CAM_A, "a"), (CAM_B, "b")):
                    t += 1200.0
                    s.add_registration(name, _result(cam, see(cam, boxes, noise_m=0.02, seed=int(t))), time=t)
            if not boxes:
                between = t + 0.5
    return between


def test_restart_keeps_the_model(tmp_path):
    path = tmp_path / "site.db"
    model = SiteModel.create(AOI, PARAMS)
    t = 0.0
    for boxes in ([], [BOX]):
        for _ in range(3):
            for cam, name in ((CAM_A, "a"), (CAM_B, "b")):
                t += 1.0
                model.fuse(see(cam, boxes, noise_m=0.02, seed=int(t)), cam[0], t, name)
    with Store.open(path) as s:
        assert load_model(s) is None
        assert save_model(s, model) > 0
    # A new process: a fresh reader of the file.
    with StoreReader(path) as r:
        back = load_model(r)
    assert back is not None and back.grid == model.grid and back.cameras == ["a", "b"] and back.n_clouds == 12
    assert back.centres == {"a": CAM_A[0].tolist(), "b": CAM_B[0].tolist()}  # the ranges of the removal band
    for k, v in model.rows().items():
        np.testing.assert_array_equal(back.rows()[k], v, err_msg=k)
    before = extract_changes(model, since=3.5).to_json()
    assert before["regions"] and extract_changes(back, since=3.5).to_json() == before
    # It goes on fusing after the restart, like the model it was.
    back.fuse(see(CAM_A, [BOX]), CAM_A[0], 10.0, "a")
    model.fuse(see(CAM_A, [BOX]), CAM_A[0], 10.0, "a")
    np.testing.assert_array_equal(back.rows()["logodds"], model.rows()["logodds"])


def test_a_model_rebuilt_from_the_stored_clouds_finds_the_box(tmp_path):
    path = tmp_path / "site.db"
    between = _filled_store(path)
    with StoreReader(path) as r:
        model = build_from_store(r, AOI, PARAMS)
        again, how = load_or_build(r, AOI, PARAMS)
    assert model.n_clouds == 12 and how == "rebuilt" and again.n_clouds == 12
    added = [g for g in extract_changes(model, since=between).regions if g.kind == "added"]
    assert len(added) == 1 and set(added[0].cameras) == {"a", "b"}


def test_a_stored_model_of_another_grid_is_rebuilt(tmp_path):
    path = tmp_path / "site.db"
    _filled_store(path)
    with Store.open(path) as s:
        save_model(s, SiteModel.create(AOI, SiteModelParams(voxel_m=0.5, z_max=6.0)))
        kept, how = load_or_build(s, AOI, SiteModelParams(voxel_m=0.5, z_max=6.0))
        assert how == "stored" and kept.n_clouds == 0
        rebuilt, how = load_or_build(s, AOI, PARAMS)
        assert how == "rebuilt" and rebuilt.n_clouds == 12


def test_the_points_weights_are_stored_with_their_cloud_and_fused_again_on_rebuild(tmp_path):
    """A dense cloud's edge-band points weigh less (registration.densify_edge_weight): the weights go into the
    store with the cloud (a byte a point), and the model rebuilt from the store is the one fused live."""
    from dataclasses import replace

    path = tmp_path / "site.db"
    live = SiteModel.create(AOI, PARAMS)
    t = 1000.0
    with Store.open(path) as s:
        for name in ("a", "b"):
            s.upsert_camera(CameraConfig(name=name, url="rtsp://127.0.0.1/x"))
        for boxes in ([], [BOX]):
            for _ in range(3):
                for cam, name in ((CAM_A, "a"), (CAM_B, "b")):
                    t += 1200.0
                    cloud = see(cam, boxes, noise_m=0.02, seed=int(t))
                    # The box's points a fifth of one (51 / 255: what a byte stores exactly), the ground's 1.
                    w = np.where(cloud[:, 2] > 0.1, np.float32(51) / np.float32(255), np.float32(1)).astype(np.float32)
                    rid = s.add_registration(name, replace(_result(cam, cloud), cloud_weight=w), time=t)
                    live.fuse(cloud.astype(np.float32), cam[0], t, name, w, seed=rid)
    with StoreReader(path) as r:
        clouds = r.clouds()
        rebuilt = build_from_store(r, AOI, PARAMS)
    # The ground-only clouds weigh 1 throughout: stored as before, without weights.
    assert [c.weight is None for c in clouds] == [True] * 6 + [False] * 6
    assert np.all(np.isin(clouds[-1].weight, [np.float32(51) / np.float32(255), 1.0]))
    for k in ("keys", "logodds", "hits", "free"):
        np.testing.assert_array_equal(rebuilt.rows()[k], live.rows()[k], err_msg=k)


def test_the_sight_points_are_stored_with_their_cloud_and_the_rebuilt_model_is_the_live_one(tmp_path):
    """A frame's points beyond the AOI go into the store beside its cloud; rebuilt from the store, the model
    carves the box by the AOI's edge as the live one did."""
    from dataclasses import replace

    path = tmp_path / "site.db"
    live = SiteModel.create(AOI, PARAMS)
    t = 1000.0
    with Store.open(path) as s:
        s.upsert_camera(CameraConfig(name="out", url="rtsp://127.0.0.1/x"))
        for boxes in ([EDGE_BOX], []):
            for _ in range(4):
                t += 1200.0
                xyz, sight = see_cropped(CAM_OUT, boxes, noise_m=0.02, seed=int(t))
                res = replace(_result(CAM_OUT, xyz), sight_xyz=sight)
                rid = s.add_registration("out", res, time=t)
                live.fuse(res.cloud_xyz, CAM_OUT[0], t, "out", seed=rid, sight=res.sight_xyz)
    with StoreReader(path) as r:
        clouds = r.clouds()
        rebuilt = build_from_store(r, AOI, PARAMS)
    assert all(c.sight is not None and len(c.sight) > 100 for c in clouds)
    for k in ("keys", "logodds", "hits", "free"):
        np.testing.assert_array_equal(rebuilt.rows()[k], live.rows()[k], err_msg=k)
    # Without them (a store of an older edgeagent), the rebuilt model sees through less of the box.
    blind = SiteModel.create(AOI, PARAMS)
    for c in clouds:
        blind.fuse(c.xyz, CAM_OUT[0], c.time, "out", seed=c.registration_id)
    assert int((blind.rows()["free"] > 0).sum()) < int((rebuilt.rows()["free"] > 0).sum())
