"""The one read API of the database: every SELECT edgeagent runs is here, once.

:class:`ReadAPI` holds the queries and turns their rows into the records of
:mod:`edgeagent.store.records`. Two classes share it:

- :class:`edgeagent.store.db.Store`, the daemon's writer, reads through it on its own connection (the
  monitor's alarms and baselines at start, the tests);
- :class:`StoreReader` opens the file with a ``file:...?mode=ro`` URI, so that it can never change it:
  the dashboard, ``edgeagent status``, ``edgeagent export`` and ``edgeagent history`` use it. Its
  :meth:`~StoreReader.snapshot` reads inside one read transaction, so that a poll sees one consistent
  state even while the daemon commits (WAL readers never block the writer and are never blocked by it).

Times are UNIX seconds (UTC); ages are seconds before the ``now`` the caller passes (the dashboard injects
its clock so that its tests are deterministic). Coordinates are in the site frame (metres, z up).

This module imports only the foundation (errors, geometry) and the store's own modules: the dashboard
depends on it and must never pull in the pipeline (checked by ``tests/tui/test_imports.py``).
"""

from __future__ import annotations

import contextlib
import csv
import json
import logging
import os
import sqlite3
import time
from collections.abc import Callable, Iterator, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

import numpy as np

from edgeagent.errors import BadInputError, StoreError
from edgeagent.geometry import pose_deviation, sim3_parts, to_crane_reference
from edgeagent.store.beat import read_beat
from edgeagent.store.blobs import decode_cloud, decode_sight
from edgeagent.store.lock import daemon_holds_lock, lock_path
from edgeagent.store.progress import reason_totals, status_totals
from edgeagent.store.records import (
    AgentInfo,
    Alarm,
    Baseline,
    Camera,
    CameraRow,
    CameraState,
    Cloud,
    MetricSeries,
    OutboxEvent,
    RegistrationPoint,
    RegistrationRow,
    SinkState,
    Snapshot,
    Thumbnail,
)
from edgeagent.timefmt import age as age_text

__all__ = [
    "HEARTBEAT_INTERVAL_S",
    "STALE_AFTER_BEATS",
    "HISTORY_COLUMNS",
    "ReadAPI",
    "StoreReader",
    "connect_readonly",
    "pose_drift",
    "crane_geometry_from_config",
    "read_snapshot",
    "acknowledge_alarm",
    "history_record",
    "write_history_csv",
]

#: The daemon's heartbeat period (seconds): ``edgeagent.daemon.HEARTBEAT_S``, repeated here because the
#: readers must not import the daemon (a test checks that the two agree).
HEARTBEAT_INTERVAL_S = 5.0
#: The agent counts as running while its last beat is younger than this many heartbeat periods.
STALE_AFTER_BEATS = 3.0

#: Health labels of a camera row, worst last; the dashboard colours rows by them.
HEALTH = ("ok", "unknown", "warning", "critical")

#: The tables a database must have for the readers (``baselines`` came in migration 2 and may be missing).
_TABLES = {"cameras", "camera_state", "registrations", "clouds", "alarms", "agent"}

#: The columns of ``edgeagent history`` (one row per registration), in order.
HISTORY_COLUMNS = (
    "id",
    "time_utc",
    "time",
    "camera",
    "status",
    "reason",
    "method",
    "simulated",
    "survey_image",
    "n_matches",
    "n_pairs",
    "n_inliers",
    "inlier_ratio",
    "inlier_rmse_m",
    "scale",
    "scale_spread",
    "gate",
    "sim3_verdict",
    "centre_x",
    "centre_y",
    "centre_z",
    "yaw_deg",
    "pitch_deg",
    "roll_deg",
    "timings_ms",
)


# --------------------------------------------------------------------------------------------- helpers


def _missing_message(path: Path) -> str:
    return f"{path}: database not found: the daemon has not run yet (start it with 'edgeagent run --config ...')"


def connect_readonly(path: Path, *, timeout_s: float = 5.0) -> sqlite3.Connection:
    """A connection that cannot write: ``mode=ro`` URI plus ``PRAGMA query_only``; errors name the file."""
    if not path.is_file():
        raise StoreError(_missing_message(path))
    uri = f"{path.resolve().as_uri()}?mode=ro"
    try:
        con = sqlite3.connect(uri, uri=True, isolation_level=None, timeout=timeout_s, check_same_thread=False)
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


def where(*terms: tuple[str, Any]) -> tuple[str, list[Any]]:
    """``" WHERE a AND b"`` and its parameters from ``(sql, value)`` terms, leaving out those whose value
    is None. A list or tuple value fills a ``{}`` in its sql with one ``?`` per item (``camera IN ({})``)."""
    parts: list[str] = []
    params: list[Any] = []
    for sql, value in terms:
        if value is None:
            continue
        if isinstance(value, list | tuple):
            parts.append(sql.format(", ".join("?" * len(value))))
            params.extend(value)
        else:
            parts.append(sql)
            params.append(value)
    return (" WHERE " + " AND ".join(parts) if parts else ""), params


def _float(v: object) -> float | None:
    # Numbers become Python numbers here, in the reading thread, so a corrupt value fails the read
    # (reported) instead of the formatting in the UI thread.
    return None if v is None else float(v)  # type: ignore[arg-type]


