"""The site model's row in the database (table ``sitemodel``): written whole in one transaction, read back.

The store only moves the bytes; :mod:`edgeagent.sitemodel.model` encodes and decodes them (the store never
imports the site model).
"""

from __future__ import annotations

import sqlite3
import time as _time
from typing import Any

from edgeagent.errors import StoreError

__all__ = ["save_site_model", "load_site_model", "clear_site_model"]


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
    """Delete the stored site model (a new grid starts from scratch); True if there was one."""
    with store._write("deleting the site model") as c:
        return c.execute("DELETE FROM sitemodel WHERE id = 1").rowcount > 0
