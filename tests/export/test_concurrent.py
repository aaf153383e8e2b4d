"""Export while a writer commits: every export reads one consistent snapshot."""

from __future__ import annotations

import sqlite3
import threading

import numpy as np

from edgeagent.config import load_config
from edgeagent.export import export_site_cloud, read_ply
from edgeagent.store.blobs import encode_cloud
from tests.tui.sample_db import make_schema_db, write_config

CAMS = ("cam-a", "cam-b")


def _points(gen: int) -> int:
    return 10 + gen % 7


def _generation_writer(path, stop: threading.Event, progress: list[int]) -> None:
    """Each transaction adds generation g for *both* cameras (clouds with z = g) and drops old clouds."""
    con = sqlite3.connect(path, isolation_level=None, timeout=10)
    try:
        gen = 0
        while not stop.is_set():
            gen += 1
            con.execute("BEGIN IMMEDIATE")
            for cam in CAMS:
                rid = con.execute(
                    "INSERT INTO registrations (time, camera, method, status) VALUES (?, ?, 'pnp', 'ok')",
                    (1000.0 + gen, cam),
                ).lastrowid
                n = _points(gen)
                xyz = np.full((n, 3), float(gen), np.float32)
                xyz[:, 0] = np.arange(n)
                con.execute(
                    "INSERT INTO clouds (registration_id, camera, time, point_count, data) VALUES (?,?,?,?,?)",
                    (rid, cam, 1000.0 + gen, n, encode_cloud(xyz, np.zeros((n, 3), np.uint8))),
                )
            con.execute("DELETE FROM clouds WHERE time < ?", (1000.0 + gen - 1,))
            con.execute("COMMIT")
            progress.append(gen)
    finally:
        con.close()


def test_export_sees_one_generation_while_a_writer_commits(tmp_path):
    db = tmp_path / "edgeagent.db"
    con = make_schema_db(db)
    for cam in CAMS:
        con.execute("INSERT INTO cameras VALUES (?, 'rtsp://x', 'fixed', 1)", (cam,))
    con.close()
    cfg = load_config(write_config(tmp_path, db))
    stop, progress = threading.Event(), []
    writer = threading.Thread(target=_generation_writer, args=(db, stop, progress), daemon=True)
    writer.start()
    try:
        while not progress:
            stop.wait(0.01)
        start = progress[-1]
        exports = 0
        # Keep exporting until the writer has committed at least 30 more generations meanwhile.
        while (progress[-1] - start < 30 or exports < 10) and exports < 2000:
            out = tmp_path / "site.ply"
            result = export_site_cloud(cfg, out, force=True, max_age_s=0, clock=lambda: 1e9)  # no age limit: this is about generations
            xyz, _ = read_ply(out)
            gens = np.unique(xyz[:, 2])
            assert len(gens) == 1, f"export {exports} mixed generations {gens}"
            gen = int(gens[0])
            assert result.point_count == len(xyz) == 2 * _points(gen)
            assert result.cameras == CAMS
            exports += 1
    finally:
        stop.set()
        writer.join(10)
    assert progress[-1] - start >= 30


def test_export_while_the_store_writes(filled_db, tmp_path):
    """The daemon's own writer (Store) adding registrations and applying retention meanwhile."""
    import edgeagent.store.db as store_mod
    from edgeagent.registration.result import RegistrationResult
    from tests.fixtures.store import FILLED_NOW

    cfg = load_config(write_config(tmp_path, filled_db))
    stop, done = threading.Event(), []

    def write() -> None:
        with store_mod.Store.open(filled_db) as store:
            i = 0
            while not stop.is_set():
                i += 1
                n = 5 + i % 11
                xyz = np.full((n, 3), float(i), np.float32)
                res = RegistrationResult(status="ok", method="pnp", world_from_camera=np.eye(4), n_inliers=n,
                                         cloud_xyz=xyz, cloud_rgb=np.zeros((n, 3), np.uint8))
                store.add_registration("gate", res, time=FILLED_NOW + i)
                if i % 5 == 0:
                    store.apply_retention(keep_clouds=2, keep_days=3650, now=FILLED_NOW + i)
                done.append(i)

    writer = threading.Thread(target=write, daemon=True)
    writer.start()
    try:
        while not done:
            stop.wait(0.01)
        start, exports = done[-1], 0
        while (done[-1] - start < 20 or exports < 5) and exports < 1000:
            result = export_site_cloud(cfg, tmp_path / "x.ply", cameras=["gate"], force=True, clock=lambda: FILLED_NOW)
            xyz, _ = read_ply(result.path)
            (cam, _rid, t, n), = result.clouds
            # A whole cloud, and the one its registration row says.
            assert n == len(xyz) == result.point_count
            if t > FILLED_NOW:
                i = int(round(t - FILLED_NOW))
                assert n == 5 + i % 11 and np.all(xyz[:, 2] == i)
            exports += 1
    finally:
        stop.set()
        writer.join(10)
    assert done[-1] - start >= 20
