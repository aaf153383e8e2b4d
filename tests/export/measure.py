"""Export and dashboard-poll timings on a synthetic database (prints figures; not a test).

    PYTHONPATH=. OMP_NUM_THREADS=2 .venv/bin/python -m tests.export.measure

3 cameras x 1000 registrations, the newest 20 of each with a 200 000-point cloud (the default
registration.max_points), i.e. a 600 000-point site cloud.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from edgeagent.config import load_config
from edgeagent.export import export_site_cloud
from edgeagent.store.reader import StoreReader
from tests.tui.sample_db import insert_registration, make_schema_db, write_config


def _median(fn, n: int) -> float:
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return sorted(ts)[n // 2]


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        db = d / "edgeagent.db"
        con = make_schema_db(db)
        rng = np.random.default_rng(0)
        con.execute("BEGIN")
        for k in range(3):
            name = f"cam{k}"
            con.execute("INSERT INTO cameras VALUES (?, 'rtsp://x', 'fixed', 1)", (name,))
            for i in range(1000):
                cloud = None
                if i >= 980:
                    xyz = rng.uniform(-50, 50, (200_000, 3)).astype(np.float32)
                    cloud = (xyz, rng.integers(0, 256, (200_000, 3), dtype=np.uint8))
                insert_registration(con, name, 1e9 + i, cloud=cloud)
        con.execute("COMMIT")
        con.close()
        cfg = load_config(write_config(d, db))
        print(f"database {db.stat().st_size / 1e6:.0f} MB")
        # The clouds are from 2001: max_age_s=0 (no limit) keeps them.
        for label, out, kw in [("PLY", "x.ply", {}), ("LAS", "x.las", {}), ("LAZ", "x.laz", {}),
                               ("PLY, --voxel 0.5", "v.ply", {"voxel": 0.5})]:
            t = _median(lambda out=out, kw=kw: export_site_cloud(cfg, d / out, force=True, max_age_s=0, **kw), 3)
            n = export_site_cloud(cfg, d / out, force=True, max_age_s=0, **kw).point_count
            print(f"export {label}: {n} points, median {t:.2f} s, {(d / out).stat().st_size / 1e6:.1f} MB")
        with StoreReader(db) as reader:
            t = _median(reader.snapshot, 21)
        print(f"dashboard poll (snapshot of 3 cameras x 1000 registrations): median {1000 * t:.1f} ms")


if __name__ == "__main__":
    main()
