"""Read-only queries for the dashboard, ``edgeagent status`` and ``edgeagent export``.

The daemon is the one writer (:mod:`edgeagent.store.db`); everything here opens the database with a
``file:...?mode=ro`` URI, so a reader can never change it, and reads inside one read transaction per
call, so that a poll sees one consistent snapshot even while the daemon commits (WAL readers never block
the writer and are never blocked by it).

Times are UNIX seconds (UTC); ages are seconds before the ``now`` the caller passes (the dashboard injects
its clock so that its tests are deterministic). Coordinates are in the site frame (metres, z up).

This module imports only the standard library, numpy and the monitor's pure rules (for drift, so that the
dashboard shows what the alarm counts): the dashboard depends on it and must never pull in the pipeline
(checked by ``tests/tui/test_imports.py``).
"""

from __future__ import annotations

import json
import os
import sqlite3
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from edgeagent.errors import StoreError
from edgeagent.monitor.rules import pose_deviation, to_crane_reference
from edgeagent.store.blobs import decode_cloud

# One record per row kind, shared by the writer and the readers.
from edgeagent.store.db import Alarm as AlarmRow
from edgeagent.store.db import Cloud as StoredCloud

__all__ = [
    "HEARTBEAT_INTERVAL_S",
    "STALE_AFTER_BEATS",
    "AgentInfo",
    "CameraRow",
    "RegistrationPoint",
    "AlarmRow",
    "StoredCloud",
    "Snapshot",
    "StoreReader",
    "pose_drift",
    "crane_geometry_from_config",
    "acknowledge_alarm",
]

#: The daemon's heartbeat period (seconds): ``edgeagent.agent.HEARTBEAT_S``, repeated here because the
#: readers must not import the daemon (a test checks that the two agree).
HEARTBEAT_INTERVAL_S = 5.0
#: The agent counts as running while its last beat is younger than this many heartbeat periods.
STALE_AFTER_BEATS = 3.0

#: Health labels of a camera row, worst last; the dashboard colours rows by them.
HEALTH = ("ok", "unknown", "warning", "critical")


@dataclass(frozen=True)
class AgentInfo:
    """The daemon's heartbeat row and whether it is running.

    ``running`` is True when the last beat is younger than ``stale_after_s``; ``summary`` says plainly why
    not otherwise ("no heartbeat recorded: the daemon has not run yet", "last heartbeat 2 min ago").
    """

    running: bool
    summary: str
    pid: int | None = None
    version: str | None = None
    started: float | None = None
    last_beat: float | None = None
    beat_age_s: float | None = None
    uptime_s: float | None = None
    site_name: str | None = None
    status: str | None = None
    config_hash: str | None = None


@dataclass(frozen=True)
class CameraRow:
    """One camera as the dashboard shows it. ``None`` means "not known yet".

    Drift is the distance (m) and rotation angle (degrees) of the last ok registration's camera pose
    from the camera's baseline (the monitor's ``baselines`` row; without one, the camera's first ok
    registration still in the database), site frame, by the mount's rules (:func:`pose_drift`).
    """

    name: str
    mount: str
    enabled: bool
    state: str | None = None
    fps: float | None = None
    last_frame_age_s: float | None = None
    frames: int = 0
    reconnects: int = 0
    quality: str | None = None
    last_error: str | None = None
    reg_id: int | None = None
    reg_age_s: float | None = None
    reg_status: str | None = None
    reg_method: str | None = None
    reg_reason: str | None = None
    survey_image: str | None = None
    simulated: bool = False
    n_matches: int | None = None
    n_pairs: int | None = None
    n_inliers: int | None = None
    inlier_ratio: float | None = None
    inlier_rmse_m: float | None = None
    scale: float | None = None
    scale_spread: float | None = None
    centre: tuple[float, float, float] | None = None
    yaw_pitch_roll_deg: tuple[float, float, float] | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)
    drift_m: float | None = None
    drift_deg: float | None = None
    active_alarms: int = 0
    health: str = "unknown"


@dataclass(frozen=True)
class RegistrationPoint:
    """One registration, for sparklines (oldest first in :attr:`Snapshot.recent`)."""

    id: int
    time: float
    status: str
    method: str
    n_inliers: int | None
    inlier_rmse_m: float | None
    scale: float | None


