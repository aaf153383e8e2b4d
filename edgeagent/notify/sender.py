"""The outbox sender: a daemon thread that drains the store's ``outbox`` to every sink, in order.

Per sink: take the events after its cursor (oldest first), send each, and commit the cursor after each
acknowledged send; on a failure wait (exponential backoff, per sink: one sink that is down never holds
up another) and retry the same event. An event is only ever skipped for a sink when it is below the
sink's ``min_severity`` or the sink refused it for good (HTTP 4xx). A crash between a send and its
cursor commit re-sends that one event after the restart: at least once, with ids to dedup by.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from edgeagent.config import NotifyConfig
from edgeagent.errors import NotifyError, StoreError
from edgeagent.notify.events import SEVERITY_RANK, event_payload, sink_name, state_payload
from edgeagent.notify.sinks import MqttSink, PermanentError, Sink, WebhookSink
from edgeagent.redact import redact
from edgeagent.store.db import Store

__all__ = ["OutboxSender", "make_sink", "POLL_S"]

log = logging.getLogger(__name__)

#: Seconds between looks at the outbox when there is nothing to send (``wake()`` cuts it short).
POLL_S = 0.5
_BATCH = 100


def make_sink(cfg: NotifyConfig, site: str) -> Sink:
    """The sink for one ``[[notify]]`` table."""
    name = sink_name(cfg.kind, cfg.url, cfg.name)
    if cfg.kind == "mqtt":
        return MqttSink(cfg, site, name)
    if cfg.kind == "webhook":
        return WebhookSink(cfg, site, name)
    raise NotifyError(f"notify: kind {cfg.kind!r} is not supported (use 'mqtt' or 'webhook')")


@dataclass
class _Progress:
    failures: int = 0
    next_try: float = 0.0  # monotonic
    sent: int = 0
    retries: int = 0
    refused: int = 0
    last_error: str = ""
    backoff_s: list[float] = field(default_factory=list)


class OutboxSender:
    """Drains ``store``'s outbox to ``sinks``; :meth:`start` / :meth:`stop` with the agent.

    ``site``: ``site.name`` as the events carry it (MQTT topics use it made topic-safe)."""

    def __init__(self, store: Store, sinks: Sequence[Sink], site: str, *, stop_event: threading.Event | None = None,
                 poll_s: float = POLL_S, stats: Callable[[], dict[str, dict[str, Any]]] | None = None):
        #: camera -> its stats payload (:func:`~edgeagent.notify.events.stats_payload`), read when an MQTT
        #: sink's ``stats_interval_s`` comes round; the daemon passes one that reads its database.
        self.stats = stats
        self._stats_due: dict[str, float] = {}
        self._discovered: dict[str, set[str]] = {}
        self.store = store
        self.sinks = list(sinks)
        self.site = site
        self.stop_event = stop_event or threading.Event()
        self.poll_s = poll_s
        self.progress = {s.name: _Progress() for s in self.sinks}
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None

    @classmethod
    def from_config(cls, store: Store, configs: Sequence[NotifyConfig], site: str, **kw) -> OutboxSender:
        return cls(store, [make_sink(c, site) for c in configs], site, **kw)

    def start(self) -> None:
        """Register the sinks' cursors, connect them, start the thread."""
        self.store.set_sinks([s.name for s in self.sinks])
        for s in self.sinks:
            if hasattr(s, "on_connected"):
                s.on_connected = lambda name=s.name: self._retry_now(name)
            s.start()
        self._thread = threading.Thread(target=self._run, name="notify-sender", daemon=True)
        self._thread.start()

    def _retry_now(self, name: str) -> None:
        """The sink is reachable again: end its backoff and look at once."""
        self.progress[name].next_try = 0.0
        self._wake.set()

    def wake(self) -> None:
        """New events were queued: look now rather than at the next poll."""
        self._wake.set()

    def stop(self, timeout: float = 3.0) -> None:
        """End the thread (after the send in progress) and close the sinks (MQTT: ``offline``)."""
        self.stop_event.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout)
        for s in self.sinks:
            try:
                s.close()
            except Exception as exc:  # noqa: BLE001 - closing one sink must not keep the others open
                log.warning("notify %s: close failed: %s", s.name, redact(str(exc)))

    def _run(self) -> None:
        while not self.stop_event.is_set():
            try:
                self.drain_once()
            except Exception as exc:  # noqa: BLE001 - the thread must outlive a bug in one pass
                log.error("notify: sender pass failed: %s", redact(f"{type(exc).__name__}: {exc}"), exc_info=True)
            self._wake.wait(self.poll_s)
            self._wake.clear()

    def drain_once(self) -> int:
        """One pass over every sink that is not backing off; returns the events sent."""
        sent = 0
        for sink in self.sinks:
            if self.stop_event.is_set():
                break
            p = self.progress[sink.name]
            if time.monotonic() < p.next_try:
                continue
            try:
                sent += self._drain_sink(sink, p)
            except StoreError as exc:
                # A full or locked database: back off like a failed send, or a delivered event whose
                # cursor cannot be committed would be re-sent at every pass.
                self._fail(sink, p, exc)
        return sent

    def _fail(self, sink: Sink, p: _Progress, exc: Exception) -> None:
        p.failures += 1
        p.retries += 1
        wait = min(sink.cfg.backoff_max_s, sink.cfg.backoff_initial_s * 2.0 ** (p.failures - 1))
        p.next_try = time.monotonic() + wait
        p.backoff_s.append(wait)
        msg = redact(str(exc))
        if msg != p.last_error or p.failures in (1, 10, 100):
            log.warning("notify %s: %s (retry %d in %.0f s)", sink.name, msg, p.failures, wait)
        p.last_error = msg

    def _drain_sink(self, sink: Sink, p: _Progress) -> int:
        if sink.wants_state():
            try:
                self._publish_states(sink)
                # A (re)connected broker may have lost the retained topics: discovery and stats again.
                self._discovered.pop(sink.name, None)
                self._stats_due[sink.name] = 0.0
            except NotifyError as exc:
                self._fail(sink, p, exc)
                return 0
        if isinstance(sink, MqttSink):
            try:
                self._publish_stats(sink)
            except NotifyError as exc:
                self._fail(sink, p, exc)
                return 0
        sent = 0
        events = self.store.outbox_pending(sink.name, _BATCH)
        floor = SEVERITY_RANK.get(sink.cfg.min_severity, 0)
        for ev in events:
            if self.stop_event.is_set():
                break
            if SEVERITY_RANK.get(ev.severity, 0) < floor:
                self.store.outbox_mark(sink.name, ev.seq, delivered=0)
                continue
            try:
                sink.send(event_payload(ev, self.site))
            except PermanentError as exc:
                p.refused += 1
                log.error("notify %s: %s; event skipped for this sink", sink.name, redact(str(exc)))
                self.store.outbox_mark(sink.name, ev.seq, delivered=0)
                continue
            except NotifyError as exc:
                self._fail(sink, p, exc)
                return sent
            # Delivered: commit the cursor now (a crash from here to the commit re-sends this one event).
            self.store.outbox_mark(sink.name, ev.seq)
            if p.failures:
                log.info("notify %s: delivering again after %d failed attempt(s)", sink.name, p.failures)
            p.failures = 0
            p.sent += 1
            sent += 1
            try:
                self._publish_states(sink, ev.camera)
            except NotifyError as exc:
                self._fail(sink, p, exc)
                return sent
        return sent

    def _publish_states(self, sink: Sink, camera: str | None | type = type) -> None:
        """Retained state of one camera (``camera``), or of every camera and the agent (default)."""
        if isinstance(sink, WebhookSink):
            return
        active = self.store.active_alarms()
        now = time.time()
        cams: list[str | None] = [camera] if camera is not type else [None, *(c.name for c in self.store.cameras())]  # type: ignore[list-item]
        for cam in cams:
            sink.publish_state(cam, state_payload(cam, self.site, active, now))

    def _publish_stats(self, sink: MqttSink) -> None:
        """Each camera's retained stats when the sink's ``stats_interval_s`` has come round, and its Home
        Assistant discovery configs (once per connection) with ``homeassistant = true``."""
        if self.stats is None or (sink.cfg.stats_interval_s <= 0 and not sink.cfg.homeassistant):
            return
        now = time.monotonic()
        if now < self._stats_due.get(sink.name, 0.0):
            return
        stats = self.stats()
        if sink.cfg.homeassistant:
            done = self._discovered.setdefault(sink.name, set())
            for camera in stats:
                if camera not in done:
                    sink.publish_discovery(camera, self.site)
                    done.add(camera)
        for camera, payload in stats.items():
            sink.publish_stats(camera, payload)
        interval = sink.cfg.stats_interval_s if sink.cfg.stats_interval_s > 0 else 60.0
        self._stats_due[sink.name] = now + interval

    def backlog(self) -> dict[str, int]:
        """Events waiting per sink (the outbox depth)."""
        return {name: s.pending for name, s in self.store.outbox_sinks().items()}
