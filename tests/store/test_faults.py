"""Fault tests on real SQLite files: kill -9 of a writer, a full database, readers during writes.

Each test asserts what a user would see: a sound file, no half-written registration, a StoreError that
says what to do, and writes that work again once the cause is gone.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import random
import signal
import sqlite3
import time

import numpy as np
import pytest

from edgeagent.config import AlarmsConfig, CameraConfig
from edgeagent.errors import StoreError
from edgeagent.monitor import AlarmMonitor, reconcile
from edgeagent.registration.result import RegistrationResult
from edgeagent.store import Store
from edgeagent.store.schema import SCHEMA_VERSION

CAM = CameraConfig(name="cam", url="rtsp://user:hunter2@192.0.2.1/s")
# Forked children start in milliseconds (no interpreter start, no imports), which keeps 50 kills fast.
_FORK = mp.get_context("fork")


def _result(i: int, n_points: int) -> RegistrationResult:
    """Every 4th result rejected, every 7th ok but empty; ``extras['points']`` records the cloud size."""
    status = "rejected" if i % 4 == 3 else "ok"
    n = 0 if (status != "ok" or i % 7 == 6) else n_points
    rng = np.random.default_rng(i)
    return RegistrationResult(
        status=status,
        method="pnp",
        reason="" if status == "ok" else "too few inliers",
        world_from_camera=np.eye(4) if status == "ok" else None,
        inlier_ratio=0.5,
        cloud_xyz=rng.normal(size=(n, 3)).astype(np.float32),
        cloud_rgb=np.full((n, 3), 128, np.uint8),
        extras={"points": n},
    )


def _writer(path: str, started, n_points: int) -> None:
    """Child process: write registrations as fast as possible until killed."""
    store = Store.open(path, integrity_check=False)
    store.upsert_camera(CAM)
    i = 0
    while True:
        store.add_registration("cam", _result(i, n_points))
        if i == 0:
            started.set()
        i += 1


def _check_consistent(store: Store) -> dict[str, int]:
    assert store.integrity_check() == ["ok"]
    orphan_clouds = store.query(
        "SELECT count(*) AS n FROM clouds c LEFT JOIN registrations r ON r.id = c.registration_id WHERE r.id IS NULL"
    )[0]["n"]
    missing_clouds = store.query(
        "SELECT count(*) AS n FROM registrations r WHERE r.status = 'ok' AND json_extract(r.extras, '$.points') > 0 "
        "AND NOT EXISTS (SELECT 1 FROM clouds c WHERE c.registration_id = r.id)"
    )[0]["n"]
    wrong_clouds = store.query(
        "SELECT count(*) AS n FROM clouds c JOIN registrations r ON r.id = c.registration_id "
        "WHERE r.status != 'ok' OR c.point_count != json_extract(r.extras, '$.points') OR length(c.data) != 15 * c.point_count"
    )[0]["n"]
    assert (orphan_clouds, missing_clouds, wrong_clouds) == (0, 0, 0)
    return store.counts()


def test_kill_9_during_writes_50_times(tmp_path):
    path = tmp_path / "kill.db"
    rnd = random.Random(1)
    rows_before = 0
    for _ in range(50):
        started = _FORK.Event()
        child = _FORK.Process(target=_writer, args=(str(path), started, 3000))
        child.start()
        assert started.wait(30), "the writer child never committed its first registration"
        time.sleep(rnd.uniform(0.001, 0.02))
        os.kill(child.pid, signal.SIGKILL)
        child.join()
        assert child.exitcode == -signal.SIGKILL
        with Store.open(path) as store:  # the writer's open runs integrity_check too
            counts = _check_consistent(store)
        assert counts["registrations"] > rows_before  # each child wrote something before dying
        rows_before = counts["registrations"]
    assert counts["clouds"] > 0


def test_full_database_is_a_store_error_then_recovers(tmp_path):
    store = Store.open(tmp_path / "full.db")
    store.upsert_camera(CAM)
    store.add_registration("cam", _result(0, 100))
    pages = store.query("PRAGMA page_count")[0]["page_count"]
    store.set_max_page_count(pages + 2)  # a tiny "disk"
    big = _result(0, 20_000)  # ~300 kB cloud: needs ~70 more pages
    with pytest.raises(StoreError) as exc:
        store.add_registration("cam", big)
    text = str(exc.value)
    assert str(store.path) in text and "full" in text and "keep_clouds" in text
    assert _check_consistent(store)["registrations"] == 1  # the failed row is not there
    # The monitor turns repeated failures into one store_failing alarm, written once space returns.
    monitor = AlarmMonitor(AlarmsConfig(raise_after=2, clear_after=2), [CAM])
    for t in (1.0, 2.0):
        try:
            store.add_registration("cam", big, time=t)
        except StoreError as err:
            monitor.observe_store(False, t, str(err))
    assert (None, "store_failing") in monitor.active()
    store.set_max_page_count(1073741823)  # space is back
    rid = store.add_registration("cam", big, time=3.0)
    assert store.cloud(rid).point_count == 20_000
    monitor.observe_store(True, 3.0)
    assert reconcile(store, monitor, now=3.0) == (1, 0)
    alarm = store.active_alarms()[0]
    assert alarm.kind == "store_failing" and alarm.camera is None and "full" in alarm.message
    assert "hunter2" not in alarm.message
    _check_consistent(store)
    store.close()


def test_a_second_writer_gets_an_actionable_locked_error(tmp_path):
    path = tmp_path / "locked.db"
    first = Store.open(path)
    first.upsert_camera(CAM)
    first.close()
    other = sqlite3.connect(path, isolation_level=None)  # another process in the middle of a long write
    other.execute("BEGIN IMMEDIATE")
    store = Store.open(path, integrity_check=False, busy_timeout_ms=50)
    with pytest.raises(StoreError, match=r"locked by another writer for more than 0.05 s.*second edgeagent daemon"):
        store.add_registration("cam", _result(0, 10))
    other.execute("ROLLBACK")
    other.close()
    store.add_registration("cam", _result(0, 10))  # fine once the lock is free
    assert _check_consistent(store)["registrations"] == 1
    store.close()


def _steady_writer(path: str, started) -> None:
    store = Store.open(path, integrity_check=False)
    i = 0
    while True:
        store.add_registration("cam", _result(i, 500))
        store.set_camera_state("cam", "live", frames=i + 1)
        if i == 0:
            started.set()
        i += 1


def test_wal_readers_see_consistent_snapshots_while_a_writer_writes(tmp_path):
    path = tmp_path / "wal.db"
    with Store.open(path) as store:
        store.upsert_camera(CAM)
    started = _FORK.Event()
    child = _FORK.Process(target=_steady_writer, args=(str(path), started))
    child.start()
    try:
        assert started.wait(30)
        reader = Store.open(path, readonly=True)
        seen = set()
        deadline = time.monotonic() + 1.5
        while time.monotonic() < deadline:
            with reader.snapshot():
                regs = reader.query(
                    "SELECT count(*) AS n FROM registrations WHERE status = 'ok' AND json_extract(extras, '$.points') > 0"
                )[0]["n"]
                time.sleep(0.002)  # the writer commits meanwhile; the snapshot must not move
                clouds = reader.query("SELECT count(*) AS n FROM clouds")[0]["n"]
                again = reader.query("SELECT count(*) AS n FROM registrations")[0]["n"]
                first = reader.query("SELECT count(*) AS n FROM registrations")[0]["n"]
            assert regs == clouds and again == first
            seen.add(first)
        reader.close()
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.join()
    assert len(seen) > 3  # the reader saw the writer progress between snapshots


_OPEN_UNDER_FSIZE_LIMIT = """
import resource, signal, sys
from edgeagent.errors import StoreError
from edgeagent.store import Store
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit then fails with EFBIG, as on a full disk
limit = int(sys.argv[2])
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
try:
    Store.open(sys.argv[1]).close()
