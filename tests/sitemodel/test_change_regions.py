"""The daemon's change regions on a real SQLite file: stored with a stable id across refreshes (the dashboard's
Changes pane reads them), and one ``site_changed`` webhook per region larger than the threshold, delivered to
a real HTTP receiver on 127.0.0.1."""

from __future__ import annotations

import json

import numpy as np
import pytest

from edgeagent.config import CameraConfig, NotifyConfig, parse_config
from edgeagent.errors import ConfigError
from edgeagent.notify import OutboxSender, sink_name
from edgeagent.sitemodel.live import LiveSiteModel, params_from_config
from edgeagent.store import Store
from edgeagent.store.reader import StoreReader
from edgeagent.store.sitemodel import SITE_CHANGED, load_change_regions, save_change_regions
from tests.agent.conftest import wait_for
from tests.notify.conftest import receiver  # noqa: F401 - the real HTTP receiver fixture
from tests.sitemodel.scene import AOI, BOX, CAM_A, CAM_B, see
from tests.sitemodel.test_persist import _result

CFG = parse_config("[site]\naoi = [-10.0, -10.0, 10.0, 10.0]\n[sitemodel]\nenabled = true\nz_max = 6.0\nsave_every_s = 3600\n")
SURVEY = np.concatenate([see(CAM_A, []), see(CAM_B, [])])  # the survey saw the bare ground


def _live(store: Store, notify_min_m3: float, now: list[float]) -> LiveSiteModel:
    for name in ("a", "b"):
        store.upsert_camera(CameraConfig(name=name, url="rtsp://127.0.0.1/x"))
    live = LiveSiteModel.open(store, AOI, params_from_config(CFG.sitemodel), 3600, SURVEY, notify_min_m3=notify_min_m3)
    live._wall = lambda: now[0]
    return live


def _build_box(live: LiveSiteModel, frames: int = 4, t0: float = 100.0) -> None:
    for i in range(frames):
        for cam, name in ((CAM_A, "a"), (CAM_B, "b")):
            live.observe(name, _result(cam, see(cam, [BOX], noise_m=0.02, seed=i)), t0 + 2 * i + (name == "b"))


def _region(kind="added", lo=(0.0, 0.0, 0.0), hi=(1.0, 1.0, 1.0), volume=1.0):
    return {"kind": kind, "voxels": 10, "volume_m3": volume, "bbox_min": list(lo), "bbox_max": list(hi),
            "cameras": ["a"], "first_seen": 1.0, "last_seen": 2.0}


def test_a_region_keeps_its_row_while_it_overlaps_and_the_query_is_newest_first(tmp_path):
    with Store.open(tmp_path / "s.db") as s:
        save_change_regions(s, [_region()], now=10.0)
        first = load_change_regions(s)
        assert [r.kind for r in first] == ["added"] and first[0].detected == 10.0 and first[0].cameras == ("a",)
        # Found again, grown: the same row (id, detected); a far one is new; a removed one of the same box is another.
        save_change_regions(s, [_region(hi=(1.5, 1.0, 1.0), volume=1.5), _region(lo=(5, 5, 0), hi=(6, 6, 1)),
                                _region(kind="removed")], now=20.0)
        rows = load_change_regions(s)
        assert rows[-1].id == first[0].id and rows[-1].detected == 10.0 and rows[-1].volume_m3 == 1.5
        assert [r.detected for r in rows] == [20.0, 20.0, 10.0]  # newest first
        assert len(load_change_regions(s, limit=1)) == 1
        # Not found any more: inactive (hidden), and back with its old id when it returns.
        save_change_regions(s, [], now=30.0)
        assert load_change_regions(s) == []
        save_change_regions(s, [_region()], now=40.0)
        assert [r.id for r in load_change_regions(s)] == [first[0].id]
        plan = s.query("EXPLAIN QUERY PLAN SELECT * FROM site_changes WHERE active = 1 ORDER BY detected DESC, "
                       "id DESC LIMIT 50")
        assert any("site_changes_active_detected" in str(r) for r in plan), plan
    with StoreReader(tmp_path / "s.db") as reader:  # the dashboard's read-only reader
        assert [r.id for r in load_change_regions(reader)] == [first[0].id]


