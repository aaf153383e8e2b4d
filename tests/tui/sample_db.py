"""A small, deterministic edgeagent database for the dashboard, status and export tests.

Built straight from :data:`edgeagent.store.schema.MIGRATIONS` with fixed times (``NOW``), so that SVG
snapshots and printed ages never change between runs. It holds three cameras (live, reconnecting, down),
registrations with a visible drift, clouds, active and cleared alarms and an agent heartbeat.
"""

from __future__ import annotations

import json
import sqlite3
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from edgeagent.store.blobs import encode_cloud
from edgeagent.store.schema import MIGRATIONS

__all__ = ["NOW", "FILLED_CRANE_TOML", "SampleDB", "make_schema_db", "make_sample_db", "write_config"]

#: A fixed "now" (2027-01-15 08:00 UTC) for every sample time.
NOW = 1_800_000_000.0


@dataclass
class SampleDB:
    path: Path
    #: camera -> (xyz float32, rgb uint8) of its newest ok cloud.
    newest: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    alarm_ids: list[int] = field(default_factory=list)


def make_schema_db(path: Path) -> sqlite3.Connection:
    """An empty database with the current schema, in WAL mode; returns the open connection."""
    con = sqlite3.connect(path, isolation_level=None)
    con.execute("PRAGMA journal_mode = WAL")
    for sql in MIGRATIONS:
        con.executescript(sql)
    con.execute(f"PRAGMA user_version = {len(MIGRATIONS)}")
    return con


def _pose(yaw_deg: float, centre: np.ndarray) -> list[list[float]]:
    a = np.radians(yaw_deg)
    # OpenCV camera looking horizontally along the yaw direction, site z up.
    fwd = np.array([np.cos(a), np.sin(a), 0.0])
    right = np.array([np.sin(a), -np.cos(a), 0.0])
    down = np.cross(fwd, right)
    m = np.eye(4)
    m[:3, :3] = np.stack([right, down, fwd], axis=1)
    m[:3, 3] = centre
    return m.tolist()


def insert_registration(
    con: sqlite3.Connection,
    camera: str,
    t: float,
    *,
    status: str = "ok",
    method: str = "pnp",
    inliers: int = 200,
    rmse: float = 0.08,
    centre: tuple[float, float, float] = (0.0, 0.0, 30.0),
    yaw: float = 0.0,
    simulated: bool = False,
    cloud: tuple[np.ndarray, np.ndarray] | None = None,
) -> int:
    ok = status == "ok"
    cur = con.execute(
        "INSERT INTO registrations (time, camera, survey_image, method, simulated, status, reason, n_matches, "
        "n_pairs, n_inliers, inlier_ratio, inlier_rmse_m, scale, scale_spread, world_from_camera, centre_x, "
        "centre_y, centre_z, yaw_deg, pitch_deg, roll_deg, timings_ms, extras) "
        "VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
        (
            t, camera, "DJI_0042.JPG", method, int(simulated), status,
            None if ok else "too few inliers (12 < 30)",
            inliers * 3, inliers * 2, inliers, 0.5 if ok else 0.05, rmse if ok else None,
            1.0 if method == "pnp" else 3.2, 0.04,
            json.dumps(_pose(yaw, np.asarray(centre))) if ok else None,
            *(centre if ok else (None, None, None)), yaw if ok else None, 0.0 if ok else None, 0.0 if ok else None,
            json.dumps({"retrieval": 12.0, "register": 240.0}), "{}",
        ),
    )
    rid = int(cur.lastrowid)
    if cloud is not None:
        xyz, rgb = cloud
        lo, hi = xyz.min(axis=0), xyz.max(axis=0)
        con.execute(
            "INSERT INTO clouds (registration_id, camera, time, point_count, min_x, min_y, min_z, max_x, max_y, max_z, "
            "data) VALUES (?,?,?,?,?,?,?,?,?,?,?)",
            (rid, camera, t, len(xyz), *map(float, lo), *map(float, hi), encode_cloud(xyz, rgb)),
        )
    return rid


def _cloud(rng: np.random.Generator, centre_xy: tuple[float, float], n: int) -> tuple[np.ndarray, np.ndarray]:
    xyz = np.empty((n, 3), np.float32)
    xyz[:, 0] = centre_xy[0] + rng.uniform(-10, 10, n)
    xyz[:, 1] = centre_xy[1] + rng.uniform(-10, 10, n)
    xyz[:, 2] = rng.uniform(0, 5, n)
    rgb = rng.integers(0, 256, (n, 3), dtype=np.uint8)
    return xyz, rgb


