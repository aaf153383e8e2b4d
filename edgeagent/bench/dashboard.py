"""edgeagent bench dashboard: how long the dashboard takes to show its first screen on a big database.

Builds a database of ``--cameras`` cameras with ``--days`` days of registrations (one every
``--interval-s`` seconds per camera; a few percent rejected), a fresh heartbeat, a thumbnail per camera and
cleared alarms, then starts the real dashboard (Textual, headless, 140 x 40) and times, ``--repeat``
times, from the app's start to the first screen drawn with every camera, the selected camera's plots
(24 h window) and its view, in wall-clock and in CPU seconds (the CPU figure is what a loaded, shared
machine does not inflate). Also times the poll's reads alone (the snapshot, then the plots' series).

``edgeagent bench dashboard [--cameras 50 --days 30 --interval-s 300] [--json]``
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HELP = "dashboard: first-screen time on a database of many cameras and days of history"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cameras", type=int, default=50)
    p.add_argument("--days", type=float, default=30.0)
    p.add_argument("--interval-s", type=float, default=300.0, help="seconds between a camera's registrations")
    p.add_argument("--repeat", type=int, default=3, help="dashboard starts to time")
    p.add_argument("--db", type=Path, default=None, help="build (or reuse, if it exists) the database here")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def build_db(path: Path, cameras: int, days: float, interval_s: float, now: float) -> dict[str, Any]:
    """Fill a new database at ``path``; return what it holds (rows, bytes, build seconds)."""
    import sqlite3

    import numpy as np

    from edgeagent.jsonio import dumps
    from edgeagent.store import Store
    from edgeagent.store.thumbs import make_thumbnail

    t0 = time.perf_counter()
    Store.open(path).close()  # the schema, by the migrations
    rng = np.random.default_rng(0)
    frame = np.zeros((720, 1280, 3), np.uint8)
    frame[:360] = (110, 150, 210)
    frame[360:] = (120, 95, 70)
    thumb = make_thumbnail(frame)
    n = int(days * 86400 / interval_s)
    con = sqlite3.connect(path, isolation_level=None)
    con.execute("BEGIN")
    for c in range(cameras):
        name = f"cam-{c:02d}"
        con.execute("INSERT INTO cameras VALUES (?, ?, 'fixed', 1)", (name, f"rtsp://10.0.{c // 200}.{c % 200}/s"))
        con.execute("INSERT INTO camera_state (camera, state, last_frame_time, fps, frames, updated) VALUES (?, 'live', ?, 2.0, ?, ?)",
                    (name, now - 0.5, n, now - 1.0))
        times = now - interval_s * np.arange(n)[::-1] - rng.uniform(0, interval_s / 2)
        drift = np.linspace(0.0, 0.8 * (c % 3), n)  # a third of the cameras drift past the 0.5 m alarm
        bad = rng.random(n) < 0.03
        m = np.eye(4)
        rows = []
        for i in range(n):
            ok = not bad[i]
            cx = 10.0 * c + drift[i]
            m[0, 3], m[2, 3] = cx, 25.0
            rows.append((
                float(times[i]), name, "DJI_0042.JPG", "pnp", "ok" if ok else "rejected", None if ok else "too few inliers",
                600, 400, int(300 + 50 * np.sin(i / 50)) if ok else 12, 0.6 if ok else 0.03,
                float(0.08 + 0.02 * np.sin(i / 30)) if ok else None, 1.0, 0.0,
                dumps(m) if ok else None, cx if ok else None, 0.0 if ok else None, 25.0 if ok else None,
                0.0 if ok else None, 0.0 if ok else None, 0.0 if ok else None, '{"registration": 900}', "{}",
            ))
        con.executemany(
            "INSERT INTO registrations (time, camera, survey_image, method, status, reason, n_matches, n_pairs, n_inliers, "
            "inlier_ratio, inlier_rmse_m, scale, scale_spread, world_from_camera, centre_x, centre_y, centre_z, yaw_deg, "
            "pitch_deg, roll_deg, timings_ms, extras) VALUES (" + ", ".join("?" * 22) + ")", rows)
        con.execute("INSERT INTO thumbnails VALUES (?, NULL, ?, 'ok', ?, ?, ?, NULL)",
                    (name, now - 30.0, thumb.width, thumb.height, thumb.jpeg))
        for k in range(int(days)):  # one cleared alarm a day
            raised = now - 86400.0 * (k + 0.5)
            con.execute("INSERT INTO alarms (camera, kind, severity, raised, cleared, message) VALUES (?, 'quality_degraded', "
                        "'warning', ?, ?, 'inlier RMSE 0.31 m > 0.30 m')", (name, raised, raised + 600.0))
    con.execute("INSERT INTO agent VALUES (1, 4242, '0.1.0', ?, ?, NULL, 'bench-site', 'bench')", (now - 86400 * days, now - 1.0))
    con.execute("COMMIT")
    con.close()
    return {"registrations": n * cameras, "bytes": path.stat().st_size, "build_s": round(time.perf_counter() - t0, 1)}


async def _first_screen(cfg: Any, now: float) -> tuple[float, float]:
    from edgeagent.tui.app import DashboardApp
    from edgeagent.tui.components.detail import CameraDetail

    t0, c0 = time.perf_counter(), time.process_time()
    app = DashboardApp(cfg, clock=lambda: now, refresh_s=None)
    async with app.run_test(size=(140, 40)) as pilot:
        while app.snapshot is None or app.detail is None or app.query_one(CameraDetail).plot("drift_m").data is None:
            await pilot.pause(0.002)
        await pilot.pause()  # the frame with them drawn
        took = time.perf_counter() - t0, time.process_time() - c0
    return took


def measure(db: Path, cameras: int, days: float, interval_s: float, repeat: int) -> dict[str, Any]:
    from edgeagent.config import load_config
    from edgeagent.store.reader import StoreReader
    from edgeagent.tui.plots import camera_plots, thresholds_from_config

    now = 1_800_000_000.0
    built = build_db(db, cameras, days, interval_s, now) if not db.exists() else {"reused": True, "bytes": db.stat().st_size}
    cfg_path = db.with_suffix(".toml")
    cfg_path.write_text(f'[site]\nname = "bench-site"\nstate_dir = "{db.parent}"\n[storage]\ndatabase = "{db}"\n')
    cfg = load_config(cfg_path)
    reads = []
    with StoreReader(db, clock=lambda: now) as r:
        for _ in range(repeat):
            t0 = time.perf_counter()
            snap = r.snapshot(recent=0)  # as the dashboard polls
            t1 = time.perf_counter()
            camera_plots(r.metric_series(snap.cameras[0].name, now - 86400, now), thresholds_from_config(cfg), "24 h")
            r.registrations_per_hour(now - 86400, now)
            r.thumbnail(snap.cameras[0].name)
            reads.append((t1 - t0, time.perf_counter() - t1))
    runs = [asyncio.run(_first_screen(cfg, now)) for _ in range(repeat)]
    screens = [w for w, _ in runs]
    return {
        "cameras": cameras, "days": days, "interval_s": interval_s, **built,
        "snapshot_read_s": round(statistics.median(a for a, _ in reads), 3),
        "detail_read_s": round(statistics.median(b for _, b in reads), 3),
        "first_screen_s": [round(s, 3) for s in screens],
        "first_screen_median_s": round(statistics.median(screens), 3),
        # CPU seconds of this process (both threads) over the same span: what load on a shared machine
        # does not inflate.
        "first_screen_cpu_median_s": round(statistics.median(c for _, c in runs), 3),
    }


def run(args: argparse.Namespace) -> int:
    if args.db is not None:
        out = measure(args.db, args.cameras, args.days, args.interval_s, args.repeat)
    else:
        with tempfile.TemporaryDirectory(prefix="edgeagent-bench-dashboard-") as tmp:
            out = measure(Path(tmp) / "bench.db", args.cameras, args.days, args.interval_s, args.repeat)
    if args.json:
        print(json.dumps(out))
        return 0
    print(
        f"dashboard, {out['cameras']} cameras x {out['days']:g} days (one registration per {out['interval_s']:g} s: "
        f"{out.get('registrations', '?')} rows, {out['bytes'] / 1e6:.0f} MB"
        + (f", built in {out['build_s']} s" if "build_s" in out else ", reused") + ")\n"
        f"  poll reads: snapshot {out['snapshot_read_s'] * 1e3:.0f} ms, selected camera's plots + view {out['detail_read_s'] * 1e3:.0f} ms\n"
        f"  first screen (start -> every camera, plots and view drawn): median {out['first_screen_median_s']:.2f} s "
        f"of {', '.join(f'{s:.2f}' for s in out['first_screen_s'])} s; CPU {out['first_screen_cpu_median_s']:.2f} s",
        file=sys.stderr,
    )
    return 0