def test_site_changed_once_per_region_to_a_real_webhook(receiver, tmp_path):  # noqa: F811
    receiver.fail_first = 0
    now = [1000.0]
    with Store.open(tmp_path / "s.db") as s:
        cfg = NotifyConfig(kind="webhook", url=receiver.url, min_severity="info", backoff_initial_s=0.1, backoff_max_s=0.3, timeout_s=2.0)
        sender = OutboxSender.from_config(s, [cfg], "site", poll_s=0.1)
        sender.start()
        try:
            live = _live(s, 1.0, now)
            _build_box(live)
            assert live.refresh_changes()  # the box (about 4.5 m3) is new: notified
            for _ in range(3):  # found again at every save: not notified again
                now[0] += 300.0
                _build_box(live, 1, t0=now[0])
                assert live.refresh_changes() == []
            assert wait_for(lambda: len(receiver.requests) >= 1, 10)
            assert not wait_for(lambda: len(receiver.requests) > 1, 1.0, 0.1)
        finally:
            sender.stop()
        rows = load_change_regions(s)
        assert [r.kind for r in rows] == ["added"] and rows[0].notified == 1000.0
        assert not s.active_alarms()  # a notice, not a standing alarm
    body = json.loads(receiver.requests[0][1])
    assert body["kind"] == SITE_CHANGED and body["state"] == "raised" and body["severity"] == "info"
    m = body["metrics"]
    assert m["change"] == "added" and m["region_id"] == rows[0].id and set(m["cameras"]) == {"a", "b"}
    lo, hi = BOX
    # Within one voxel; its lowest layers are the survey's ground grown by one voxel (the survey baseline).
    assert np.all(np.abs(np.array(m["bbox_min"][:2]) - lo[:2]) <= 0.25 + 1e-6) and m["bbox_min"][2] <= 0.375 + 1e-6, m
    assert np.all(np.abs(np.array(m["bbox_max"]) - hi) <= 0.25 + 1e-6), m
    assert m["volume_m3"] >= 1.0 and "added region" in body["message"]


def test_a_region_below_the_threshold_is_listed_not_notified(receiver, tmp_path):  # noqa: F811
    receiver.fail_first = 0
    with Store.open(tmp_path / "s.db") as s:
        s.set_sinks([sink_name("webhook", receiver.url)])
        live = _live(s, 100.0, [1000.0])
        _build_box(live)
        live.close()  # the final save refreshes the regions too
        assert [r.kind for r in load_change_regions(s)] == ["added"]
        assert s.query("SELECT count(*) AS n FROM outbox")[0]["n"] == 0


def test_notify_min_m3_is_validated_with_its_key():
    with pytest.raises(ConfigError, match=r"sitemodel\.notify_min_m3: expected a number"):
        parse_config("[site]\naoi = [-10.0, -10.0, 10.0, 10.0]\n[sitemodel]\nenabled = true\nnotify_min_m3 = -1.0\n")
    site = "[site]\naoi = [-10.0, -10.0, 10.0, 10.0]\n[sitemodel]\nenabled = true\nnotify_min_m3 = 5.0\n"
    with pytest.raises(ConfigError, match=r"sitemodel\.notify_min_m3: 5 m3 needs .*\[\[notify\]\] sink with min_severity"):
        parse_config(site)
    hook = '[[notify]]\nkind = "webhook"\nurl = "http://127.0.0.1:9/hook"\n'
    with pytest.raises(ConfigError, match=r"sitemodel\.notify_min_m3"):  # the default min_severity (warning) drops it
        parse_config(site + hook)
    assert parse_config(site + hook + 'min_severity = "info"\n').sitemodel.notify_min_m3 == 5.0