def make_sample_db(
    path: Path,
    *,
    now: float = NOW,
    agent: str = "running",
    alarms: bool = True,
    site_name: str = "demo-site",
) -> SampleDB:
    """Fill ``path``; ``agent`` is ``running`` (beat 2 s ago), ``stopped`` (beat 1 h ago) or ``none``."""
    rng = np.random.default_rng(7)
    con = make_schema_db(path)
    out = SampleDB(path)
    con.execute("BEGIN")
    cams = [
        ("crane-north", "rtsp://viewer:***@10.0.0.11/stream1", "crane", "live", 5.0, now - 0.4),
        ("gate-ptz", "rtsp://10.0.0.13/stream1", "ptz", "down", None, now - 95.0),
        ("tower-east", "rtsp://viewer:***@10.0.0.12/stream1", "fixed", "reconnecting", 1.5, now - 12.0),
    ]
    for name, url, mount, state, fps, last in cams:
        con.execute("INSERT INTO cameras VALUES (?,?,?,1)", (name, url, mount))
        con.execute(
            "INSERT INTO camera_state (camera, state, last_frame_time, fps, frames, reconnects, quality, "
            "last_error, updated) VALUES (?,?,?,?,?,?,?,?,?)",
            (name, state, last, fps, 1234, 0 if state == "live" else 4, "good" if state == "live" else "poor",
             None if state == "live" else "read timeout after 10 s", now - 1.0),
        )
    # crane-north: 30 ok registrations every 10 s, with a slow drift of the camera centre.
    for i in range(30):
        t = now - 300 + i * 10
        cloud = _cloud(rng, (0.0, 0.0), 400) if i >= 27 else None
        insert_registration(
            con, "crane-north", t, method="2dfm-ransac", inliers=900 + int(60 * np.sin(i / 3)),
            rmse=0.12 + 0.03 * np.cos(i / 4), centre=(10.0 + 0.01 * i, 5.0, 30.2), yaw=1.0 + 0.05 * i,
            simulated=True, cloud=cloud,
        )
        if cloud is not None:
            out.newest["crane-north"] = cloud
    # tower-east: ok registrations then two rejected ones.
    for i in range(12):
        t = now - 240 + i * 20
        status = "rejected" if i >= 10 else "ok"
        cloud = _cloud(rng, (40.0, -20.0), 250) if i in (8, 9) else None
        insert_registration(con, "tower-east", t, status=status, inliers=180 - 8 * i if status == "ok" else 12,
                            rmse=0.09 + 0.01 * i, centre=(40.0, -35.0, 28.2), yaw=90.0, cloud=cloud)
        if cloud is not None:
            out.newest["tower-east"] = cloud
    # gate-ptz: one old ok registration with a cloud, then nothing (the stream is down).
    cloud = _cloud(rng, (-30.0, 25.0), 150)
    insert_registration(con, "gate-ptz", now - 3000, inliers=150, rmse=0.2, centre=(-30.0, 40.0, 14.3),
                        yaw=-90.0, cloud=cloud)
    out.newest["gate-ptz"] = cloud
    if alarms:
        for cam, kind, sev, raised, cleared, msg, ack in [
            ("tower-east", "quality_degraded", "warning", now - 600, now - 500, "inlier RMSE 0.61 m > 0.50 m", None),
            ("gate-ptz", "stream_down", "critical", now - 90, None, "no frame for 90 s (> 30 s)", None),
            ("tower-east", "registration_failing", "warning", now - 20, None, "3 registrations rejected in a row", None),
            (None, "store_failing", "info", now - 4000, now - 3900, "database busy for 12 s", now - 3950),
        ]:
            cur = con.execute(
                "INSERT INTO alarms (camera, kind, severity, raised, cleared, message, acknowledged) "
                "VALUES (?,?,?,?,?,?,?)",
                (cam, kind, sev, raised, cleared, msg, ack),
            )
            out.alarm_ids.append(int(cur.lastrowid))
    if agent != "none":
        beat = now - 2.0 if agent == "running" else now - 3600.0
        con.execute(
            "INSERT INTO agent VALUES (1, 4242, '0.1.0', ?, ?, 'c0ffee', ?, ?)",
            (now - 3 * 3600 - 125, beat, site_name, "3 cameras, 1 live, 2 alarms"),
        )
    con.execute("COMMIT")
    con.close()
    return out


def write_config(
    tmp: Path, db: Path, *, reference: str = "", aoi: tuple[float, ...] = (), name: str = "demo-site", cameras: str = ""
) -> Path:
    """A minimal site config whose database is ``db``; ``cameras`` is extra TOML (``[[cameras]]`` tables)."""
    path = tmp / "site.toml"
    aoi_s = "[" + ", ".join(str(v) for v in aoi) + "]"
    path.write_text(
        f'[site]\nname = "{name}"\nstate_dir = "{tmp}"\nreference = "{reference}"\naoi = {aoi_s}\n'
        f'[storage]\ndatabase = "{db}"\n{cameras}'
    )
    return path


#: The store fixture's crane camera as config (mast at the origin, 12 m jib).
FILLED_CRANE_TOML = (
    '[[cameras]]\nname = "crane-north"\nurl = "rtsp://10.0.0.5:554/crane"\nmount = "crane"\n'
    "mast_xy = [0.0, 0.0]\njib_radius_m = 12.0\n"
)
