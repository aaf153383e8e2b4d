"""The site model's row in the database (table ``sitemodel``): written whole in one transaction, read back.

The store only moves the bytes; :mod:`edgeagent.sitemodel.model` encodes and decodes them (the store never
imports the site model).
"""

from __future__ import annotations

import json
import sqlite3
import time as _time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from edgeagent.errors import StoreError
from edgeagent.store.records import SiteChangeRow

__all__ = ["save_site_model", "load_site_model", "clear_site_model", "set_aside_site_model", "save_change_regions",
           "load_change_regions",
           "SITE_CHANGED", "SITEMODEL_SET_ASIDE", "KEEP_INACTIVE_S"]

#: The alarm kind (and outbox event kind) of a change region that reached ``sitemodel.notify_min_m3``.
SITE_CHANGED = "site_changed"
#: The agent-wide warning alarm raised when the daemon set an unreadable stored site model aside; it stays
#: active until ``edgeagent changes --reset`` (docs/sitemodel.md).
SITEMODEL_SET_ASIDE = "sitemodel_set_aside"
#: Seconds a region the daemon no longer finds keeps its row (and its id: one that comes back within this
#: time is the same region, not notified again).
KEEP_INACTIVE_S = 7 * 86400.0


def save_site_model(store: Any, meta: str, data: bytes, *, n_clouds: int, updated: float | None) -> None:
    """Replace the stored site model by ``meta`` (JSON text) and ``data`` (BLOB) in one transaction.

    ``store`` is a writer :class:`~edgeagent.store.db.Store`."""
    with store._write("saving the site model") as c:
        c.execute(
            "INSERT INTO sitemodel (id, updated, saved, n_clouds, meta, data) VALUES (1, ?, ?, ?, ?, ?) "
            "ON CONFLICT(id) DO UPDATE SET updated = excluded.updated, saved = excluded.saved, "
            "n_clouds = excluded.n_clouds, meta = excluded.meta, data = excluded.data",
            (None if updated is None else float(updated), _time.time(), int(n_clouds), meta, sqlite3.Binary(data)),
        )


def load_site_model(reader: Any) -> tuple[str, bytes, dict[str, Any]] | None:
    """``(meta, data, row)`` of the stored site model, or None when none was saved (or the table is missing: a
    database older than the migration, opened read-only). ``reader`` is any store (writer or reader)."""
    if "sitemodel" not in reader.tables():
        return None
    rows = reader._read("SELECT updated, saved, n_clouds, meta, data FROM sitemodel WHERE id = 1")
    if not rows:
        return None
    row = rows[0]
    if not isinstance(row["data"], bytes | bytearray | memoryview):
        raise StoreError(f"{reader.path}: sitemodel.data is not a BLOB")
    return row["meta"], bytes(row["data"]), {k: row[k] for k in ("updated", "saved", "n_clouds")}


def clear_site_model(store: Any) -> bool:
    """Delete the stored site model and its change regions (a new model starts from scratch); True if there
    was a model. The alarm history and the outbox keep the ``site_changed`` events already queued."""
    with store._write("deleting the site model") as c:
        c.execute("DELETE FROM site_changes")
        return c.execute("DELETE FROM sitemodel WHERE id = 1").rowcount > 0


def set_aside_site_model(store: Any, reason: str) -> int | None:
    """Move the stored site model row, whole, into ``sitemodel_set_aside`` with ``reason`` (one transaction);
    the id of its new row there, or None when there was no model row. ``store`` is a writer."""
    with store._write("setting the unreadable site model aside") as c:
        row = c.execute("SELECT updated, saved, n_clouds, meta, data FROM sitemodel WHERE id = 1").fetchone()
        if row is None:
            return None
        cur = c.execute("INSERT INTO sitemodel_set_aside (set_aside, reason, updated, saved, n_clouds, meta, data) "
                        "VALUES (?, ?, ?, ?, ?, ?, ?)", (_time.time(), str(reason), *tuple(row)))
        c.execute("DELETE FROM sitemodel WHERE id = 1")
        return int(cur.lastrowid)