def _int(v: object) -> int | None:
    return None if v is None else int(v)  # type: ignore[arg-type]


def _json(text: str | None, default: Any) -> Any:
    """A JSON column, or ``default`` when it is empty or unreadable."""
    if not text:
        return default
    try:
        return json.loads(text)
    except ValueError:
        return default


def _age(now: float, t: float | None) -> float | None:
    return None if t is None else max(0.0, now - float(t))


def _ago(seconds: float) -> str:
    """``15 s ago``, ``1 h 00 min ago`` (:func:`edgeagent.timefmt.age`, as the dashboard writes it)."""
    return f"{age_text(seconds)} ago"


def _rotation(m: np.ndarray | None) -> np.ndarray | None:
    """The rotation (camera -> site) of a stored 4x4 Sim3, or None without a proper one."""
    if m is None or m.shape != (4, 4) or not np.linalg.det(m[:3, :3]) > 0:
        return None
    return sim3_parts(m)[1]


def _centre(r: RegistrationRow) -> tuple[float, float, float] | None:
    return None if r.centre is None else (float(r.centre[0]), float(r.centre[1]), float(r.centre[2]))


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


def _calibration_fields(d: dict[str, Any] | None) -> dict[str, Any]:
    """The :class:`CameraRow` fields of a stored self-calibration state (``CameraCalibration.todict``)."""
    if not d:
        return {}
    intr = d.get("intrinsics") or {}
    return {"calibration": str(d.get("state")), "calibration_frames": _int(d.get("collected")),
            "calibration_reason": d.get("reason"), "focal_px": _float(intr.get("focal_px")), "k1": _float(intr.get("k1")),
            "k2": _float(intr.get("k2")), "calibration_rmse_px": _float(intr.get("rmse_px")),
            "recent_rmse_px": _float(d.get("recent_rmse_px")),
            "principal_point": ((_float(intr.get("cx")), _float(intr.get("cy")))
                                if intr.get("principal_point") == "fitted" else None)}


