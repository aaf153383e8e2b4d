"""The daemon's shared state, each with one owner: the races that the split into parts fixed.

Each test fails on the code before the split: alarm events written in another order than decided; the
database closed under a running tick; counters updated without a lock; the site model's save holding
its lock across the SQLite write. (The counters' test checks their one-owner contract: see its docstring.)
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from edgeagent.config import AlarmsConfig, CameraConfig, load_config
from edgeagent.daemon import Agent, AgentMetrics, StoreGuard
from edgeagent.monitor import AlarmMonitor
from edgeagent.store.db import Store
from tests.agent.conftest import FrameSequence, render_config


class _SlowRaiseStore(Store):
    """A real store whose first ``raise_alarm`` waits until the test lets it go (a slow disk)."""

    entered: threading.Event
    release: threading.Event

    def raise_alarm(self, *args, **kwargs):
        if not self.entered.is_set():
            self.entered.set()
            assert self.release.wait(10.0)
        return super().raise_alarm(*args, **kwargs)


def test_a_clear_decided_after_a_raise_is_never_written_before_it(tmp_path):
    store = _SlowRaiseStore.open(tmp_path / "edgeagent.db")
    store.entered, store.release = threading.Event(), threading.Event()
    alarms = AlarmsConfig(raise_after=1, clear_after=1)
    monitor = AlarmMonitor(alarms, [CameraConfig(name="cam", url="rtsp://127.0.0.1:9/x")], now=time.time())
    guard = StoreGuard(store, monitor, AgentMetrics())
    try:
        raiser = threading.Thread(target=lambda: guard.observe(lambda m: m.observe_store(False, time.time(), "disk full")))
        raiser.start()
        assert store.entered.wait(10.0)  # the raise is decided and its write is under way
        clearer = threading.Thread(target=lambda: guard.observe(lambda m: m.observe_store(True, time.time())))
        clearer.start()
        time.sleep(0.5)  # time enough for the clear to overtake, were it able to
        store.release.set()
        raiser.join(10.0)
        clearer.join(10.0)
        assert monitor.active() == set()
        # The table agrees with the monitor: the clear came after the raise, not before it.
        assert [(a.camera, a.kind) for a in store.active_alarms()] == []
        assert [a.kind for a in store.alarms(10)] == ["store_failing"]
    finally:
        store.release.set()
        store.close()


def test_counters_have_one_owner_and_are_exact_under_concurrent_updates():
    """Counters change only through :meth:`AgentMetrics.count`, under its lock (before the split every
    thread did ``metrics.store_failures += 1`` on a plain dataclass field). CPython's GIL happens to make
    that ``+=`` atomic today, so the contract itself is what is tested: assignment is refused, and counts
    from many threads add up exactly."""
    import pytest

    metrics = AgentMetrics()
    with pytest.raises(AttributeError):
        metrics.store_failures += 1
    with pytest.raises(KeyError, match="unknown counter"):
        metrics.count("store_failure")

    def work() -> None:
        for _ in range(5_000):
            metrics.count("store_failures")
            metrics.add("stage", 1.0)

    threads = [threading.Thread(target=work) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert metrics.store_failures == metrics.counters()["store_failures"] == 8 * 5_000
    assert len(metrics.latencies_ms["stage"]) == 2000  # bounded, newest kept


class _BlockedReader(FrameSequence):
    """A camera whose newest frame arrives only when the test says so (a slow read mid-tick)."""

    entered = threading.Event()
    release = threading.Event()

    def latest(self):
        if self.index > 0 and not _BlockedReader.release.is_set():
            _BlockedReader.entered.set()
            assert _BlockedReader.release.wait(30.0)
        return super().latest()


def test_stop_never_closes_the_database_under_a_running_tick(reference_tiny, sim_tiny, tmp_path, caplog):
    import cv2

    caplog.set_level("INFO", logger="edgeagent")
    frame = cv2.cvtColor(cv2.imread(str(sorted((Path(sim_tiny) / "cameras" / "jib" / "frames").glob("*.png"))[0])),
                         cv2.COLOR_BGR2RGB)
    state = tmp_path / "state"
    state.mkdir()
    (tmp_path / "site.toml").write_text(render_config(state, reference_tiny, {"cam": "rtsp://127.0.0.1:9/unused"}))
    _BlockedReader.entered.clear()
    _BlockedReader.release.clear()
    agent = Agent(load_config(tmp_path / "site.toml"), reader_factory=lambda cam, cap: _BlockedReader(cam, cap, [frame]))
    agent.initialise()
    agent.start_readers()
    agent.reader("cam").latest()  # the next latest() blocks
    tick = threading.Thread(target=agent.pipeline.run_tick, args=("cam",))
    tick.start()
    try:
        assert _BlockedReader.entered.wait(10.0)
        agent.stop(timeout=2.0)
        assert agent.pipeline.busy() == ["cam"]
        # The tick still runs: the database it may write to is open (before the split stop() closed it here).
        agent.store.set_camera_state("cam", "live", frames=1, rejected_frames=0)
        assert "still running" in caplog.text
    finally:
        _BlockedReader.release.set()
        tick.join(60.0)
    assert not tick.is_alive()
    counters = agent.camera_counters()["cam"]
    assert counters["lost"] == 0 and counters["dropped"] == 1 and counters["crashes"] == 0
    assert "LOST" not in caplog.text and "dropped at stop" in caplog.text
    agent.store.close()


def test_site_model_save_does_not_hold_the_fuse_lock_and_counts_a_failed_write(tmp_path):
    from edgeagent.registration.result import RegistrationResult
    from edgeagent.sitemodel.live import LiveSiteModel
    from edgeagent.sitemodel.model import SiteModelParams

    store = Store.open(tmp_path / "edgeagent.db")
    metrics = AgentMetrics()
    monitor = AlarmMonitor(AlarmsConfig(raise_after=1, clear_after=1), [], now=time.time())
    guard = StoreGuard(store, monitor, metrics)
    live = LiveSiteModel.open(store, (-10.0, -10.0, 10.0, 10.0), SiteModelParams(voxel_m=0.5, z_max=6.0), 0.0)
    rng = np.random.default_rng(0)

    def result() -> RegistrationResult:
        xyz = np.c_[rng.uniform(-2, 2, (200, 2)), rng.uniform(0, 2, 200)].astype(np.float32)
        return RegistrationResult(status="ok", method="pnp", camera_centre=np.array([0.0, -8.0, 5.0]),
                                  world_from_camera=np.eye(4), cloud_xyz=xyz, cloud_rgb=np.zeros((200, 3), np.uint8))

    try:
        assert live.observe("a", result(), 1.0) is not None
        in_write, go = threading.Event(), threading.Event()

        def slow_write(fn):
            in_write.set()
            assert go.wait(10.0)
            return guard.write(fn, data=False)

        saver = threading.Thread(target=live.save, args=(slow_write,))
        saver.start()
        assert in_write.wait(10.0)
        fused = []
        fuser = threading.Thread(target=lambda: fused.append(live.observe("a", result(), 2.0)))
        fuser.start()
        fuser.join(5.0)
        assert not fuser.is_alive() and fused[0] is not None  # fusing went on during the write
        go.set()
        saver.join(10.0)
        assert store.query("SELECT COUNT(*) AS n FROM sitemodel")[0]["n"] == 1

        # A full disk: the save fails through the guard (counted, store_failing raised), the model stays unsaved.
        pages = store.query("PRAGMA page_count")[0]["page_count"]
        store.set_max_page_count(pages)
        for i in range(20):
            live.observe("a", result(), 3.0 + i)
        assert live.save(lambda fn: guard.write(fn, data=False)) is False
        assert metrics.store_failures >= 1 and (None, "store_failing") in monitor.active()
        assert live.save_due()
    finally:
        store.set_max_page_count(1073741823)
        store.close()


def test_retrieval_view_change_below_reaches_the_view_cache(reference_tiny, tmp_path):
    state = tmp_path / "state"
    state.mkdir()
    toml = render_config(state, reference_tiny, {}).replace("rerank = false", "rerank = false\nview_change_below = 0.42")
    (tmp_path / "site.toml").write_text(toml)
    agent = Agent(load_config(tmp_path / "site.toml"))
    try:
        agent.initialise()
        assert agent.views.cache.view_below == 0.42
    finally:
        agent.stop()