@dataclass(frozen=True)
class Snapshot:
    """Everything the dashboard and ``status`` show, read in one transaction at ``now``."""

    path: str
    now: float
    agent: AgentInfo
    cameras: tuple[CameraRow, ...]
    alarms: tuple[AlarmRow, ...]
    #: camera name -> its last registrations, oldest first.
    recent: dict[str, tuple[RegistrationPoint, ...]]
    registrations_total: int = 0
    clouds_total: int = 0

    @property
    def active_alarms(self) -> tuple[AlarmRow, ...]:
        return tuple(a for a in self.alarms if a.active)

    def camera(self, name: str) -> CameraRow | None:
        return next((c for c in self.cameras if c.name == name), None)


def _missing_message(path: Path) -> str:
    return f"{path}: database not found: the daemon has not run yet (start it with 'edgeagent run --config ...')"


def _connect_ro(path: Path) -> sqlite3.Connection:
    if not path.is_file():
        raise StoreError(_missing_message(path))
    uri = f"{path.resolve().as_uri()}?mode=ro"
    try:
        con = sqlite3.connect(uri, uri=True, isolation_level=None, timeout=5.0, check_same_thread=False)
        con.row_factory = sqlite3.Row
        con.execute("PRAGMA query_only = ON")
        con.execute("SELECT 1 FROM sqlite_master LIMIT 1").fetchall()
    except sqlite3.Error as exc:
        hint = ""
        if "unable to open" in str(exc) and not os.access(path.parent, os.W_OK):
            # A WAL reader needs the -shm file; it cannot create it in a folder it may not write.
            hint = (f" (a reader needs {path.name}-shm, which it cannot create in {path.parent}: run as the "
                    "service user, or while the daemon runs)")
        raise StoreError(f"{path}: cannot open the database read-only: {exc}{hint}") from None
    return con


def _float(v: object) -> float | None:
    # Numbers become Python numbers here, in the poll thread, so a corrupt value fails the poll (reported)
    # instead of the formatting in the UI thread.
    return None if v is None else float(v)  # type: ignore[arg-type]


def _int(v: object) -> int | None:
    return None if v is None else int(v)  # type: ignore[arg-type]


def _age(now: float, t: float | None) -> float | None:
    return None if t is None else max(0.0, now - float(t))


def _rotation(matrix_json: str | None) -> np.ndarray | None:
    if not matrix_json:
        return None
    try:
        m = np.asarray(json.loads(matrix_json), dtype=np.float64).reshape(4, 4)
    except (ValueError, TypeError):
        return None
    a = m[:3, :3]
    det = np.linalg.det(a)
    if not det > 0:
        return None
    return a / np.cbrt(det)