def save_change_regions(store: Any, regions: Sequence[Mapping[str, Any]], *, now: float | None = None,
                        notify_min_m3: float = 0.0) -> list[int]:
    """Refresh ``site_changes`` with the regions found now (dicts as :meth:`ChangeRegion.to_json` gives them),
    in one transaction, and queue a ``site_changed`` event for each region of at least ``notify_min_m3`` m^3
    (0: none) that has not had one. Returns the ids of the regions notified now.

    A region whose bounding box overlaps (or touches) a stored region of its kind is that region: it keeps
    its id, ``detected`` and ``notified`` (so it is notified once, however often it is found again, and
    however it grows); a region that overlaps none is new. Stored regions not found now become inactive,
    and are deleted :data:`KEEP_INACTIVE_S` later. The event is an ``info`` alarm raised and cleared at once
    (the alarm history keeps it; nothing stays active) with its ``raised`` outbox event, whose metrics
    carry the region."""
    t = _time.time() if now is None else float(now)
    notified: list[int] = []
    with store._write("saving the site model's change regions") as c:
        stored = c.execute("SELECT id, kind, min_x, min_y, min_z, max_x, max_y, max_z FROM site_changes").fetchall()
        ids = np.array([r[0] for r in stored], np.int64)
        kinds = np.array([r[1] for r in stored], object)
        boxes = np.array([r[2:] for r in stored], np.float64).reshape(-1, 6)
        free = np.ones(len(stored), bool)
        for reg in sorted(regions, key=lambda g: -float(g["volume_m3"])):
            lo, hi = [float(v) for v in reg["bbox_min"]], [float(v) for v in reg["bbox_max"]]
            # Shared extent per axis (m): negative where the boxes are apart, 0 where they touch.
            d = np.minimum(boxes[:, 3:], hi) - np.maximum(boxes[:, :3], lo)
            ok = free & (kinds == reg["kind"]) & np.all(d >= 0, axis=1)
            values = (int(reg["voxels"]), float(reg["volume_m3"]), *lo, *hi, json.dumps(list(reg["cameras"])),
                      reg.get("first_seen"), reg.get("last_seen"), t)
            if ok.any():
                best = int(np.argmax(np.where(ok, np.prod(np.clip(d, 0, None), axis=1), -1.0)))
                free[best] = False
                rid = int(ids[best])
                c.execute("UPDATE site_changes SET voxels = ?, volume_m3 = ?, min_x = ?, min_y = ?, min_z = ?, "
                          "max_x = ?, max_y = ?, max_z = ?, cameras = ?, first_seen = ?, last_seen = ?, updated = ?, "
                          "active = 1 WHERE id = ?", (*values, rid))
            else:
                cur = c.execute("INSERT INTO site_changes (voxels, volume_m3, min_x, min_y, min_z, max_x, max_y, max_z, "
                                "cameras, first_seen, last_seen, updated, kind, detected) "
                                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", (*values, reg["kind"], t))
                rid = int(cur.lastrowid)
            due = notify_min_m3 > 0 and float(reg["volume_m3"]) >= notify_min_m3
            if due and c.execute("SELECT notified FROM site_changes WHERE id = ?", (rid,)).fetchone()[0] is None:
                _queue_site_changed(store, c, rid, reg, t)
                c.execute("UPDATE site_changes SET notified = ? WHERE id = ?", (t, rid))
                notified.append(rid)
        gone = [int(i) for i in ids[free]]
        if gone:
            c.executemany("UPDATE site_changes SET active = 0 WHERE id = ?", [(i,) for i in gone])
        c.execute("DELETE FROM site_changes WHERE active = 0 AND updated < ?", (t - KEEP_INACTIVE_S,))
    return notified


def _queue_site_changed(store: Any, c: sqlite3.Connection, rid: int, reg: Mapping[str, Any], t: float) -> None:
    lo, hi = reg["bbox_min"], reg["bbox_max"]
    cams = ", ".join(reg["cameras"]) or "no camera"
    msg = (f"{reg['kind']} region {rid}: {float(reg['volume_m3']):.2f} m3 at x {lo[0]:.2f}..{hi[0]:.2f}, "
           f"y {lo[1]:.2f}..{hi[1]:.2f}, z {lo[2]:.2f}..{hi[2]:.2f} m (seen by {cams})")
    cur = c.execute("INSERT INTO alarms (camera, kind, severity, raised, cleared, message) VALUES (NULL, ?, 'info', ?, ?, ?)",
                    (SITE_CHANGED, t, t, msg))
    store._outbox_add(c, int(cur.lastrowid), "raised", t, extra={
        "region_id": rid, "change": reg["kind"], "volume_m3": round(float(reg["volume_m3"]), 3),
        "voxels": int(reg["voxels"]), "bbox_min": [round(float(v), 3) for v in lo],
        "bbox_max": [round(float(v), 3) for v in hi], "cameras": list(reg["cameras"])})


def load_change_regions(reader: Any, limit: int = 50) -> list[SiteChangeRow]:
    """The active change regions, newest first (by when the daemon found them), at most ``limit`` (one
    indexed query); [] for a database older than the table. ``reader`` is any store."""
    if "site_changes" not in reader.tables():
        return []
    rows = reader._read("SELECT * FROM site_changes WHERE active = 1 ORDER BY detected DESC, id DESC LIMIT ?",
                        (int(limit),))
    return [SiteChangeRow(
        id=int(r["id"]), kind=r["kind"], voxels=int(r["voxels"]), volume_m3=float(r["volume_m3"]),
        bbox_min=(r["min_x"], r["min_y"], r["min_z"]), bbox_max=(r["max_x"], r["max_y"], r["max_z"]),
        cameras=tuple(json.loads(r["cameras"])), first_seen=r["first_seen"], last_seen=r["last_seen"],
        detected=float(r["detected"]), updated=float(r["updated"]), active=bool(r["active"]),
        notified=r["notified"]) for r in rows]
