"""SQLite store: schema, migrations, cloud blobs, retention (DESIGN.md §6).

``from edgeagent.store import Store`` is the entry point; see :mod:`edgeagent.store.db`.
"""

from edgeagent.store.db import (
    Alarm,
    Baseline,
    CameraRow,
    CameraState,
    Cloud,
    RegistrationRow,
    RetentionReport,
    Store,
)

__all__ = ["Store", "Alarm", "Baseline", "CameraRow", "CameraState", "Cloud", "RegistrationRow", "RetentionReport"]