def pose_drift(
    mount: str,
    centre: tuple[float, float, float] | None,
    rotation: np.ndarray | None,
    base_centre: tuple[float, float, float] | None,
    base_rotation: np.ndarray | None,
    crane: tuple[float, float, float] | None = None,
) -> tuple[float | None, float | None]:
    """How far a camera pose moved from its baseline: ``(metres, degrees)``, site frame, by the same
    rule as the ``pose_drift`` alarm (:func:`edgeagent.geometry.pose_deviation`).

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


def read_snapshot(cfg: Any, *, clock: Callable[[], float] = time.time) -> Snapshot:
    """One read-only snapshot of ``cfg``'s database as ``status``, ``/api/stats`` and the dashboard
    read it (no recent-registration series); :class:`StoreError` names the path if it is missing."""
    with StoreReader(cfg.database_path, clock=clock, crane_geometry=crane_geometry_from_config(cfg)) as reader:
        return reader.snapshot(recent=0)


def history_record(r: RegistrationRow) -> dict[str, Any]:
    """One registration as a flat row of :data:`HISTORY_COLUMNS` (``time_utc`` ISO-8601 with ``Z``,
    ``time`` UNIX s, distances metres, angles degrees, ``timings_ms`` a dict of stage -> ms)."""
    centre = _centre(r) or (None, None, None)
    return {
        "id": r.id,
        "time_utc": datetime.fromtimestamp(r.time, UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z"),
        "time": r.time,
        "camera": r.camera,
        "status": r.status,
        "reason": r.reason,
        "method": r.method,
        "simulated": r.simulated,
        "survey_image": r.survey_image,
        "n_matches": r.n_matches,
        "n_pairs": r.n_pairs,
        "n_inliers": r.n_inliers,
        "inlier_ratio": r.inlier_ratio,
        "inlier_rmse_m": r.inlier_rmse_m,
        "scale": r.scale,
        "scale_spread": r.scale_spread,
        "gate": r.gate,
        "sim3_verdict": r.sim3_verdict,
        "centre_x": centre[0],
        "centre_y": centre[1],
        "centre_z": centre[2],
        "yaw_deg": r.yaw_deg,
        "pitch_deg": r.pitch_deg,
        "roll_deg": r.roll_deg,
        "timings_ms": dict(r.timings_ms),
    }


def write_history_csv(records: Sequence[dict[str, Any]], out: IO[str]) -> list[str]:
    """Write :func:`history_record` rows as CSV (a header, then one line per registration); return the
    columns. ``timings_ms`` becomes one ``timing_<stage>_ms`` column per stage found in any row, so that
    a spreadsheet can plot each; empty cells are unknown values."""
    stages = sorted({k for r in records for k in r["timings_ms"]})
    columns = [c for c in HISTORY_COLUMNS if c != "timings_ms"] + [f"timing_{s}_ms" for s in stages]
    w = csv.writer(out, lineterminator="\n")
    w.writerow(columns)
    for r in records:
        flat = {**r, **{f"timing_{s}_ms": r["timings_ms"].get(s) for s in stages}}
        w.writerow(["" if flat[c] is None else int(flat[c]) if isinstance(flat[c], bool) else flat[c] for c in columns])
    return columns


# --------------------------------------------------------------------------------------------- the API


class ReadAPI:
    """The queries, shared by the writer (:class:`~edgeagent.store.db.Store`) and :class:`StoreReader`.

    A subclass provides ``path``, ``_conn`` (the connection the rows come from), ``_lock`` (held around
    each read) and :meth:`_error` (how a sqlite3 error becomes a :class:`StoreError`).
    """

    path: Path
    _conn: sqlite3.Connection
    _lock: Any

    def _error(self, exc: sqlite3.Error, doing: str) -> StoreError:
        return StoreError(f"{self.path}: {doing} failed: {exc}")

    def _read(self, sql: str, params: Sequence[Any] = ()) -> list[dict[str, Any]]:
        with self._lock:
            try:
                cur = self._conn.execute(sql, params)
                cols = [d[0] for d in cur.description]
                return [dict(zip(cols, row, strict=True)) for row in cur.fetchall()]
            except sqlite3.Error as exc:
                raise self._error(exc, "reading") from None

    @contextlib.contextmanager
    def _read_transaction(self) -> Iterator[None]:
        """Every read inside sees the same committed state (a deferred BEGIN takes the WAL snapshot at the
        first SELECT and keeps it until COMMIT), however many transactions the writer commits meanwhile."""
        with self._lock:
            try:
                self._conn.execute("BEGIN DEFERRED")
            except sqlite3.Error as exc:
                raise self._error(exc, "starting a read snapshot") from None
            try:
                yield
            finally:
                with contextlib.suppress(sqlite3.Error):
                    self._conn.execute("COMMIT")

    def tables(self) -> set[str]:
        """The names of the database's tables."""
        return {r["name"] for r in self._read("SELECT name FROM sqlite_master WHERE type = 'table'")}

    # ------------------------------------------------------------------ cameras

    def cameras(self) -> list[Camera]:
        """Every camera, by name."""
        rows = self._read("SELECT name, url_masked, mount, enabled FROM cameras ORDER BY name")
        return [Camera(r["name"], r["url_masked"], r["mount"], bool(r["enabled"])) for r in rows]

    def camera_states(self) -> dict[str, CameraState]:
        """The stream state of every camera that has reported one, by camera name."""
        rows = self._read("SELECT * FROM camera_state ORDER BY camera")
        return {r["camera"]: CameraState(**r) for r in rows}

    # ------------------------------------------------------------------ registrations

    _REG_SELECT = (
        "SELECT r.*, EXISTS (SELECT 1 FROM clouds c WHERE c.registration_id = r.id) AS has_cloud "
        "FROM registrations r"
    )

    @staticmethod
    def _registration(r: dict[str, Any]) -> RegistrationRow:
        m = _json(r["world_from_camera"], None)
        centre = None if r["centre_x"] is None else np.array([_float(r[k]) for k in ("centre_x", "centre_y", "centre_z")])
        timings = _json(r["timings_ms"], {})
        extras = _json(r["extras"], {})
        return RegistrationRow(
            id=r["id"],
            time=float(r["time"]),
            camera=r["camera"],
            survey_image=r["survey_image"],
            method=r["method"],
            simulated=bool(r["simulated"]),
            status=r["status"],
            reason=r["reason"],
            n_matches=_int(r["n_matches"]),
            n_pairs=_int(r["n_pairs"]),
            n_inliers=_int(r["n_inliers"]),
            inlier_ratio=_float(r["inlier_ratio"]),
            inlier_rmse_m=_float(r["inlier_rmse_m"]),
            scale=_float(r["scale"]),
            scale_spread=_float(r["scale_spread"]),
            world_from_camera=None if m is None else np.array(m, dtype=np.float64),
            centre=centre,
            yaw_deg=_float(r["yaw_deg"]),
            pitch_deg=_float(r["pitch_deg"]),
            roll_deg=_float(r["roll_deg"]),
            timings_ms=timings if isinstance(timings, dict) else {},
            extras=extras if isinstance(extras, dict) else {},
            has_cloud=bool(r["has_cloud"]),
            gate=r.get("gate"),
            sim3_verdict=r.get("sim3_verdict"),
        )

    def registrations(
        self,
        camera: str | Sequence[str] | None = None,
        *,
        status: str | None = None,
        since: float | None = None,
        until: float | None = None,
        n: int | None = None,
        oldest_first: bool = False,
    ) -> list[RegistrationRow]:
        """Registrations of one camera (or of a list, or all), with ``status``, within ``[since, until]``
        (UNIX s): the newest ``n`` (all when None), newest first unless ``oldest_first``."""
        cams = None if camera is None else ([camera] if isinstance(camera, str) else list(camera))
        sql_where, params = where(
            ("r.camera IN ({})", cams),
            ("r.status = ?", status),
            ("r.time >= ?", None if since is None else float(since)),
            ("r.time <= ?", None if until is None else float(until)),
        )
        order = " ORDER BY r.time, r.id" if oldest_first else " ORDER BY r.time DESC, r.id DESC"
        limit = "" if n is None else " LIMIT ?"
        rows = self._read(self._REG_SELECT + sql_where + order + limit, params if n is None else [*params, int(n)])
        return [self._registration(r) for r in rows]

    def recent_registrations(self, camera: str | None = None, n: int = 50, *, since: float | None = None) -> list[RegistrationRow]:
        """The newest ``n`` registrations (of ``camera``, or of all cameras), newest first."""
        return self.registrations(camera, since=since, n=n)

    def registration(self, registration_id: int) -> RegistrationRow | None:
        """One registration by id, or None."""
        rows = self._read(self._REG_SELECT + " WHERE r.id = ?", [int(registration_id)])
        return self._registration(rows[0]) if rows else None

    def history(
        self, cameras: Sequence[str] | None = None, since: float | None = None, until: float | None = None
    ) -> list[dict[str, Any]]:
        """The registration metrics for spreadsheets: one :func:`history_record` per registration, oldest
        first, of ``cameras`` (all when None or empty; an unknown name is a :class:`BadInputError` naming
        it and the known ones), within ``[since, until]`` (UNIX s)."""
        if cameras:
            self._check_cameras(cameras)
        rows = self.registrations(list(cameras) if cameras else None, since=since, until=until, oldest_first=True)
        return [history_record(r) for r in rows]

    def _check_cameras(self, cameras: Sequence[str], error: type[StoreError] | type[BadInputError] = BadInputError) -> list[str]:
        known = [c.name for c in self.cameras()]
        unknown = [c for c in cameras if c not in known]
        if unknown:
            raise error(f"{self.path}: unknown camera(s) {', '.join(map(repr, unknown))}; known: {', '.join(known) or 'none'}")
        return known

    # ------------------------------------------------------------------ clouds

    _CLOUD_SELECT = (
        "SELECT c.registration_id, c.camera, c.time, c.point_count, c.data, c.sight FROM clouds c "
        "JOIN registrations r ON r.id = c.registration_id"
    )

    def _cloud(self, r: dict[str, Any]) -> Cloud:
        try:
            xyz, rgb, weight = decode_cloud(r["data"], r["point_count"])
        except ValueError as exc:
            raise StoreError(f"{self.path}: cloud of registration {r['registration_id']}: {exc}") from None
        try:
            sight = decode_sight(r["sight"])
        except ValueError as exc:  # only depth for the site model: the cloud itself is whole, so read on
            logging.getLogger(__name__).warning("%s: sight points of registration %s left out: %s", self.path,
                                                r["registration_id"], exc)
            sight = None
        return Cloud(r["registration_id"], r["camera"], r["time"], xyz, rgb, weight, sight)

    def _clouds(
        self,
        *,
        registration_id: int | None = None,
        camera: str | None = None,
        ok: bool = False,
        since: float | None = None,
        until: float | None = None,
        newest: bool = False,
    ) -> list[Cloud]:
        sql_where, params = where(
            ("c.registration_id = ?", registration_id),
            ("c.camera = ?", camera),
            ("r.status = ?", "ok" if ok else None),
            ("c.time >= ?", None if since is None else float(since)),
            ("c.time <= ?", None if until is None else float(until)),
        )
        order = " ORDER BY c.time DESC, c.registration_id DESC LIMIT 1" if newest else " ORDER BY c.time, c.registration_id"
        return [self._cloud(r) for r in self._read(self._CLOUD_SELECT + sql_where + order, params)]

    def cloud(self, registration_id: int) -> Cloud | None:
        """The cloud of a registration, or None if it has none (not ok, or removed by retention)."""
        found = self._clouds(registration_id=int(registration_id))
        return found[0] if found else None

    def latest_cloud(self, camera: str) -> Cloud | None:
        """The newest stored cloud of ``camera``, or None."""
        found = self._clouds(camera=camera, newest=True)
        return found[0] if found else None

    def clouds(self, camera: str | None = None, since: float | None = None, until: float | None = None) -> list[Cloud]:
        """Stored clouds (optionally of one camera, within ``[since, until]`` UNIX s), oldest first."""
        return self._clouds(camera=camera, since=since, until=until)

    def newest_clouds(self, cameras: Sequence[str] | None = None, max_age_s: float | None = None, *, now: float | None = None) -> list[Cloud]:
        """The newest cloud of an ok registration per camera, by camera name, in one read transaction.

        ``cameras`` restricts to those names (an unknown name raises :class:`StoreError` naming it and the
        known ones); ``max_age_s`` drops clouds older than that many seconds before ``now`` (default: the
        clock).
        """
        t = time.time() if now is None else float(now)
        with self._read_transaction():
            known = self._check_cameras(cameras or (), StoreError)
            out: list[Cloud] = []
            for name in list(cameras) if cameras else known:
                found = self._clouds(camera=name, ok=True, newest=True)
                if found and (max_age_s is None or t - found[0].time <= max_age_s):
                    out.append(found[0])
        return out

    # ------------------------------------------------------------------ agent, alarms, baselines

    def agent(self) -> dict[str, Any] | None:
        """The heartbeat row (pid, version, started, last_beat, config_hash, site_name, status) or None."""
        rows = self._read("SELECT pid, version, started, last_beat, config_hash, site_name, status FROM agent WHERE id = 1")
        return rows[0] if rows else None

    def active_alarms(self, camera: str | None = None) -> list[Alarm]:
        """Alarms not cleared yet (of one camera, or all, agent-wide included), newest first."""
        sql_where, params = where(("camera = ?", camera))
        sql = "SELECT * FROM alarms" + (sql_where + " AND" if sql_where else " WHERE") + " cleared IS NULL"
        return [Alarm(**r) for r in self._read(sql + " ORDER BY raised DESC, id DESC", params)]

    def alarms(self, n: int = 100, *, since: float | None = None) -> list[Alarm]:
        """The newest ``n`` alarms, active or not, newest first."""
        sql_where, params = where(("raised >= ?", None if since is None else float(since)))
        rows = self._read("SELECT * FROM alarms" + sql_where + " ORDER BY raised DESC, id DESC LIMIT ?", [*params, int(n)])
        return [Alarm(**r) for r in rows]

    def baselines(self) -> dict[str, Baseline]:
        """Every stored baseline, by camera name (none in a schema-1 database, which has no such table).

        An unreadable rotation reads as None (the dashboard then shows distance drift only)."""
        if "baselines" not in self.tables():
            return {}
        out = {}
        for r in self._read("SELECT * FROM baselines"):
            rot = _json(r["camera_rotation"], None)
            try:
                rotation = None if rot is None else np.asarray(rot, dtype=np.float64).reshape(3, 3)
            except (ValueError, TypeError):
                rotation = None
            out[r["camera"]] = Baseline(
                r["camera"],
                r["time"],
                np.array([_float(r["centre_x"]), _float(r["centre_y"]), _float(r["centre_z"])]),
                rotation,  # type: ignore[arg-type]
                r["n_registrations"],
            )
        return out

    def calibrations(self) -> dict[str, dict[str, Any]]:
        """Every camera's stored self-calibration state (``CameraCalibration.todict``), by camera name (none
        before schema 8). A row whose JSON does not parse reads as its columns alone."""
        if "calibrations" not in self.tables():
            return {}
        out: dict[str, dict[str, Any]] = {}
        for r in self._read("SELECT * FROM calibrations"):
            d = _json(r["data"], None)
            if not isinstance(d, dict):
                d = {"camera": r["camera"], "state": r["state"], "updated": r["updated"], "intrinsics": None}
            out[r["camera"]] = d
        return out

    def drift_reference(self, camera: str, baseline: Baseline | None = None) -> tuple[tuple[float, float, float] | None, np.ndarray | None]:
        """The pose drift is measured from: the monitor's baseline (``baseline``, or the stored one), else
        the camera's first ok registration still kept. ``(centre m, rotation camera -> site)``, site frame."""
        if baseline is None:
            baseline = self.baselines().get(camera)
        if baseline is not None:
            return tuple(float(v) for v in baseline.centre), baseline.rotation  # type: ignore[return-value]
        return self._first_ok_pose(camera)

    def _first_ok_pose(self, camera: str) -> tuple[tuple[float, float, float] | None, np.ndarray | None]:
        first_ok = next(iter(self.registrations(camera, status="ok", n=1, oldest_first=True)), None)
        if first_ok is None:
            return None, None
        return _centre(first_ok), _rotation(first_ok.world_from_camera)

    # ------------------------------------------------------------------ the dashboard's plots and views

    def metric_series(self, camera: str, since: float, until: float, *, max_points: int = 600,
                      crane: tuple[float, float, float] | None = None) -> MetricSeries:
        """``camera``'s registrations in ``[since, until]`` (UNIX s) as at most ``max_points`` buckets
        (:class:`MetricSeries`: worst RMSE and inlier count per bucket, drift of its newest ok one).
        ``crane`` is the camera's ``(mast_x, mast_y, jib_radius_m)`` (see :func:`pose_drift`)."""
        since, until = float(since), float(until)
        bucket = max(1.0, (until - since) / max(1, int(max_points)))
        with self._read_transaction():
            mount = next((c.mount for c in self.cameras() if c.name == camera), "fixed")
            rows = self._read(
                "SELECT CAST((time - ?) / ? AS INTEGER) AS b, max(time) AS t, count(*) AS n, "
                "sum(status = 'ok') AS n_ok, max(inlier_rmse_m) AS rmse, min(n_inliers) AS inliers, "
                "max(CASE WHEN status = 'ok' THEN id END) AS ok_id "
                "FROM registrations WHERE camera = ? AND time >= ? AND time <= ? GROUP BY b ORDER BY b",
                [since, bucket, camera, since, until],
            )
            ids = [int(r["ok_id"]) for r in rows if r["ok_id"] is not None]
            poses: dict[int, tuple[Any, Any]] = {}
            for start in range(0, len(ids), 500):
                chunk = ids[start : start + 500]
                for r in self._read(
                    f"SELECT id, centre_x, centre_y, centre_z, world_from_camera FROM registrations WHERE id IN ({', '.join('?' * len(chunk))})",
                    chunk,
                ):
                    c = None if r["centre_x"] is None else (_float(r["centre_x"]), _float(r["centre_y"]), _float(r["centre_z"]))
                    m = _json(r["world_from_camera"], None)
                    poses[int(r["id"])] = (c, _rotation(None if m is None else np.asarray(m, np.float64)))
            base_c, base_r = self.drift_reference(camera)
        dm: list[float | None] = []
        dd: list[float | None] = []
        for r in rows:
            pose = poses.get(int(r["ok_id"])) if r["ok_id"] is not None else None
            d = (None, None) if pose is None else pose_drift(mount, pose[0], pose[1], base_c, base_r, crane)
            dm.append(d[0])
            dd.append(d[1])
        return MetricSeries(
            camera=camera, mount=mount, since=since, until=until, bucket_s=bucket,
            time=tuple(float(r["t"]) for r in rows),
            n=tuple(int(r["n"]) for r in rows),
            n_ok=tuple(int(r["n_ok"] or 0) for r in rows),
            rmse_m=tuple(_float(r["rmse"]) for r in rows),
            inliers=tuple(_int(r["inliers"]) for r in rows),
            drift_m=tuple(dm),
            drift_deg=tuple(dd),
        )

    def registrations_per_hour(self, since: float, until: float) -> dict[str, dict[float, int]]:
        """Registrations of every camera in ``[since, until]`` (UNIX s), counted per UTC hour and status:
        ``{status: {hour start (UNIX s): count}}``, hours without any left out."""
        rows = self._read(
            "SELECT CAST(time / 3600 AS INTEGER) AS h, status, count(*) AS n FROM registrations "
            "WHERE time >= ? AND time <= ? GROUP BY h, status ORDER BY h",
            [float(since), float(until)],
        )
        out: dict[str, dict[float, int]] = {}
        for r in rows:
            out.setdefault(r["status"], {})[float(r["h"]) * 3600.0] = int(r["n"])
        return out

    def thumbnail(self, camera: str) -> Thumbnail | None:
        """The camera's stored view (its last processed frame), or None (none yet, or a database from
        before the ``thumbnails`` table)."""
        if "thumbnails" not in self.tables():
            return None
        rows = self._read("SELECT * FROM thumbnails WHERE camera = ?", [camera])
        if not rows:
            return None
        r = rows[0]
        pts = _json(r["points"], None)
        try:
            points = None if pts is None else tuple((float(p[0]), float(p[1])) for p in pts)
        except (TypeError, ValueError, IndexError):
            points = None
        return Thumbnail(r["camera"], _int(r["registration_id"]), float(r["time"]), r["status"], int(r["width"]),
                         int(r["height"]), bytes(r["jpeg"]), points)

    def cleared_alarms(self, since: float, n: int = 500) -> list[Alarm]:
        """Alarms cleared at or after ``since`` (UNIX s), the most recently cleared first."""
        rows = self._read("SELECT * FROM alarms WHERE cleared IS NOT NULL AND cleared >= ? ORDER BY cleared DESC, id DESC LIMIT ?",
                          [float(since), int(n)])
        return [Alarm(**r) for r in rows]

    def alarm_metrics(self, alarm: Alarm) -> dict[str, dict[str, Any]]:
        """The camera's figures when ``alarm`` was raised and (if it was) cleared: ``{"raised": {...},
        "cleared": {...}}``. Each comes from the notification outbox's event of that transition when it is
        still kept (``source: "outbox"``), else from the camera's last registration at that time
        (``source: "registrations"``); empty when neither is known (agent-wide alarms)."""
        out: dict[str, dict[str, Any]] = {}
        moments = [("raised", alarm.raised)] + ([("cleared", alarm.cleared)] if alarm.cleared is not None else [])
        with self._read_transaction():
            events = {}
            if "outbox" in self.tables():
                for r in self._read("SELECT state, time, metrics FROM outbox WHERE alarm_id = ? ORDER BY id", [alarm.id]):
                    events.setdefault(r["state"], r)
            for state, t in moments:
                if state in events:
                    m = _json(events[state]["metrics"], {})
                    out[state] = {"time": float(events[state]["time"]), "source": "outbox", **(m if isinstance(m, dict) else {})}
                    continue
                if alarm.camera is None:
                    out[state] = {"time": t}
                    continue
                reg = next(iter(self.registrations(alarm.camera, until=t, n=1)), None)
                if reg is None:
                    out[state] = {"time": t}
                    continue
                out[state] = {"time": t, "source": "registrations", "registration_status": reg.status,
                              "inlier_rmse_m": reg.inlier_rmse_m, "inliers": reg.n_inliers, "inlier_ratio": reg.inlier_ratio,
                              "scale": reg.scale, "registration_age_s": round(t - reg.time, 3)}
                base_c, base_r = self.drift_reference(alarm.camera)
                mount = next((c.mount for c in self.cameras() if c.name == alarm.camera), "fixed")
                last_ok = next(iter(self.registrations(alarm.camera, status="ok", until=t, n=1)), None)
                if last_ok is not None:
                    dm, dd = pose_drift(mount, _centre(last_ok), _rotation(last_ok.world_from_camera), base_c, base_r)
                    out[state].update(drift_m=dm, drift_deg=dd)
        return out

    # ------------------------------------------------------------------ notification outbox

    def outbox_pending(self, sink: str, limit: int = 100) -> list[OutboxEvent]:
        """The events ``sink`` has not had yet, oldest first (none before its cursor exists)."""
        if "outbox" not in self.tables():
            return []
        rows = self._read(
            "SELECT o.* FROM outbox o JOIN outbox_sinks s ON s.sink = ? WHERE o.id > s.last_id ORDER BY o.id LIMIT ?",
            (sink, int(limit)),
        )
        return [
            OutboxEvent(r["id"], r["event_id"], r["time"], r["alarm_id"], r["camera"], r["kind"], r["state"],
                        r["severity"], r["message"], _json(r["metrics"], {}))
            for r in rows
        ]

    def outbox_sinks(self) -> dict[str, SinkState]:
        """Every registered sink's cursor and backlog, by sink name (``kind:masked URL``)."""
        if "outbox_sinks" not in self.tables():
            return {}
        rows = self._read(
            "SELECT s.*, (SELECT count(*) FROM outbox o WHERE o.id > s.last_id) AS pending FROM outbox_sinks s ORDER BY s.sink"
        )
        return {r["sink"]: SinkState(r["sink"], r["last_id"], r["delivered"], r["dropped"], r["pending"], r["updated"]) for r in rows}

    # ------------------------------------------------------------------ whole-file

    def counts(self) -> dict[str, int]:
        """Row counts of the main tables."""
        return {
            t: int(self._read(f"SELECT count(*) AS n FROM {t}")[0]["n"])
            for t in ("cameras", "registrations", "clouds", "alarms")
        }

    def integrity_check(self) -> list[str]:
        """``PRAGMA integrity_check`` rows: ``["ok"]`` when the file is sound."""
        return [r["integrity_check"] for r in self._read("PRAGMA integrity_check")]