def _angle_deg(r_a: np.ndarray, r_b: np.ndarray) -> float:
    c = (np.trace(r_a.T @ r_b) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def pose_drift(
    mount: str,
    centre: tuple[float, float, float] | None,
    rotation: np.ndarray | None,
    base_centre: tuple[float, float, float] | None,
    base_rotation: np.ndarray | None,
    crane: tuple[float, float, float] | None = None,
) -> tuple[float | None, float | None]:
    """How far a camera pose moved from its baseline: ``(metres, degrees)``, site frame, by the same
    rule as the ``pose_drift`` alarm (:func:`edgeagent.monitor.rules.pose_deviation`).

    ``fixed``: centre distance and rotation angle. ``ptz``: centre distance only (degrees None: rotation
    is a view change). ``crane`` with ``crane = (mast_x, mast_y, jib_radius_m)``: the distance from the
    slewing circle (degrees None: rotation does not count); without the geometry, as ``fixed``.
    """
    if centre is None or base_centre is None:
        return None, None
    has_rotation = rotation is not None and base_rotation is not None
    r = np.asarray(rotation if has_rotation else np.eye(3), np.float64)
    r0 = np.asarray(base_rotation if has_rotation else np.eye(3), np.float64)
    c, c0 = np.asarray(centre, np.float64), np.asarray(base_centre, np.float64)
    if mount == "crane" and crane is not None:
        mast = crane[:2]
        # The monitor keeps crane baselines at azimuth 0 around the mast; a first-registration fallback
        # is brought there too (idempotent for a stored baseline).
        c0, r0 = to_crane_reference(c0, r0, mast)
        dev = pose_deviation("crane", c, r, c0, r0, mast, crane[2])
    else:
        dev = pose_deviation("ptz" if mount == "ptz" else "fixed", c, r, c0, r0)
    return dev.distance_m, (dev.angle_deg if has_rotation else None)


def crane_geometry_from_config(cfg: object) -> dict[str, tuple[float, float, float]]:
    """``{camera: (mast_x, mast_y, jib_radius_m)}`` of the config's crane cameras that give both."""
    out = {}
    for cam in getattr(cfg, "cameras", ()):
        if cam.mount == "crane" and len(cam.mast_xy) == 2 and cam.jib_radius_m > 0:
            out[cam.name] = (float(cam.mast_xy[0]), float(cam.mast_xy[1]), float(cam.jib_radius_m))
    return out


def _centre(row: sqlite3.Row) -> tuple[float, float, float] | None:
    if row["centre_x"] is None:
        return None
    return (float(row["centre_x"]), float(row["centre_y"]), float(row["centre_z"]))


def _health(state: str | None, reg_status: str | None, severities: Sequence[str], enabled: bool) -> str:
    if not enabled:
        return "unknown"
    if "critical" in severities or state == "down":
        return "critical"
    if "warning" in severities or state == "reconnecting" or reg_status in ("rejected", "failed"):
        return "warning"
    if state == "live" and reg_status == "ok":
        return "ok"
    return "unknown"


def _ago(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s ago"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min ago"
    if seconds < 172800:
        return f"{seconds / 3600:.1f} h ago"
    return f"{seconds / 86400:.1f} days ago"


class StoreReader:
    """A read-only connection to the daemon's database.

    ``crane_geometry`` maps crane cameras to ``(mast_x, mast_y, jib_radius_m)`` (site frame, from the
    config): their drift is then the deviation from the slewing circle, as the ``pose_drift`` alarm
    counts it (:func:`crane_geometry_from_config` builds it).

    Each public method reads in its own read transaction (one consistent snapshot). Not thread-safe:
    use one reader per thread, or call it from one worker at a time (the dashboard's poll worker is
    ``exclusive``).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        heartbeat_interval_s: float = HEARTBEAT_INTERVAL_S,
        clock: Callable[[], float] = time.time,
        crane_geometry: dict[str, tuple[float, float, float]] | None = None,
    ):
        self.path = Path(path)
        self.crane_geometry = dict(crane_geometry or {})
        self.stale_after_s = STALE_AFTER_BEATS * heartbeat_interval_s
        self.clock = clock
        self._con = _connect_ro(self.path)
        tables = {r[0] for r in self._con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        self._has_baselines = "baselines" in tables
        missing = {"cameras", "camera_state", "registrations", "clouds", "alarms", "agent"} - tables
        if missing:
            self._con.close()
            raise StoreError(
                f"{self.path}: not an edgeagent database (missing tables: {', '.join(sorted(missing))}); "
                "the daemon creates it on its first start"
            )

    def close(self) -> None:
        self._con.close()

    def __enter__(self) -> StoreReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def _snapshot(self) -> Iterator[sqlite3.Connection]:
        # A deferred BEGIN takes the WAL read snapshot at the first SELECT and keeps it until COMMIT.
        con = self._con
        try:
            con.execute("BEGIN")
            try:
                yield con
            finally:
                con.execute("COMMIT")
        except sqlite3.Error as exc:
            raise StoreError(f"{self.path}: read failed: {exc}") from None

    # ------------------------------------------------------------------------------------------ queries

    def _agent(self, con: sqlite3.Connection, now: float) -> AgentInfo:
        row = con.execute("SELECT * FROM agent WHERE id = 1").fetchone()
        if row is None:
            return AgentInfo(running=False, summary="not running: no heartbeat recorded (the daemon has not run yet)")
        age = _age(now, row["last_beat"])
        running = age is not None and age < self.stale_after_s
        if running:
            summary = f"running (pid {row['pid']}, last heartbeat {_ago(age)})"
        else:
            summary = f"not running: last heartbeat {_ago(age)} (pid {row['pid']})"
        return AgentInfo(
            running=running,
            summary=summary,
            pid=row["pid"],
            version=row["version"],
            started=row["started"],
            last_beat=row["last_beat"],
            beat_age_s=age,
            uptime_s=_age(now, row["started"]) if running else None,
            site_name=row["site_name"],
            status=row["status"],
            config_hash=row["config_hash"],
        )

    def _alarms(self, con: sqlite3.Connection, limit: int) -> tuple[AlarmRow, ...]:
        rows = con.execute(
            "SELECT * FROM alarms ORDER BY raised DESC, id DESC LIMIT ?", (limit,)
        ).fetchall()
        return tuple(
            AlarmRow(**dict(r))  # the alarms table's columns are the record's fields
            for r in rows
        )

    def _cameras(self, con: sqlite3.Connection, now: float) -> tuple[CameraRow, ...]:
        out = []
        cams = con.execute(
            "SELECT c.name, c.mount, c.enabled, s.state, s.fps, s.last_frame_time, s.frames, s.reconnects, "
            "s.quality, s.last_error FROM cameras c LEFT JOIN camera_state s ON s.camera = c.name ORDER BY c.name"
        ).fetchall()
        for cam in cams:
            name = cam["name"]
            last = con.execute(
                "SELECT * FROM registrations WHERE camera = ? ORDER BY time DESC, id DESC LIMIT 1", (name,)
            ).fetchone()
            last_ok = con.execute(
                "SELECT * FROM registrations WHERE camera = ? AND status = 'ok' ORDER BY time DESC, id DESC LIMIT 1",
                (name,),
            ).fetchone()
            first_ok = con.execute(
                "SELECT * FROM registrations WHERE camera = ? AND status = 'ok' ORDER BY time, id LIMIT 1", (name,)
            ).fetchone()
            severities = [
                r[0]
                for r in con.execute("SELECT severity FROM alarms WHERE camera = ? AND cleared IS NULL", (name,))
            ]
            base_c, base_r = self._baseline(con, name, first_ok)
            drift_m = drift_deg = None
            if last_ok is not None:
                drift_m, drift_deg = pose_drift(
                    cam["mount"], _centre(last_ok), _rotation(last_ok["world_from_camera"]), base_c, base_r,
                    self.crane_geometry.get(name),
                )
            kw: dict[str, object] = {}
            if last is not None:
                ypr = None if last["yaw_deg"] is None else tuple(_float(last[k]) for k in ("yaw_deg", "pitch_deg", "roll_deg"))
                try:
                    timings = json.loads(last["timings_ms"]) if last["timings_ms"] else {}
                except ValueError:
                    timings = {}
                kw = dict(
                    reg_id=last["id"],
                    reg_age_s=_age(now, last["time"]),
                    reg_status=last["status"],
                    reg_method=last["method"],
                    reg_reason=last["reason"] or None,
                    survey_image=last["survey_image"],
                    simulated=bool(last["simulated"]),
                    n_matches=_int(last["n_matches"]),
                    n_pairs=_int(last["n_pairs"]),
                    n_inliers=_int(last["n_inliers"]),
                    inlier_ratio=_float(last["inlier_ratio"]),
                    inlier_rmse_m=_float(last["inlier_rmse_m"]),
                    scale=_float(last["scale"]),
                    scale_spread=_float(last["scale_spread"]),
                    centre=_centre(last),
                    yaw_pitch_roll_deg=ypr,
                    timings_ms=timings if isinstance(timings, dict) else {},
                )
            out.append(
                CameraRow(
                    name=name,
                    mount=cam["mount"],
                    enabled=bool(cam["enabled"]),
                    state=cam["state"],
                    fps=_float(cam["fps"]),
                    last_frame_age_s=_age(now, cam["last_frame_time"]),
                    frames=cam["frames"] or 0,
                    reconnects=cam["reconnects"] or 0,
                    quality=cam["quality"],
                    last_error=cam["last_error"],
                    drift_m=drift_m,
                    drift_deg=drift_deg,
                    active_alarms=len(severities),
                    health=_health(cam["state"], last["status"] if last is not None else None, severities, bool(cam["enabled"])),
                    **kw,  # type: ignore[arg-type]
                )
            )
        return tuple(out)

    def _baseline(
        self, con: sqlite3.Connection, camera: str, first_ok: sqlite3.Row | None
    ) -> tuple[tuple[float, float, float] | None, np.ndarray | None]:
        # The monitor's baseline (schema 2) when there is one, else the first ok registration kept.
        if self._has_baselines:
            row = con.execute("SELECT * FROM baselines WHERE camera = ?", (camera,)).fetchone()
            if row is not None:
                try:
                    rot = np.asarray(json.loads(row["camera_rotation"]), dtype=np.float64).reshape(3, 3)
                except (ValueError, TypeError):
                    rot = None
                return (row["centre_x"], row["centre_y"], row["centre_z"]), rot
        if first_ok is None:
            return None, None
        return _centre(first_ok), _rotation(first_ok["world_from_camera"])

    def _recent(self, con: sqlite3.Connection, camera: str, limit: int) -> tuple[RegistrationPoint, ...]:
        rows = con.execute(
            "SELECT id, time, status, method, n_inliers, inlier_rmse_m, scale FROM registrations "
            "WHERE camera = ? ORDER BY time DESC, id DESC LIMIT ?",
            (camera, limit),
        ).fetchall()
        return tuple(RegistrationPoint(*r) for r in reversed(rows))

    def snapshot(self, *, recent: int = 50, alarms: int = 200) -> Snapshot:
        """The agent, every camera, the newest ``alarms`` alarms (newest first) and
        each camera's last ``recent`` registrations, all from one read transaction."""
        now = float(self.clock())
        with self._snapshot() as con:
            agent = self._agent(con, now)
            cameras = self._cameras(con, now)
            rows = self._alarms(con, alarms)
            rec = {c.name: self._recent(con, c.name, recent) for c in cameras}
            n_reg = con.execute("SELECT count(*) FROM registrations").fetchone()[0]
            n_cloud = con.execute("SELECT count(*) FROM clouds").fetchone()[0]
        return Snapshot(
            path=str(self.path),
            now=now,
            agent=agent,
            cameras=cameras,
            alarms=rows,
            recent=rec,
            registrations_total=n_reg,
            clouds_total=n_cloud,
        )

    def newest_clouds(
        self, cameras: Sequence[str] | None = None, max_age_s: float | None = None
    ) -> list[StoredCloud]:
        """The newest cloud of an ok registration per camera, in one read transaction.

        ``cameras`` restricts to those names (an unknown name raises :class:`StoreError` naming it and the
        known ones); ``max_age_s`` drops clouds older than that many seconds before now.
        """
        now = float(self.clock())
        with self._snapshot() as con:
            known = [r[0] for r in con.execute("SELECT name FROM cameras ORDER BY name")]
            if cameras:
                unknown = [c for c in cameras if c not in known]
                if unknown:
                    raise StoreError(
                        f"{self.path}: unknown camera(s) {', '.join(map(repr, unknown))}; "
                        f"known: {', '.join(known) or 'none'}"
                    )
            names = list(cameras) if cameras else known
            out: list[StoredCloud] = []
            for name in names:
                row = con.execute(
                    "SELECT c.registration_id, c.camera, c.time, c.point_count, c.data FROM clouds c "
                    "JOIN registrations r ON r.id = c.registration_id "
                    "WHERE c.camera = ? AND r.status = 'ok' ORDER BY c.time DESC, c.registration_id DESC LIMIT 1",
                    (name,),
                ).fetchone()
                if row is None or (max_age_s is not None and now - row["time"] > max_age_s):
                    continue
                try:
                    xyz, rgb = decode_cloud(row["data"], row["point_count"])
                except ValueError as exc:
                    raise StoreError(f"{self.path}: cloud of registration {row['registration_id']}: {exc}") from None
                out.append(StoredCloud(row["registration_id"], row["camera"], row["time"], xyz, rgb))
        return out


def acknowledge_alarm(path: str | Path, alarm_id: int, when: float | None = None) -> bool:
    """Mark one alarm acknowledged: the one write a reader may make.

    Opens a separate, short-lived writer :class:`edgeagent.store.Store` (no integrity check) for this
    single ``UPDATE alarms SET acknowledged`` and closes it at once; a busy daemon is waited for (the
    store's busy timeout). Returns False when there is no such alarm.
    """
    from edgeagent.store.db import Store

    p = Path(path)
    if not p.is_file():
        raise StoreError(_missing_message(p))
    with Store.open(p, integrity_check=False) as store:
        return store.acknowledge_alarm(int(alarm_id), time=time.time() if when is None else float(when))
