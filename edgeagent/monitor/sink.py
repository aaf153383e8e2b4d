"""Writing monitor events through the store, and re-aligning the stored alarms after an outage."""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING

from edgeagent.monitor.monitor import SEVERITY, AlarmEvent, AlarmMonitor, BaselineEvent, Event

if TYPE_CHECKING:
    from edgeagent.store.db import Store

__all__ = ["write_events", "reconcile"]


def write_events(store: Store, events: Iterable[Event]) -> None:
    """Apply events to a :class:`~edgeagent.store.db.Store` (raises its StoreError on failure).

    After a failure the caller keeps feeding the monitor and calls :func:`reconcile` once writes work
    again, so that no raise or clear is lost.
    """
    for ev in events:
        if isinstance(ev, BaselineEvent):
            store.set_baseline(ev.camera, ev.centre, ev.rotation, n_registrations=ev.n_registrations, time=ev.time)
        elif isinstance(ev, AlarmEvent) and ev.action == "raise":
            store.raise_alarm(ev.kind, ev.message, camera=ev.camera, severity=ev.severity, time=ev.time)
        elif isinstance(ev, AlarmEvent):
            store.clear_alarm(ev.kind, camera=ev.camera, time=ev.time)


def reconcile(store: Store, monitor: AlarmMonitor, now: float) -> tuple[int, int]:
    """Make the store's active alarms equal the monitor's; return ``(raised, cleared)`` counts.

    Alarms the monitor holds but the store lacks are raised with the monitor's raise time and message;
    stored active alarms the monitor no longer holds are cleared at ``now``. Baselines the store lacks
    are written too.
    """
    want = monitor.active()
    have = {(a.camera, a.kind) for a in store.active_alarms()}
    known = {c.name for c in store.cameras()}
    raised = cleared = 0
    for camera, kind in sorted(want - have, key=lambda k: (k[0] or "", k[1])):
        if camera is not None and camera not in known:
            continue
        t = monitor.raised_time(camera, kind)
        store.raise_alarm(kind, monitor.message(camera, kind), camera=camera, severity=SEVERITY[kind], time=now if t is None else t)
        raised += 1
    for camera, kind in sorted(have - want, key=lambda k: (k[0] or "", k[1])):
        if kind in SEVERITY and (camera is None or camera in monitor.cameras):
            store.clear_alarm(kind, camera=camera, time=now)
            cleared += 1
    stored = store.baselines()
    for camera in monitor.cameras:
        b = monitor.baseline(camera)
        if b is not None and camera not in stored and camera in known:
            store.set_baseline(camera, b[0], b[1], n_registrations=monitor.config.baseline_registrations, time=now)
    return raised, cleared
