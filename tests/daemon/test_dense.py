"""The dense queue: the sparse registration is stored at once, the dense cloud replaces it later, on a
lower-priority thread, one pending frame per camera, skips counted by reason (a real SQLite store; the
densify step is a stand-in whose timing the test controls, since the queue's policy is under test)."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest

from edgeagent.config import AlarmsConfig
from edgeagent.daemon import AgentMetrics, StoreGuard
from edgeagent.daemon.dense import NICE, DenseJob, DenseQueue
from edgeagent.monitor import AlarmMonitor
from edgeagent.registration.result import RegistrationResult
from edgeagent.store.db import Store


def _sparse(centre=(0.0, -8.0, 5.0)) -> RegistrationResult:
    xyz = np.zeros((5, 3), np.float32)
    return RegistrationResult(status="ok", method="pnp", camera_centre=np.array(centre), world_from_camera=np.eye(4),
                              cloud_xyz=xyz, cloud_rgb=np.zeros((5, 3), np.uint8))


def _thumb(seed: int) -> np.ndarray:
    t = np.random.default_rng(seed).normal(size=64 * 36).astype(np.float32)
    t -= t.mean()
    return t / np.linalg.norm(t)


class Dense:
    """A densify step that gives 1000 points, and can be held to show what the queue does meanwhile."""

    def __init__(self):
        self.hold = threading.Event()
        self.hold.set()
        self.entered = threading.Event()
        self.calls: list[str] = []

    def __call__(self, camera, frame_rgb, result, captured_at):
        import dataclasses

        self.calls.append(camera)
        self.entered.set()
        assert self.hold.wait(20.0)
        xyz = np.random.default_rng(len(self.calls)).uniform(0, 5, (1000, 3)).astype(np.float32)
        return dataclasses.replace(result, cloud_xyz=xyz, cloud_rgb=np.zeros((1000, 3), np.uint8),
                                   extras={**result.extras, "densify": {"points": 1000, "sources": ["s"], "time_s": 0.1, "reason": ""}})


@pytest.fixture
def store(tmp_path):
    from edgeagent.config import CameraConfig

    s = Store.open(tmp_path / "edgeagent.db")
    for name in ("a", "b"):
        s.upsert_camera(CameraConfig(name=name, url="rtsp://127.0.0.1:9/x"))
    yield s
    s.close()


def _queue(store, dense, cameras, **kw):
    metrics = AgentMetrics()
    guard = StoreGuard(store, AlarmMonitor(AlarmsConfig(), [], now=time.time()), metrics)
    return DenseQueue(dense, guard, metrics, cameras=cameras, **kw)


def _job(store, camera, t, seed, centre=(0.0, -8.0, 5.0)) -> DenseJob:
    res = _sparse(centre)
    rid = store.add_registration(camera, res, time=t)
    return DenseJob(camera, rid, np.zeros((4, 4, 3), np.uint8), res, t, _thumb(seed))


def test_the_dense_cloud_replaces_the_stored_sparse_one_off_the_ticks_thread(store):
    dense = Dense()
    q = _queue(store, dense, ["a"])
    q.start()
    try:
        dense.hold.clear()
        job = _job(store, "a", 100.0, 0)
        assert len(store.cloud(job.registration_id).xyz) == 5  # stored sparse at once
        t0 = time.monotonic()
        assert q.submit(job) is None
        assert dense.entered.wait(10.0)
        # The tick's side never waits for stereo: more frames come in while one is densified.
        later = _job(store, "a", 108.0, 1)
        assert q.submit(later) is None
        newest = _job(store, "a", 116.0, 2)
        assert q.submit(newest) is None
        assert time.monotonic() - t0 < 5.0
        dense.hold.set()
        deadline = time.monotonic() + 20
        while q.counters()["a"]["done"] < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        c = q.counters()["a"]
        assert c["done"] == 2 and c["skipped"]["superseded"] == 1 and c["pending"] == 0, c
        assert len(store.cloud(job.registration_id).xyz) == 1000
        assert len(store.cloud(later.registration_id).xyz) == 5  # superseded: it keeps its sparse cloud
        assert len(store.cloud(newest.registration_id).xyz) == 1000
        assert store.registration(newest.registration_id).extras["densify"]["points"] == 1000
        assert q.figures()["frames"] == 2 and q.figures()["latency_ms"]["p50"] > 0
    finally:
        dense.hold.set()
        q.stop(5.0)


def test_the_dense_thread_runs_at_a_lower_priority(store):
    dense = Dense()
    q = _queue(store, dense, ["a"])
    base = os.getpriority(os.PRIO_PROCESS, 0)
    q.start()
    try:
        deadline = time.monotonic() + 5
        while q._thread.native_id is None and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.2)
        assert os.getpriority(os.PRIO_PROCESS, q._thread.native_id) == min(19, base + NICE)
        assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == base  # the caller's stays
    finally:
        q.stop(5.0)


def test_skips_by_reason_interval_unchanged_and_stopped(store):
    dense = Dense()
    q = _queue(store, dense, ["a", "b"], min_interval_s=30.0, refresh_s=60.0)  # not started: densifies in place
    assert q.submit(_job(store, "a", 100.0, 0)) is None and q.counters()["a"]["done"] == 1
    assert q.submit(_job(store, "a", 110.0, 1)) == "interval"  # 10 s after the last dense cloud
    assert q.submit(_job(store, "a", 140.0, 0)) == "unchanged"  # same thumbnail, same place, 40 s on
    assert q.submit(_job(store, "a", 170.0, 0, centre=(3.0, -8.0, 5.0))) is None  # same picture, camera moved
    assert q.submit(_job(store, "a", 200.0, 0, centre=(3.0, -8.0, 5.0))) == "unchanged"
    assert q.submit(_job(store, "a", 231.0, 0, centre=(3.0, -8.0, 5.0))) is None  # unchanged, but 61 s old: refreshed
    assert q.submit(_job(store, "b", 100.0, 5)) is None  # another camera has its own interval
    q.stop()
    assert q.submit(_job(store, "b", 200.0, 6)) == "stopped"
    c = q.counters()
    assert c["a"]["skipped"]["interval"] == 1 and c["a"]["skipped"]["unchanged"] == 2
    assert c["a"]["done"] == 3 and c["b"]["done"] == 1 and c["b"]["skipped"]["stopped"] == 1


def test_the_camera_that_waited_longest_goes_first(store):
    dense = Dense()
    q = _queue(store, dense, ["a", "b"])
    q.start()
    try:
        dense.hold.clear()
        q.submit(_job(store, "a", 100.0, 0))
        assert dense.entered.wait(10.0)  # a is being densified
        q.submit(_job(store, "a", 101.0, 1))  # a again, queued first
        q.submit(_job(store, "b", 102.0, 2))  # b never had a dense cloud: it goes before a's second
        dense.hold.set()
        deadline = time.monotonic() + 20
        while len(dense.calls) < 3 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert dense.calls == ["a", "b", "a"]
    finally:
        dense.hold.set()
        q.stop(5.0)


def test_a_kernel_that_cannot_run_is_said_once_and_every_frame_keeps_its_sparse_cloud(store, caplog):
    dense = Dense()

    def prepare():  # what llvmlite raises under MemoryDenyWriteExecute (tests/test_service.py runs the real one)
        raise PermissionError(13, "cannot allocate executable memory")

    q = _queue(store, dense, ["a"], prepare=prepare)
    with caplog.at_level("ERROR", logger="edgeagent.daemon"):
        q.start()
        q._thread.join(10.0)
    try:
        assert not q._thread.is_alive()  # the worker ends: nothing to densify with
        assert "cannot allocate executable memory" in q.unavailable
        errors = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
        assert len(errors) == 1 and "dense clouds are off" in errors[0] and "MemoryDenyWriteExecute" in errors[0]
        job = _job(store, "a", 100.0, 0)
        assert q.submit(job) == "unavailable"
        assert q.counters()["a"]["skipped"]["unavailable"] == 1 and dense.calls == []
        assert len(store.cloud(job.registration_id).xyz) == 5  # the sparse cloud stays
    finally:
        q.stop(1.0)