except StoreError as exc:
    print(exc)
    sys.exit(3)
print("opened")
"""


@pytest.mark.parametrize("limit", [0, 8192, 40_000])
def test_a_failed_first_open_leaves_no_database_behind(tmp_path, limit):
    """A first start on a full disk (a real file-size limit, RLIMIT_FSIZE, in a child process): the open
    fails naming the file, and nothing is left that the next start would take for a database."""
    import subprocess
    import sys

    path = tmp_path / "state" / "edgeagent.db"
    path.parent.mkdir()
    proc = subprocess.run([sys.executable, "-c", _OPEN_UNDER_FSIZE_LIMIT, str(path), str(limit)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert str(path) in proc.stdout and "free space" in proc.stdout
    assert sorted(p.name for p in path.parent.iterdir()) == []  # no 0-byte, half-made or temporary file
    # Space is back: the next start creates a whole database.
    with Store.open(path) as store:
        assert store.schema_version() == SCHEMA_VERSION and store.integrity_check() == ["ok"]
        store.upsert_camera(CAM)


def test_an_empty_file_left_by_an_older_start_is_replaced_by_a_whole_database(tmp_path):
    path = tmp_path / "edgeagent.db"
    path.touch()
    with Store.open(path) as store:
        assert store.schema_version() == SCHEMA_VERSION
        store.upsert_camera(CAM)
    with Store.open(path, readonly=True) as store:
        assert [c.name for c in store.cameras()] == ["cam"]
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temporary file left
