"""SQLite store (docs/store.md): store imports only the foundation (errors, redact, geometry, config, jsonio, records, timefmt);
used by monitor, export, tui, agent, bench.

- :mod:`~edgeagent.store.records`: the frozen dataclasses, one per kind of row;
- :mod:`~edgeagent.store.db`: :class:`Store`, the one writer (the daemon), every write in a transaction;
- :mod:`~edgeagent.store.reader`: the one read API (:class:`ReadAPI`, shared by the writer) and
  :class:`StoreReader`, the read-only connection of the dashboard, ``status``, ``export`` and ``history``;
- :mod:`~edgeagent.store.schema`: the versioned migrations; :mod:`~edgeagent.store.blobs`: the cloud BLOB
  codec; :mod:`~edgeagent.store.retention`: what retention deletes, as pure functions.
"""

from edgeagent.store import records
from edgeagent.store.db import Store
from edgeagent.store.reader import StoreReader, acknowledge_alarm, crane_geometry_from_config
from edgeagent.store.records import *  # noqa: F403 -- every record is public (records.__all__)

__all__ = ["Store", "StoreReader", "acknowledge_alarm", "crane_geometry_from_config", *records.__all__]
