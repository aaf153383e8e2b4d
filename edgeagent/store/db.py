"""The writer: every database write of edgeagent goes through :class:`Store` (docs/store.md, "API").

One writer (the daemon) and any number of readers (dashboard, ``status``, ``export``) share one SQLite
file in WAL mode: readers see a consistent snapshot and never block the writer. Each write is one
transaction (``BEGIN IMMEDIATE`` … ``COMMIT``), so a crash (even ``kill -9``) leaves either all of it or
none of it: in particular a cloud BLOB is written in the same transaction as its registration row.

Its reads are the one read API (:class:`edgeagent.store.reader.ReadAPI`) on its own connection; its
records are in :mod:`edgeagent.store.records`. Times are UNIX seconds (UTC, float); coordinates in the
site frame (metres, z up).
"""

from __future__ import annotations

import contextlib
import math
import os
import sqlite3
import threading
import time as _time
import uuid
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np

from edgeagent.errors import StoreError
from edgeagent.geometry import yaw_pitch_roll_deg
from edgeagent.jsonio import dumps
from edgeagent.records import RegistrationResult
from edgeagent.redact import mask_url, redact
from edgeagent.store import retention as _retention
from edgeagent.store.blobs import encode_cloud, encode_sight
from edgeagent.store.reader import ReadAPI, connect_readonly
from edgeagent.store.records import RetentionReport
from edgeagent.store.schema import MIGRATIONS, SCHEMA_VERSION

__all__ = ["Store", "SEVERITIES"]

SEVERITIES = ("info", "warning", "critical")
CAMERA_STATES = ("live", "reconnecting", "down", "disabled")

#: camera_state columns that ``set_camera_state`` accepts as keyword fields.
_STATE_FIELDS = (
    "last_frame_time",
    "fps",
    "frames",
    "rejected_frames",
    "reconnects",
    "reconnects_1h",
    "stalls_1h",
    "quality",
    "last_error",
    "interval_s",
    "achieved_interval_s",
    "ticks",
    "ticks_skipped",
    "skip_reasons",
)

_BUSY_TIMEOUT_MS = 10_000
#: Default bound of the notification outbox (``storage.outbox_max_events``).
OUTBOX_MAX_EVENTS = 10_000


def _opt_float(value: Any) -> float | None:
    if value is None:
        return None
    v = float(value)
    return v if math.isfinite(v) else None


def _opt_int(value: Any) -> int | None:
    return None if value is None else int(value)


def _explain(exc: sqlite3.Error, path: Path, doing: str, busy_timeout_ms: int = _BUSY_TIMEOUT_MS) -> StoreError:
    """Turn a sqlite3 error into a StoreError a user can act on (names the file and the remedy)."""
    name = getattr(exc, "sqlite_errorname", "") or ""
    text = str(exc)
    if name.startswith("SQLITE_FULL") or "disk is full" in text:
        hint = "the disk (or the database's page limit) is full: free space or lower storage.keep_clouds / keep_days"
    elif name.startswith(("SQLITE_BUSY", "SQLITE_LOCKED")) or "locked" in text:
        hint = (
            f"the database is locked by another writer for more than {busy_timeout_ms / 1000:g} s: "
            "is a second edgeagent daemon running on this file?"
        )
    elif name.startswith(("SQLITE_CORRUPT", "SQLITE_NOTADB")) or "malformed" in text or "not a database" in text:
        hint = f"the file is corrupt or not an edgeagent database: move it aside (mv {path} {path}.corrupt) and restart"
    elif name.startswith("SQLITE_READONLY") or "readonly" in text:
        hint = "the database is read-only here: check the file's owner and permissions (or open it with readonly=False)"
    elif name.startswith("SQLITE_CANTOPEN") or "unable to open" in text:
        hint = "cannot open the file: check that its folder exists and is writable by this user"
    elif name.startswith("SQLITE_IOERR") or "I/O error" in text:
        hint = "disk I/O error: check the disk (dmesg) and free space"
    elif name.startswith("SQLITE_CONSTRAINT") or isinstance(exc, sqlite3.IntegrityError):
        hint = "a constraint failed (unknown camera? call upsert_camera first)"
    else:
        hint = "unexpected SQLite error"
    return StoreError(redact(f"{path}: {doing} failed: {text} ({hint})"))


def _is_new(path: Path) -> bool:
    """No database yet: no file, or an empty one with no WAL beside it (an older edgeagent's failed start)."""
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        return True
    return size == 0 and not path.with_name(path.name + "-wal").exists()