class StoreReader(ReadAPI):
    """A read-only connection to the daemon's database (the dashboard, ``status``, ``export``, ``history``).

    ``crane_geometry`` maps crane cameras to ``(mast_x, mast_y, jib_radius_m)`` (site frame, from the
    config): their drift is then the deviation from the slewing circle, as the ``pose_drift`` alarm
    counts it (:func:`crane_geometry_from_config` builds it). ``clock`` gives ``now`` (UNIX s).

    Not thread-safe: use one reader per thread, or call it from one worker at a time (the dashboard's poll
    worker is ``exclusive``).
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
        self._lock = contextlib.nullcontext()
        self._conn = connect_readonly(self.path)
        tables = self.tables()
        missing = _TABLES - tables
        if missing:
            self._conn.close()
            raise StoreError(
                f"{self.path}: not an edgeagent database (missing tables: {', '.join(sorted(missing))}); "
                "the daemon creates it on its first start"
            )

    def _error(self, exc: sqlite3.Error, doing: str) -> StoreError:
        return StoreError(f"{self.path}: read failed: {exc}")

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> StoreReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def query(self, sql: str, params: Sequence[Any] = ()) -> list[dict[str, Any]]:
        """Rows of any statement as dicts; the connection is read-only, so a write fails with StoreError."""
        return self._read(sql, params)

    def newest_clouds(self, cameras: Sequence[str] | None = None, max_age_s: float | None = None, *, now: float | None = None) -> list[Cloud]:
        """:meth:`ReadAPI.newest_clouds`, ages counted from this reader's clock."""
        return super().newest_clouds(cameras, max_age_s, now=float(self.clock()) if now is None else now)

    # ------------------------------------------------------------------ the snapshot

    def _agent_info(self, now: float) -> AgentInfo:
        """The daemon from the ``agent`` row and ``<database>.beat`` (whichever beat is fresher: the file
        keeps beating when the database cannot be written), checked against the instance lock."""
        row = self.agent()
        beat = read_beat(self.path)
        holds = daemon_holds_lock(self.path)  # None: cannot tell (no lock file)
        if row is None and beat is None:
            return AgentInfo(running=False, summary="not running: no heartbeat recorded (the daemon has not run yet)")
        if beat is not None and (row is None or float(beat["beat"]) > float(row["last_beat"])):
            src = {"pid": beat.get("pid"), "version": beat.get("version"), "started": beat.get("started"),
                   "last_beat": float(beat["beat"]), "site_name": beat.get("site_name"), "status": beat.get("status"),
                   "config_hash": None if row is None else row["config_hash"]}
        else:
            src = dict(row)
        age = _age(now, src["last_beat"])
        fresh = age is not None and age < self.stale_after_s
        running = fresh and holds is not False
        failing_since = store_error = None
        if running and beat is not None and _age(now, beat["beat"]) < self.stale_after_s:
            failing_since = beat.get("store_failing_since")
            store_error = beat.get("store_error")
        if running and failing_since is not None:
            when = time.strftime("%Y-%m-%d %H:%M:%SZ", time.gmtime(float(failing_since)))
            summary = f"running, store failing since {when} ({store_error or 'unknown error'})"
        elif running:
            summary = f"running (pid {src['pid']}, last heartbeat {_ago(age)})"
        elif fresh:  # a fresh beat but the lock is free: the daemon died (or stopped) moments ago
            summary = f"not running: no daemon holds {lock_path(self.path)} (last heartbeat {_ago(age)}, pid {src['pid']})"
        else:
            summary = f"not running: last heartbeat {_ago(age)} (pid {src['pid']})"
        return AgentInfo(
            running=running,
            summary=summary,
            pid=src["pid"],
            version=src["version"],
            started=src["started"],
            last_beat=src["last_beat"],
            beat_age_s=age,
            uptime_s=_age(now, src["started"]) if running else None,
            site_name=src["site_name"],
            status=src["status"],
            config_hash=src["config_hash"],
            store_failing_since=failing_since,
            store_error=store_error,
        )

    def _camera_row(self, cam: Camera, state: CameraState | None, baseline: Baseline | None, now: float,
                    calibration: dict[str, Any] | None = None) -> CameraRow:
        last = next(iter(self.registrations(cam.name, n=1)), None)
        last_ok = next(iter(self.registrations(cam.name, status="ok", n=1)), None)
        severities = [a.severity for a in self.active_alarms(cam.name)]
        if baseline is not None:
            base_c: tuple[float, float, float] | None = tuple(float(v) for v in baseline.centre)  # type: ignore[assignment]
            base_r = baseline.rotation
        else:  # without the monitor's baseline, the first ok registration still kept
            base_c, base_r = self._first_ok_pose(cam.name) if last_ok is not None else (None, None)
        drift_m = drift_deg = None
        if last_ok is not None:
            drift_m, drift_deg = pose_drift(
                cam.mount, _centre(last_ok), _rotation(last_ok.world_from_camera), base_c, base_r,
                self.crane_geometry.get(cam.name),
            )
        kw: dict[str, object] = {}
        if last is not None:
            ypr = None if last.yaw_deg is None else (last.yaw_deg, last.pitch_deg, last.roll_deg)
            kw = dict(
                reg_id=last.id,
                reg_age_s=_age(now, last.time),
                reg_status=last.status,
                reg_method=last.method,
                reg_reason=last.reason or None,
                survey_image=last.survey_image,
                simulated=last.simulated,
                n_matches=last.n_matches,
                n_pairs=last.n_pairs,
                n_inliers=last.n_inliers,
                inlier_ratio=last.inlier_ratio,
                inlier_rmse_m=last.inlier_rmse_m,
                scale=last.scale,
                scale_spread=last.scale_spread,
                centre=_centre(last),
                yaw_pitch_roll_deg=ypr,
                timings_ms=last.timings_ms,
            )
        newest = self._read("SELECT point_count FROM clouds WHERE camera = ? ORDER BY time DESC LIMIT 1", [cam.name])
        times = [float(r["time"]) for r in self._read(
            "SELECT time FROM registrations WHERE camera = ? ORDER BY time DESC LIMIT 6", [cam.name])]
        spacing = float(np.median(np.diff(times[::-1]))) if len(times) >= 2 else None
        return CameraRow(
            name=cam.name,
            mount=cam.mount,
            enabled=cam.enabled,
            cloud_points=int(newest[0]["point_count"]) if newest else None,
            reg_spacing_s=spacing,
            state=None if state is None else state.state,
            state_age_s=None if state is None else _age(now, state.updated),
            fps=None if state is None else _float(state.fps),
            last_frame_age_s=None if state is None else _age(now, state.last_frame_time),
            frames=0 if state is None else state.frames or 0,
            reconnects=0 if state is None else state.reconnects or 0,
            quality=None if state is None else state.quality,
            last_error=None if state is None else state.last_error,
            interval_s=None if state is None else _float(state.interval_s),
            achieved_interval_s=None if state is None else _float(state.achieved_interval_s),
            ticks=0 if state is None else state.ticks or 0,
            ticks_skipped=0 if state is None else state.ticks_skipped or 0,
            skip_reasons={} if state is None else _json(state.skip_reasons, {}),
            drift_m=drift_m,
            drift_deg=drift_deg,
            active_alarms=len(severities),
            health=_health(None if state is None else state.state, None if last is None else last.status, severities, cam.enabled),
            **_calibration_fields(calibration),
            **kw,  # type: ignore[arg-type]
        )

    def snapshot(self, *, recent: int = 50, alarms: int = 200) -> Snapshot:
        """The agent, every camera, the newest ``alarms`` alarms (newest first) and each camera's last
        ``recent`` registrations (oldest first), all from one read transaction."""
        now = float(self.clock())
        with self._read_transaction():
            agent = self._agent_info(now)
            states = self.camera_states()
            baselines = self.baselines()
            calibrations = self.calibrations()
            cameras = tuple(
                self._camera_row(c, states.get(c.name), baselines.get(c.name), now, calibrations.get(c.name))
                for c in self.cameras()
            )
            rows = tuple(self.alarms(alarms))
            rec = {
                c.name: tuple(
                    RegistrationPoint(r.id, r.time, r.status, r.method, r.n_inliers, r.inlier_rmse_m, r.scale)
                    for r in reversed(self.registrations(c.name, n=recent))
                )
                for c in cameras
            }
            counts = self.counts()
            totals = status_totals(self)
            reasons = reason_totals(self)
        return Snapshot(
            path=str(self.path),
            now=now,
            agent=agent,
            cameras=cameras,
            alarms=rows,
            recent=rec,
            registrations_total=counts["registrations"],
            clouds_total=counts["clouds"],
            progress=totals if any(totals.values()) else None,
            progress_reasons=reasons if any(totals.values()) else None,
        )


def acknowledge_alarm(path: str | Path, alarm_id: int, when: float | None = None) -> bool:
    """Mark one alarm acknowledged: the one write a reader may make.

    Opens a separate, short-lived writer :class:`edgeagent.store.db.Store` (no integrity check) for this
    single ``UPDATE alarms SET acknowledged`` and closes it at once; a busy daemon is waited for (the
    store's busy timeout). Returns False when there is no such alarm.
    """
    from edgeagent.store.db import Store  # db imports this module

    p = Path(path)
    if not p.is_file():
        raise StoreError(_missing_message(p))
    with Store.open(p, integrity_check=False) as store:
        return store.acknowledge_alarm(int(alarm_id), time=time.time() if when is None else float(when))
