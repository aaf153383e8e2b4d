"""The scheduler's figures in camera_state: written by the agent's heartbeat, read into the snapshot."""

from __future__ import annotations

from edgeagent.config import CameraConfig
from edgeagent.store.db import Store
from edgeagent.store.reader import StoreReader


def test_achieved_interval_and_skipped_ticks_reach_the_snapshot(tmp_path):
    db = tmp_path / "e.db"
    with Store.open(db) as store:
        store.upsert_camera(CameraConfig(name="cam1", url="rtsp://u:secret@127.0.0.1/x", interval_s=8.0))
        store.upsert_camera(CameraConfig(name="cam2", url="rtsp://127.0.0.1/y"))
        store.set_camera_state("cam1", "live", frames=10)
        store.save_schedule("cam1", "live", interval_s=8.0, achieved_interval_s=9.5, ticks=40,
                            skipped={"stale": 3, "busy": 2, "late": 0})
        store.set_camera_state("cam2", "live", frames=3)  # no schedule written yet
    with StoreReader(db) as reader:
        snap = reader.snapshot(recent=0)
    cam1, cam2 = snap.camera("cam1"), snap.camera("cam2")
    assert (cam1.interval_s, cam1.achieved_interval_s, cam1.ticks, cam1.ticks_skipped) == (8.0, 9.5, 40, 5)
    assert cam1.skip_reasons == {"busy": 2, "late": 0, "stale": 3}
    assert cam1.frames == 10  # the capture stats are kept beside them
    assert cam2.interval_s is None and cam2.achieved_interval_s is None and cam2.ticks_skipped == 0
    doc = snap.as_dict()["cameras"][0]
    assert doc["achieved_interval_s"] == 9.5 and doc["skip_reasons"]["stale"] == 3  # status --json, /api/stats