def _fsync_dir(folder: Path) -> None:
    """Make a rename in ``folder`` durable (best effort: some file systems cannot fsync a folder)."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _split_sql(script: str) -> list[str]:
    """Split a migration script into statements (so that they can run inside one transaction)."""
    statements: list[str] = []
    buf = ""
    for line in script.splitlines(keepends=True):
        buf += line
        if sqlite3.complete_statement(buf):
            if buf.strip():
                statements.append(buf.strip())
            buf = ""
    if buf.strip().strip(";").strip():
        statements.append(buf.strip())
    return statements


# --------------------------------------------------------------------------------------------- store


class Store(ReadAPI):
    """The edgeagent database: open with :meth:`Store.open`, close with :meth:`close` (or ``with``).

    Thread-safe: one connection guarded by a lock, so the agent's jobs can share one writer.
    Every write raises :class:`~edgeagent.errors.StoreError` naming the file and what to do. The reads
    (``cameras``, ``registrations``, ``alarms``, ``baselines``, ...) are :class:`ReadAPI`'s.
    """

    def __init__(self, conn: sqlite3.Connection, path: Path, readonly: bool):
        self._conn = conn
        self.path = path
        self.readonly = readonly
        self._lock = threading.RLock()
        self._busy_timeout_ms = _BUSY_TIMEOUT_MS
        self._query_conn: sqlite3.Connection | None = None
        #: Outbox rows kept for sinks that are behind; past it the oldest go (counted per sink as dropped).
        self.outbox_max = OUTBOX_MAX_EVENTS

    def _error(self, exc: sqlite3.Error, doing: str) -> StoreError:
        return _explain(exc, self.path, doing, self._busy_timeout_ms)

    # ------------------------------------------------------------------ open / close

    @classmethod
    def open(
        cls,
        path: str | os.PathLike[str],
        readonly: bool = False,
        *,
        integrity_check: bool | None = None,
        busy_timeout_ms: int = _BUSY_TIMEOUT_MS,
    ) -> Store:
        """Open (and for a writer create and migrate) the database at ``path``.

        Writers: WAL, ``synchronous=NORMAL`` (crash-safe for process crashes; a power cut may lose the
        last transactions but never corrupts), foreign keys on, migrations applied, and ``PRAGMA
        integrity_check`` run unless ``integrity_check=False`` (a short-lived writer such as the
        dashboard acknowledging an alarm skips it). Readers (``readonly=True``) need an existing database
        at the current schema version and never write.
        """
        p = Path(path)
        if integrity_check is None:
            integrity_check = not readonly
        if readonly:
            if not p.exists():
                raise StoreError(f"{p}: no database here (has `edgeagent run` started on this site yet?)")
            uri = f"file:{quote(str(p.resolve()))}?mode=ro"
            try:
                conn = sqlite3.connect(uri, uri=True, isolation_level=None, check_same_thread=False, timeout=busy_timeout_ms / 1000)
            except sqlite3.Error as exc:
                raise _explain(exc, p, "opening the database read-only") from None
        else:
            if not p.parent.exists():
                raise StoreError(f"{p}: folder {p.parent} does not exist (create it, or set storage.database)")
            if _is_new(p):
                cls._create(p, busy_timeout_ms)
            try:
                conn = sqlite3.connect(str(p), isolation_level=None, check_same_thread=False, timeout=busy_timeout_ms / 1000)
            except sqlite3.Error as exc:
                raise _explain(exc, p, "opening the database") from None
        store = cls(conn, p, readonly)
        store._busy_timeout_ms = int(busy_timeout_ms)
        try:
            store._setup(busy_timeout_ms, integrity_check)
        except StoreError:
            conn.close()
            raise
        except sqlite3.Error as exc:
            conn.close()
            raise _explain(exc, p, "opening the database") from None
        return store

    @classmethod
    def _create(cls, path: Path, busy_timeout_ms: int) -> None:
        """Build a new database beside ``path`` and move it into place only once it is complete.

        A first start on a full disk (or one killed half-way) must not leave a 0-byte or half-migrated
        file at ``path`` for the next start to pick up: the schema is written to ``.NAME.PID.new``, its
        WAL checkpointed away, and the finished file renamed onto ``path`` (a database that another
        writer finished first is kept). On any failure the temporary files are removed.
        """
        tmp = path.with_name(f".{path.name}.{os.getpid()}.new")
        leftovers = [tmp, tmp.with_name(tmp.name + "-wal"), tmp.with_name(tmp.name + "-shm"), tmp.with_name(tmp.name + "-journal")]
        for f in leftovers:
            f.unlink(missing_ok=True)
        try:
            try:
                conn = sqlite3.connect(str(tmp), isolation_level=None, check_same_thread=False, timeout=busy_timeout_ms / 1000)
            except sqlite3.Error as exc:
                raise _explain(exc, path, "creating the database") from None
            store = cls(conn, path, readonly=False)  # errors name the real path, not the temporary one
            try:
                store._setup(busy_timeout_ms, integrity_check=False)
                busy, _, _ = conn.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchone()
                if busy:
                    raise StoreError(f"{path}: creating the database failed: its WAL could not be checkpointed")
            except sqlite3.Error as exc:
                raise _explain(exc, path, "creating the database") from None
            finally:
                conn.close()
            if tmp.with_name(tmp.name + "-wal").exists():
                # A close that could not checkpoint leaves the WAL: the main file alone is not the database.
                raise StoreError(f"{path}: creating the database failed: its WAL could not be written back (disk full?)")
            try:
                if path.exists():  # an empty leftover (checked by _is_new)
                    os.replace(tmp, path)
                else:
                    with contextlib.suppress(FileExistsError):  # another writer created it meanwhile: keep theirs
                        os.link(tmp, path)
                _fsync_dir(path.parent)
            except OSError as exc:
                raise StoreError(f"{path}: creating the database failed: {exc.strerror} (check the folder's permissions and free space)") from None
        finally:
            for f in leftovers:
                with contextlib.suppress(OSError):
                    f.unlink(missing_ok=True)

    def _setup(self, busy_timeout_ms: int, integrity_check: bool) -> None:
        c = self._conn
        c.execute(f"PRAGMA busy_timeout = {int(busy_timeout_ms)}")
        c.execute("PRAGMA foreign_keys = ON")
        if self.readonly:
            c.execute("PRAGMA query_only = ON")
        else:
            fresh = c.execute("SELECT count(*) FROM sqlite_master").fetchone()[0] == 0
            if fresh:
                # Must precede the first table; lets retention hand freed pages back to the disk.
                c.execute("PRAGMA auto_vacuum = INCREMENTAL")
            mode = c.execute("PRAGMA journal_mode = WAL").fetchone()[0]
            if str(mode).lower() != "wal":
                raise StoreError(f"{self.path}: cannot switch the database to WAL mode (got {mode!r}); is the folder on a network file system?")
            c.execute("PRAGMA synchronous = NORMAL")
            c.execute("PRAGMA journal_size_limit = 67108864")
        if integrity_check:
            rows = [r[0] for r in c.execute("PRAGMA integrity_check").fetchall()]
            if rows != ["ok"]:
                shown = "; ".join(rows[:3])
                raise StoreError(
                    f"{self.path}: integrity check failed ({shown}): move the file aside "
                    f"(mv {self.path} {self.path}.corrupt) and restart; the daemon creates a new database"
                )
        if self.readonly:
            version = self.schema_version()
            if version != SCHEMA_VERSION:
                newer = version > SCHEMA_VERSION
                raise StoreError(
                    f"{self.path}: database schema version {version}, this edgeagent reads {SCHEMA_VERSION}: "
                    + ("upgrade edgeagent" if newer else "start the daemon (`edgeagent run`) once to migrate it")
                )
        else:
            self._migrate()

    def close(self) -> None:
        """Close the connection (a writer checkpoints the WAL first, without waiting for readers)."""
        with self._lock:
            if self._query_conn is not None:
                self._query_conn.close()
                self._query_conn = None
            if not self.readonly:
                with contextlib.suppress(sqlite3.Error):
                    self._conn.execute("PRAGMA wal_checkpoint(PASSIVE)")
            self._conn.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ transactions and migrations

    @contextlib.contextmanager
    def _write(self, doing: str) -> Iterator[sqlite3.Connection]:
        """One write transaction; any SQLite error rolls it back and becomes a StoreError."""
        if self.readonly:
            raise StoreError(f"{self.path}: {doing}: this store was opened read-only")
        with self._lock:
            c = self._conn
            try:
                c.execute("BEGIN IMMEDIATE")
            except sqlite3.Error as exc:
                raise _explain(exc, self.path, doing, self._busy_timeout_ms) from None
            try:
                yield c
                c.execute("COMMIT")
            except BaseException as exc:
                with contextlib.suppress(sqlite3.Error):
                    c.execute("ROLLBACK")
                if isinstance(exc, sqlite3.Error):
                    raise _explain(exc, self.path, doing, self._busy_timeout_ms) from None
                raise

    @contextlib.contextmanager
    def snapshot(self) -> Iterator[Store]:
        """Group reads in one read transaction: every read inside the block sees the same committed state,
        however many transactions the writer commits meanwhile (WAL). Reads only: no writes inside."""
        with self._read_transaction():
            yield self

    def schema_version(self) -> int:
        """The highest migration applied (0 for an empty database)."""
        with self._lock:
            exists = self._conn.execute(
                "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'schema_version'"
            ).fetchone()
            # PRAGMA user_version mirrors it, for databases built straight from MIGRATIONS (test samples).
            user_version = int(self._conn.execute("PRAGMA user_version").fetchone()[0])
            if not exists:
                return user_version
            row = self._conn.execute("SELECT max(version) FROM schema_version").fetchone()
            return max(int(row[0] or 0), user_version)

    def _migrate(self) -> None:
        version = self.schema_version()
        if version > SCHEMA_VERSION:
            raise StoreError(f"{self.path}: database schema version {version} is newer than this edgeagent ({SCHEMA_VERSION}): upgrade edgeagent")
        for number in range(version + 1, SCHEMA_VERSION + 1):
            with self._write(f"applying schema migration {number}") as c:
                c.execute("CREATE TABLE IF NOT EXISTS schema_version (version INTEGER PRIMARY KEY, applied REAL NOT NULL)")
                for statement in _split_sql(MIGRATIONS[number - 1]):
                    c.execute(statement)
                c.execute("INSERT INTO schema_version (version, applied) VALUES (?, ?)", (number, _time.time()))
                c.execute(f"PRAGMA user_version = {number}")

    # ------------------------------------------------------------------ cameras

    def upsert_camera(self, cam: Any) -> None:
        """Insert or update a camera from its :class:`~edgeagent.config.CameraConfig` (URL stored masked)."""
        with self._write(f"saving camera {cam.name!r}") as c:
            c.execute(
                "INSERT INTO cameras (name, url_masked, mount, enabled) VALUES (?, ?, ?, ?) "
                "ON CONFLICT(name) DO UPDATE SET url_masked = excluded.url_masked, mount = excluded.mount, "
                "enabled = excluded.enabled",
                (cam.name, mask_url(cam.url), cam.mount, int(bool(cam.enabled))),
            )

    def set_camera_state(self, name: str, state: str, *, updated: float | None = None, **fields: Any) -> None:
        """Upsert the camera's stream state (``live``, ``reconnecting``, ``down``, ``disabled``).

        ``fields`` are ``camera_state`` columns: last_frame_time, fps, frames, rejected_frames, reconnects,
        reconnects_1h, stalls_1h, quality, last_error (masked before it is stored). Columns not given keep
        their stored value.
        """
        if state not in CAMERA_STATES:
            raise StoreError(f"{self.path}: camera {name!r}: state {state!r} is not one of {', '.join(CAMERA_STATES)}")
        unknown = sorted(set(fields) - set(_STATE_FIELDS))
        if unknown:
            raise StoreError(f"{self.path}: camera_state has no column(s) {', '.join(unknown)} (known: {', '.join(_STATE_FIELDS)})")
        if fields.get("last_error") is not None:
            fields["last_error"] = redact(str(fields["last_error"]))
        cols = ["camera", "state", "updated", *fields]
        values = [name, state, _time.time() if updated is None else float(updated), *fields.values()]
        sets = ", ".join(f"{k} = excluded.{k}" for k in cols[1:])
        with self._write(f"saving the state of camera {name!r}") as c:
            c.execute(
                f"INSERT INTO camera_state ({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))}) "
                f"ON CONFLICT(camera) DO UPDATE SET {sets}",
                values,
            )

    def save_schedule(self, camera: str, state: str, *, interval_s: float, achieved_interval_s: float | None,
                      ticks: int, skipped: dict[str, int]) -> None:
        """Store the scheduler's figures of ``camera`` in its state row (seconds; ``skipped`` by reason)."""
        import json

        self.set_camera_state(camera, state, interval_s=float(interval_s),
                              achieved_interval_s=None if achieved_interval_s is None else float(achieved_interval_s),
                              ticks=int(ticks), ticks_skipped=int(sum(skipped.values())),
                              skip_reasons=json.dumps(dict(sorted(skipped.items()))))

    def save_camera_stats(self, stats: Any) -> None:
        """Store a capture :class:`~edgeagent.capture.health.CameraStats` as the camera's state row."""
        self.set_camera_state(
            stats.camera,
            stats.state,
            updated=stats.updated,
            last_frame_time=stats.last_frame_at,
            fps=float(stats.fps),
            frames=int(stats.frames),
            rejected_frames=int(sum(stats.rejected.values())),
            reconnects=int(stats.reconnects),
            reconnects_1h=int(stats.reconnects_1h),
            stalls_1h=int(stats.stalls_1h),
            quality=stats.quality,
            last_error=stats.last_error or None,
        )

    # ------------------------------------------------------------------ registrations and clouds

    def add_registration(self, camera: str, result: RegistrationResult, time: float | None = None) -> int:
        """Store one :class:`~edgeagent.records.RegistrationResult`; return its id.

        The row and (when the result is ok and has points) its cloud BLOB go in one transaction, so a
        crash leaves both or neither. ``time`` (UNIX s) defaults to now.
        """
        t = _time.time() if time is None else float(time)
        centre, rotation = result.camera_pose()
        ypr: tuple[float | None, ...] = (None, None, None)
        if rotation is not None:
            ypr = yaw_pitch_roll_deg(rotation)
        m = result.world_from_camera
        row = (
            t,
            camera,
            result.survey_image,
            result.method,
            int(bool(result.simulated)),
            result.status,
            redact(result.reason) if result.reason else None,
            _opt_int(result.n_matches),
            _opt_int(result.n_pairs),
            _opt_int(result.n_inliers),
            _opt_float(result.inlier_ratio),
            _opt_float(result.inlier_rmse_m),
            _opt_float(result.scale),
            _opt_float(result.scale_spread),
            None if m is None else dumps(np.asarray(m, dtype=np.float64)),
            *((None, None, None) if centre is None else (float(v) for v in centre)),
            *(None if v is None else float(v) for v in ypr),
            dumps(result.timings_ms or {}),
            redact(dumps(result.extras or {})),
            result.gate,
            redact(result.sim3_verdict) if result.sim3_verdict else None,
        )
        xyz = np.asarray(result.cloud_xyz).reshape(-1, 3)
        with_cloud = result.ok and len(xyz) > 0
        if with_cloud:
            blob = encode_cloud(xyz, result.cloud_rgb, result.cloud_weight)
            sight = encode_sight(result.sight_xyz)
            lo = xyz.min(axis=0).astype(float)
            hi = xyz.max(axis=0).astype(float)
        with self._write(f"saving a registration of camera {camera!r}") as c:
            cur = c.execute(
                "INSERT INTO registrations (time, camera, survey_image, method, simulated, status, reason, "
                "n_matches, n_pairs, n_inliers, inlier_ratio, inlier_rmse_m, scale, scale_spread, "
                "world_from_camera, centre_x, centre_y, centre_z, yaw_deg, pitch_deg, roll_deg, timings_ms, extras, "
                "gate, sim3_verdict) VALUES (" + ", ".join("?" * 25) + ")",
                row,
            )
            rid = int(cur.lastrowid)
            if with_cloud:
                c.execute(
                    "INSERT INTO clouds (registration_id, camera, time, point_count, min_x, min_y, min_z, "
                    "max_x, max_y, max_z, data, sight) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (rid, camera, t, len(xyz), *lo, *hi, blob, sight),
                )
        return rid

    def replace_cloud(self, registration_id: int, xyz: Any, rgb: Any, *, extras: dict[str, Any] | None = None,
                      timings_ms: dict[str, float] | None = None, weight: Any = None, sight: Any = None) -> bool:
        """Make ``xyz`` (N,3 float32, site frame, m) / ``rgb`` (N,3 uint8) / ``weight`` (N,) confidences or None
        the cloud of an ok registration (the daemon's dense cloud, made after the sparse one was stored), with its
        ``sight`` points (M,3) or None (:func:`edgeagent.cloudops.sight_points`), and with it the row's ``extras``
        and ``timings_ms`` when given; one transaction. False when the registration is gone (retention) or
        is not ok; nothing is written then."""
        xyz = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
        if len(xyz) == 0:
            return False
        blob = encode_cloud(xyz, rgb, weight)
        sight_blob = encode_sight(sight)
        lo = xyz.min(axis=0).astype(float)
        hi = xyz.max(axis=0).astype(float)
        with self._write(f"replacing the cloud of registration {registration_id}") as c:
            row = c.execute("SELECT camera, time, status FROM registrations WHERE id = ?", (int(registration_id),)).fetchone()
            if row is None or row[2] != "ok":
                return False
            c.execute("INSERT OR REPLACE INTO clouds (registration_id, camera, time, point_count, min_x, min_y, min_z, "
                      "max_x, max_y, max_z, data, sight) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                      (int(registration_id), row[0], row[1], len(xyz), *lo, *hi, blob, sight_blob))
            if extras is not None:
                c.execute("UPDATE registrations SET extras = ? WHERE id = ?", (redact(dumps(extras)), int(registration_id)))
            if timings_ms is not None:
                c.execute("UPDATE registrations SET timings_ms = ? WHERE id = ?", (dumps(timings_ms), int(registration_id)))
        return True

    def put_thumbnail(self, camera: str, registration_id: int | None, status: str, thumb: Any, *,
                      time: float | None = None) -> None:
        """Make ``thumb`` (a :class:`edgeagent.store.thumbs.ThumbnailImage`) the camera's view, replacing
        the previous one (one row per camera). ``time`` (UNIX s) is the frame's, default now."""
        t = _time.time() if time is None else float(time)
        pts = None if thumb.points is None else dumps([list(p) for p in thumb.points])
        with self._write(f"saving the thumbnail of camera {camera!r}") as c:
            c.execute(
                "INSERT OR REPLACE INTO thumbnails (camera, registration_id, time, status, width, height, jpeg, points) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (camera, registration_id, t, status, int(thumb.width), int(thumb.height), bytes(thumb.jpeg), pts),
            )

    # ------------------------------------------------------------------ agent heartbeat

    def beat(self, pid: int, version: str, config_hash: str | None, site_name: str | None, status: str, *, time: float | None = None) -> None:
        """Record the daemon's heartbeat; ``started`` is reset whenever the pid changes (a new daemon)."""
        t = _time.time() if time is None else float(time)
        with self._write("saving the agent heartbeat") as c:
            c.execute(
                "INSERT INTO agent (id, pid, version, started, last_beat, config_hash, site_name, status) "
                "VALUES (1, ?, ?, ?, ?, ?, ?, ?) ON CONFLICT(id) DO UPDATE SET "
                "started = CASE WHEN agent.pid = excluded.pid THEN agent.started ELSE excluded.started END, "
                "pid = excluded.pid, version = excluded.version, last_beat = excluded.last_beat, "
                "config_hash = excluded.config_hash, site_name = excluded.site_name, status = excluded.status",
                (int(pid), version, t, t, config_hash, site_name, redact(status)),
            )

    # ------------------------------------------------------------------ alarms

    def raise_alarm(
        self,
        kind: str,
        message: str,
        *,
        camera: str | None = None,
        severity: str = "warning",
        time: float | None = None,
    ) -> int:
        """Raise an alarm; if one of this kind is already active for this camera, update its message.

        Returns the alarm id. ``camera`` None means agent-wide (``store_failing``).
        """
        if severity not in SEVERITIES:
            raise StoreError(f"{self.path}: alarm severity {severity!r} is not one of {', '.join(SEVERITIES)}")
        t = _time.time() if time is None else float(time)
        with self._write(f"raising alarm {kind}") as c:
            row = c.execute(
                "SELECT id FROM alarms WHERE cleared IS NULL AND kind = ? AND camera IS ?", (kind, camera)
            ).fetchone()
            if row:
                c.execute("UPDATE alarms SET message = ?, severity = ? WHERE id = ?", (redact(message), severity, row[0]))
                return int(row[0])
            cur = c.execute(
                "INSERT INTO alarms (camera, kind, severity, raised, message) VALUES (?, ?, ?, ?, ?)",
                (camera, kind, severity, t, redact(message)),
            )
            alarm_id = int(cur.lastrowid)
            self._outbox_add(c, alarm_id, "raised", t)
            return alarm_id

    def clear_alarm(self, kind: str, *, camera: str | None = None, time: float | None = None) -> int | None:
        """Clear the active alarm of ``kind`` for ``camera``; return its id, or None if none was active."""
        t = _time.time() if time is None else float(time)
        with self._write(f"clearing alarm {kind}") as c:
            row = c.execute(
                "SELECT id FROM alarms WHERE cleared IS NULL AND kind = ? AND camera IS ?", (kind, camera)
            ).fetchone()
            if not row:
                return None
            c.execute("UPDATE alarms SET cleared = ? WHERE id = ?", (t, row[0]))
            self._outbox_add(c, int(row[0]), "cleared", t)
            return int(row[0])

    def acknowledge_alarm(self, alarm_id: int, *, time: float | None = None) -> bool:
        """Mark an alarm acknowledged (it stays active until its condition clears); False if no such alarm."""
        t = _time.time() if time is None else float(time)
        with self._write(f"acknowledging alarm {alarm_id}") as c:
            cur = c.execute("UPDATE alarms SET acknowledged = ? WHERE id = ? AND acknowledged IS NULL", (t, int(alarm_id)))
            if cur.rowcount:
                self._outbox_add(c, int(alarm_id), "acknowledged", t)
                return True
            return c.execute("SELECT 1 FROM alarms WHERE id = ?", (int(alarm_id),)).fetchone() is not None

    # ------------------------------------------------------------------ notification outbox

    def _outbox_add(self, c: sqlite3.Connection, alarm_id: int, state: str, t: float,
                    extra: dict[str, Any] | None = None) -> None:
        """Queue one alarm transition for the sinks, inside the caller's transaction (so that a crash
        after the commit cannot lose the notification, and a rollback takes it back). Nothing is queued
        while no sink is registered (:meth:`set_sinks`): a sink configured later starts from then anyway."""
        if c.execute("SELECT 1 FROM outbox_sinks LIMIT 1").fetchone() is None:
            return
        camera, kind, severity, message = c.execute(
            "SELECT camera, kind, severity, message FROM alarms WHERE id = ?", (alarm_id,)
        ).fetchone()
        metrics: dict[str, Any] = {}
        if camera is not None:
            reg = c.execute(
                "SELECT status, inlier_rmse_m, n_inliers, inlier_ratio, scale, time FROM registrations "
                "WHERE camera = ? ORDER BY time DESC, id DESC LIMIT 1", (camera,)
            ).fetchone()
            if reg is not None:
                metrics.update(registration_status=reg[0], inlier_rmse_m=reg[1], inliers=reg[2], inlier_ratio=reg[3],
                               scale=reg[4], registration_age_s=round(t - reg[5], 3))
            st = c.execute("SELECT state, last_frame_time FROM camera_state WHERE camera = ?", (camera,)).fetchone()
            if st is not None:
                metrics["stream"] = st[0]
                if st[1] is not None:
                    metrics["frame_age_s"] = round(t - st[1], 3)
        metrics.update(extra or {})
        metrics = {k: v for k, v in metrics.items() if v is not None}
        c.execute(
            "INSERT INTO outbox (event_id, time, alarm_id, camera, kind, state, severity, message, metrics) "
            "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (uuid.uuid4().hex, t, alarm_id, camera, kind, state, severity, message, dumps(metrics)),
        )
        n = c.execute("SELECT count(*) FROM outbox").fetchone()[0]
        excess = n - int(self.outbox_max)
        if excess > 0:
            cut = c.execute("SELECT id FROM outbox ORDER BY id LIMIT 1 OFFSET ?", (excess - 1,)).fetchone()[0]
            # Each sink counts the events it had not had yet; they are gone for it, and it moves past them.
            c.execute("UPDATE outbox_sinks SET dropped = dropped + "
                      "(SELECT count(*) FROM outbox o WHERE o.id <= ? AND o.id > outbox_sinks.last_id), "
                      "last_id = max(last_id, ?)", (cut, cut))
            c.execute("DELETE FROM outbox WHERE id <= ?", (cut,))

    def set_sinks(self, sinks: Sequence[str]) -> None:
        """Make ``sinks`` (``kind:masked URL``) the outbox's readers: a new one starts with the events queued
        from now on; the cursors of sinks no longer configured are removed (their backlog with them)."""
        now = _time.time()
        with self._write("registering the notification sinks") as c:
            newest = c.execute("SELECT coalesce(max(id), 0) FROM outbox").fetchone()[0]
            names = list(dict.fromkeys(sinks))
            c.execute(f"DELETE FROM outbox_sinks WHERE sink NOT IN ({', '.join('?' * len(names))})", names)
            for name in names:
                c.execute("INSERT OR IGNORE INTO outbox_sinks (sink, last_id, updated) VALUES (?, ?, ?)", (name, newest, now))
            self._outbox_prune(c)

    def outbox_mark(self, sink: str, last_id: int, delivered: int = 1) -> None:
        """``sink`` has had every event up to outbox id ``last_id`` (``delivered`` of them sent, the rest
        below its ``min_severity``). Rows every sink has had are deleted."""
        with self._write(f"marking notifications delivered to {sink}") as c:
            c.execute("UPDATE outbox_sinks SET last_id = max(last_id, ?), delivered = delivered + ?, updated = ? WHERE sink = ?",
                      (int(last_id), int(delivered), _time.time(), sink))
            self._outbox_prune(c)

    @staticmethod
    def _outbox_prune(c: sqlite3.Connection) -> None:
        low = c.execute("SELECT min(last_id) FROM outbox_sinks").fetchone()[0]
        if low is not None:
            c.execute("DELETE FROM outbox WHERE id <= ?", (low,))

    # ------------------------------------------------------------------ baselines (pose_drift)

    def set_baseline(self, camera: str, centre: np.ndarray, rotation: np.ndarray, *, n_registrations: int = 1, time: float | None = None) -> None:
        """Set the camera's reference pose: centre (3,) site frame (m), rotation camera -> site (3,3)."""
        t = _time.time() if time is None else float(time)
        c3 = np.asarray(centre, dtype=np.float64).reshape(3)
        r = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
        with self._write(f"saving the baseline of camera {camera!r}") as c:
            c.execute(
                "INSERT INTO baselines (camera, time, centre_x, centre_y, centre_z, camera_rotation, n_registrations) "
                "VALUES (?, ?, ?, ?, ?, ?, ?) ON CONFLICT(camera) DO UPDATE SET time = excluded.time, "
                "centre_x = excluded.centre_x, centre_y = excluded.centre_y, centre_z = excluded.centre_z, "
                "camera_rotation = excluded.camera_rotation, n_registrations = excluded.n_registrations",
                (camera, t, *map(float, c3), dumps(r), int(n_registrations)),
            )

    def reset_baseline(self, camera: str) -> bool:
        """Forget the camera's baseline (after it was moved on purpose); the next ok registrations set a new one."""
        with self._write(f"resetting the baseline of camera {camera!r}") as c:
            return c.execute("DELETE FROM baselines WHERE camera = ?", (camera,)).rowcount > 0

    # ------------------------------------------------------------------ self-calibration

    def save_calibration(self, state: dict[str, Any]) -> None:
        """Replace camera ``state["camera"]``'s self-calibration row with ``state``
        (:meth:`CameraCalibration.todict <edgeagent.registration.self_calibration.CameraCalibration.todict>`)."""
        intr = state.get("intrinsics") or {}
        with self._write(f"saving the calibration of camera {state['camera']!r}") as c:
            c.execute(
                "INSERT INTO calibrations (camera, updated, state, focal_px, k1, k2, rmse_px, data) VALUES (?, ?, ?, ?, ?, ?, ?, ?) "
                "ON CONFLICT(camera) DO UPDATE SET updated = excluded.updated, state = excluded.state, "
                "focal_px = excluded.focal_px, k1 = excluded.k1, k2 = excluded.k2, rmse_px = excluded.rmse_px, data = excluded.data",
                (str(state["camera"]), float(state.get("updated") or _time.time()), str(state["state"]),
                 _opt_float(intr.get("focal_px")), _opt_float(intr.get("k1")), _opt_float(intr.get("k2")),
                 _opt_float(intr.get("rmse_px")), dumps(state)),
            )

    # ------------------------------------------------------------------ retention and maintenance

    def apply_retention(self, keep_clouds: int, keep_days: float, now: float | None = None) -> RetentionReport:
        """Delete what :func:`edgeagent.store.retention.plan_retention` selects, in one transaction.

        Keeps the newest ``keep_clouds`` clouds per camera, registration metrics and cleared alarms for
        ``keep_days`` days (a registration whose cloud is kept stays too). Freed pages go back to the disk
        (incremental vacuum).
        """
        t = _time.time() if now is None else float(now)
        cutoff = _retention.cutoff_time(t, keep_days)
        with self._write("applying retention") as c:
            clouds = c.execute("SELECT registration_id, camera, time FROM clouds").fetchall()
            old_regs = c.execute("SELECT id, time FROM registrations WHERE time < ?", (cutoff,)).fetchall()
            old_alarms = c.execute("SELECT id, cleared FROM alarms WHERE cleared IS NOT NULL AND cleared < ?", (cutoff,)).fetchall()
            plan = _retention.plan_retention(clouds, old_regs, old_alarms, keep_clouds=keep_clouds, keep_days=keep_days, now=t)
            for table, column, ids in (
                ("clouds", "registration_id", plan.cloud_ids),
                ("registrations", "id", plan.registration_ids),
                ("alarms", "id", plan.alarm_ids),
            ):
                for start in range(0, len(ids), 500):
                    chunk = ids[start : start + 500]
                    c.execute(f"DELETE FROM {table} WHERE {column} IN ({', '.join('?' * len(chunk))})", chunk)
        with self._lock, contextlib.suppress(sqlite3.Error):
            # Python's cursor steps this pragma once (one page); sqlite3_exec (executescript) runs it to
            # the end. No transaction is open here, so executescript's implicit COMMIT is harmless.
            self._conn.executescript("PRAGMA incremental_vacuum;")
        return RetentionReport(cutoff, plan.cloud_ids, plan.registration_ids, plan.alarm_ids)

    def checkpoint(self, mode: str = "PASSIVE") -> tuple[int, int, int]:
        """Copy the WAL into the database file (``PASSIVE``, ``FULL``, ``RESTART`` or ``TRUNCATE``).

        ``PASSIVE`` (the default) never waits: the other modes wait up to the busy timeout for readers
        (a dashboard poll) and would hold up the daemon's writes meanwhile. Once a checkpoint is complete
        the next write restarts the WAL from its start and trims it to 64 MiB (``journal_size_limit``).
        Returns SQLite's ``(busy, wal_frames, checkpointed_frames)``; busy = 1 when a reader kept it from
        finishing (it is retried at the next call).
        """
        if mode.upper() not in ("PASSIVE", "FULL", "RESTART", "TRUNCATE"):
            raise StoreError(f"{self.path}: checkpoint mode {mode!r} is not PASSIVE, FULL, RESTART or TRUNCATE")
        if self.readonly:
            raise StoreError(f"{self.path}: checkpoint: this store was opened read-only")
        with self._lock:
            try:
                row = self._conn.execute(f"PRAGMA wal_checkpoint({mode.upper()})").fetchone()
            except sqlite3.Error as exc:
                raise _explain(exc, self.path, "checkpointing the WAL") from None
        return int(row[0]), int(row[1]), int(row[2])

    def set_max_page_count(self, pages: int) -> int:
        """Cap the file at ``pages`` pages on the writer connection; SQLite then fails writes with
        SQLITE_FULL, as on a full disk (how the fault tests run out of space). Returns the cap in force."""
        if self.readonly:
            raise StoreError(f"{self.path}: set_max_page_count: this store was opened read-only")
        with self._lock:
            try:
                return int(self._conn.execute(f"PRAGMA max_page_count = {int(pages)}").fetchone()[0])
            except sqlite3.Error as exc:
                raise self._error(exc, "setting max_page_count") from None

    def query(self, sql: str, params: Sequence[Any] = ()) -> list[dict[str, Any]]:
        """Rows of one statement as dicts (``status``, ``export``, tests), on a read-only connection.

        A writer runs it on a second connection opened ``mode=ro`` with ``PRAGMA query_only``, so no
        statement can change the file: ``DELETE``, ``WITH ... DELETE`` and ``PRAGMA user_version = 5`` all
        fail with :class:`StoreError` and leave the data as they were. Data changes go through the Store
        methods."""
        with self._lock:
            con = self._conn if self.readonly else self._query_connection()
            try:
                cur = con.execute(sql, params)
                cols = [d[0] for d in cur.description or ()]
                return [dict(zip(cols, row, strict=True)) for row in cur.fetchall()]
            except sqlite3.Error as exc:
                if "readonly" in str(exc) or "read-only" in str(exc):
                    raise StoreError(f"{self.path}: query() is read-only ({exc}); writes go through the Store methods") from None
                raise self._error(exc, "query") from None

    def _query_connection(self) -> sqlite3.Connection:
        if self._query_conn is None:
            self._query_conn = connect_readonly(self.path, timeout_s=self._busy_timeout_ms / 1000)
            self._query_conn.execute("PRAGMA foreign_keys = ON")
        return self._query_conn
