"""edgeagent bench store: write latency of registration + cloud, retention, reopen with integrity check.

``edgeagent bench store --points 200000`` (or ``python -m edgeagent.bench.store``).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from edgeagent.jsonio import dumps

HELP = "SQLite store: add_registration latency with clouds, retention, reopen (integrity check), file size"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--points", type=int, default=200_000, help="points per cloud (registration.max_points)")
    p.add_argument("--cameras", type=int, default=3)
    p.add_argument("--rounds", type=int, default=25, help="registrations per camera")
    p.add_argument("--keep-clouds", type=int, default=20, help="storage.keep_clouds")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def measure(points: int, cameras: int, rounds: int, keep_clouds: int, folder: Path) -> dict[str, Any]:
    """Write ``cameras * rounds`` ok registrations with ``points``-point clouds into a new database in
    ``folder``; return latencies (ms), the file size (bytes) and reopen time (ms)."""
    import numpy as np

    from edgeagent.config import CameraConfig
    from edgeagent.registration.result import RegistrationResult
    from edgeagent.store import Store

    path = folder / "bench.db"
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(points, 3)).astype(np.float32)
    rgb = rng.integers(0, 255, (points, 3), dtype=np.uint8)
    result = RegistrationResult(status="ok", method="pnp", world_from_camera=np.eye(4), cloud_xyz=xyz, cloud_rgb=rgb)
    writes: list[float] = []
    with Store.open(path) as store:
        names = [f"cam{i}" for i in range(cameras)]
        for name in names:
            store.upsert_camera(CameraConfig(name=name, url="rtsp://192.0.2.1/bench"))
        t = 0.0
        for _ in range(rounds):
            for name in names:
                t += 1.0
                t0 = time.perf_counter()
                store.add_registration(name, result, time=t)
                writes.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        report = store.apply_retention(keep_clouds, 30.0, now=t)
        retention_ms = (time.perf_counter() - t0) * 1e3
        t0 = time.perf_counter()
        store.checkpoint("TRUNCATE")
        checkpoint_ms = (time.perf_counter() - t0) * 1e3
    size = path.stat().st_size
    t0 = time.perf_counter()
    with Store.open(path) as store:
        open_ms = (time.perf_counter() - t0) * 1e3
        t0 = time.perf_counter()
        store.latest_cloud("cam0")
        read_ms = (time.perf_counter() - t0) * 1e3
    w = np.asarray(writes) * 1e3
    return {
        "points_per_cloud": points,
        "registrations": len(writes),
        "add_registration_ms": {"p50": float(np.percentile(w, 50)), "p95": float(np.percentile(w, 95)), "max": float(w.max())},
        "retention_ms": retention_ms,
        "clouds_deleted": len(report.cloud_ids),
        "checkpoint_ms": checkpoint_ms,
        "file_bytes": size,
        "open_with_integrity_check_ms": open_ms,
        "latest_cloud_read_ms": read_ms,
    }


def run(args: argparse.Namespace) -> int:
    with tempfile.TemporaryDirectory(prefix="edgeagent-store-bench-") as folder:
        figures = measure(args.points, args.cameras, args.rounds, args.keep_clouds, Path(folder))
    if args.json:
        sys.stdout.write(dumps(figures, indent=2) + "\n")
    a = figures["add_registration_ms"]
    print(
        f"{figures['registrations']} registrations x {figures['points_per_cloud']} points: add_registration "
        f"p50 {a['p50']:.1f} ms, p95 {a['p95']:.1f} ms, max {a['max']:.1f} ms; retention {figures['retention_ms']:.0f} ms "
        f"({figures['clouds_deleted']} clouds); file {figures['file_bytes'] / 1e6:.0f} MB; reopen with integrity_check "
        f"{figures['open_with_integrity_check_ms']:.0f} ms; latest_cloud {figures['latest_cloud_read_ms']:.1f} ms",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m edgeagent.bench.store", description=HELP)
    configure(parser)
    raise SystemExit(run(parser.parse_args()))
