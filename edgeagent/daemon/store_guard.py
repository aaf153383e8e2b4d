"""The store guard: the one owner of the database's outage state and of every alarm and event write.

Every write of the daemon goes through :meth:`StoreGuard.write` (or :meth:`StoreGuard.attempt`): a
:class:`~edgeagent.errors.StoreError` is counted, raises ``store_failing`` and returns None instead of
raising, so a full disk never stops a camera. Alarm decisions go through :meth:`StoreGuard.observe`, which
asks the :class:`~edgeagent.monitor.AlarmMonitor` and writes the events it returns under one lock: events
reach the ``alarms`` table and the outbox in the order the monitor made them, so a clear computed after
a raise can never be written before it (which left an alarm active in the table that the monitor had
cleared). After an outage the first write that works re-aligns the table with the monitor
(:func:`~edgeagent.monitor.reconcile`), under the same lock.

Lock order: ``_lock`` (monitor + event writes; re-entrant, since a failed event write raises
``store_failing`` through :meth:`observe` again) may take ``_state_lock`` (the outage flag), never the
other way round.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, TypeVar

from edgeagent.errors import StoreError

if TYPE_CHECKING:
    from edgeagent.daemon.metrics import AgentMetrics
    from edgeagent.monitor import AlarmMonitor, Event
    from edgeagent.store import Store

__all__ = ["StoreGuard"]

log = logging.getLogger("edgeagent.daemon")

T = TypeVar("T")


class StoreGuard:
    """Writes to ``store`` with failure accounting; the monitor's decisions written in order.

    ``on_events``: called after events were written (the outbox sender's ``wake``).
    """

    def __init__(self, store: Store, monitor: AlarmMonitor, metrics: AgentMetrics, *,
                 on_events: Callable[[], None] | None = None):
        self.store = store
        self.monitor = monitor
        self.metrics = metrics
        self.on_events = on_events
        self._lock = threading.RLock()
        self._state_lock = threading.Lock()
        self._dirty = False
        self._failing_since: float | None = None
        self._error: str | None = None

    # ------------------------------------------------------------------ alarms
    def observe(self, decide: Callable[[AlarmMonitor], list[Event]], *, quiet: bool = False) -> list[Event]:
        """Run ``decide(monitor)`` and write the events it returns, both under the guard's lock.

        ``quiet``: a failed write is not counted again (the caller is reporting a store failure already).
        Returns the events (written or, on a failed write, kept by the monitor for :func:`reconcile`).
        """
        with self._lock:
            events = decide(self.monitor)
            self._write_events(events, quiet=quiet)
        return events

    def active_alarms(self) -> int:
        """How many alarms the monitor holds active now."""
        with self._lock:
            return len(self.monitor.active())

    def _write_events(self, events: list[Event], *, quiet: bool) -> None:
        from edgeagent.monitor import AlarmEvent, write_events

        if not events:
            return
        for ev in events:
            if isinstance(ev, AlarmEvent):
                # Critical alarms at ERROR, so that journald's priority (and `journalctl -p err`) shows them.
                level = (logging.ERROR if ev.severity == "critical" else logging.WARNING) if ev.action == "raise" else logging.INFO
                log.log(level, "alarm %s %s%s: %s", ev.action, ev.kind, f" [{ev.camera}]" if ev.camera else "", ev.message)
        try:
            write_events(self.store, events)
        except StoreError as exc:
            # The monitor holds the truth; reconcile() writes it once the database works again.
            self._mark_dirty(exc)
            if not quiet:
                self.metrics.count("store_failures")
                reason = str(exc)
                self.observe(lambda m: m.observe_store(False, time.time(), reason), quiet=True)
            return
        if self.on_events is not None:
            self.on_events()

    # ------------------------------------------------------------------ writes
    def write(self, fn: Callable[[], T], *, data: bool = True) -> T | None:
        """Run one store write; a StoreError is counted, feeds ``store_failing`` and gives None.

        ``data``: a write of pipeline data (a registration) whose success also counts as "the store works"
        for the alarm and ends the outage; heartbeat writes (in-place row updates that can succeed on a
        full disk), thumbnails, the site model and retention (a run that deletes nothing commits on a full
        disk too: the daemon counts only one that deleted rows, through :meth:`works`) only report
        failures.
        """
        return self.attempt(fn, data=data)[0]

    def attempt(self, fn: Callable[[], T], *, data: bool = True) -> tuple[T | None, StoreError | None]:
        """:meth:`write`, returning ``(value, None)`` or ``(None, the StoreError)``."""
        try:
            value = fn()
        except StoreError as exc:
            self.metrics.count("store_failures")
            self._mark_dirty(exc)
            log.error("%s", exc)
            reason = str(exc)
            self.observe(lambda m: m.observe_store(False, time.time(), reason), quiet=True)
            return None, exc
        if data:
            self.works()
        return value, None

    def works(self) -> None:
        """A write proved the store works: end the outage, clear ``store_failing``, re-align the alarms."""
        from edgeagent.monitor import reconcile

        with self._state_lock:
            self._failing_since = None
            self._error = None
        with self._lock:
            self._write_events(self.monitor.observe_store(True, time.time()), quiet=True)
            if not self._take_dirty():
                return
            try:
                raised, cleared = reconcile(self.store, self.monitor, time.time())
            except StoreError as exc:
                self._mark_dirty(exc)
                log.warning("re-aligning alarms after a database outage failed: %s", exc)
                return
        log.info("database writes work again; alarms re-aligned (%d raised, %d cleared)", raised, cleared)

    # ------------------------------------------------------------------ outage state
    def failing(self) -> tuple[float, str] | None:
        """``(since, reason)`` while database writes fail (UNIX s, the last StoreError), else None."""
        with self._state_lock:
            if self._failing_since is None:
                return None
            return self._failing_since, self._error or ""

    def _mark_dirty(self, exc: StoreError) -> None:
        """A write failed: the alarms need re-aligning later, and the outage starts now (if it had not)."""
        with self._state_lock:
            self._dirty = True
            if self._failing_since is None:
                self._failing_since = time.time()
            self._error = str(exc)

    def _take_dirty(self) -> bool:
        """True once per outage: the caller that takes it re-aligns the alarms (and puts it back on failure)."""
        with self._state_lock:
            dirty, self._dirty = self._dirty, False
        return dirty

    def __repr__(self) -> str:  # pragma: no cover - debugging aid
        return f"StoreGuard({getattr(self.store, 'path', '?')}, failing={self.failing() is not None})"
