"""The daemon's steady state: jobs on threads sharing one Store, and a file that stops growing under retention."""

from __future__ import annotations

import threading

import numpy as np

from edgeagent.config import CameraConfig
from edgeagent.registration.result import RegistrationResult
from edgeagent.store import Store

CAMS = [CameraConfig(name=f"cam{i}", url=f"rtsp://192.0.2.{i}/s") for i in range(3)]


def _result(seed: int, n: int) -> RegistrationResult:
    rng = np.random.default_rng(seed)
    return RegistrationResult(status="ok", method="pnp", world_from_camera=np.eye(4),
                              cloud_xyz=rng.normal(size=(n, 3)).astype(np.float32),
                              cloud_rgb=rng.integers(0, 255, (n, 3), dtype=np.uint8))


def test_threads_share_one_store(tmp_path):
    store = Store.open(tmp_path / "threads.db")
    for cam in CAMS:
        store.upsert_camera(cam)
    errors: list[BaseException] = []

    def camera_job(cam: CameraConfig) -> None:
        try:
            for i in range(40):
                store.add_registration(cam.name, _result(i, 50), time=float(i))
                store.set_camera_state(cam.name, "live", frames=i)
        except BaseException as exc:  # noqa: BLE001 - reported below: a thread's exception would be lost
            errors.append(exc)

    def housekeeping() -> None:
        try:
            for i in range(20):
                store.apply_retention(keep_clouds=5, keep_days=365, now=100.0)
                store.beat(1, "t", None, "site", f"tick {i}")
                store.checkpoint()
        except BaseException as exc:  # noqa: BLE001 - as above
            errors.append(exc)

    threads = [threading.Thread(target=camera_job, args=(c,)) for c in CAMS] + [threading.Thread(target=housekeeping)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    store.apply_retention(keep_clouds=5, keep_days=365, now=100.0)
    assert store.counts()["registrations"] == 120 and store.counts()["clouds"] == 15
    assert {s.frames for s in store.camera_states().values()} == {39}
    store.close()


def test_file_size_is_flat_under_retention(tmp_path):
    path = tmp_path / "flat.db"
    store = Store.open(path)
    for cam in CAMS:
        store.upsert_camera(cam)
    sizes = []
    t = 0.0
    for rnd in range(12):
        for _ in range(10):
            for cam in CAMS:
                t += 1.0
                store.add_registration(cam.name, _result(int(t), 2000), time=t)  # 30 kB clouds
        store.apply_retention(keep_clouds=5, keep_days=1, now=t)
        store.checkpoint()
        if rnd >= 3:
            sizes.append(path.stat().st_size + path.with_name(path.name + "-wal").stat().st_size)
    store_freelist = store.query("PRAGMA freelist_count")[0]["freelist_count"]  # freed pages went back
    store.close()
    # Each round writes 30 clouds of 30 kB (900 kB); 15 are kept. Once retention runs, the database plus
    # its WAL stops growing: only the metrics rows (a few kB a round) add up.
    assert max(sizes) - sizes[0] < 100_000, sizes
    assert store_freelist < 10
