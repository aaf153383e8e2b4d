"""The daemon's counters and latency samples, and the restart limit of a crashing worker.

Both are shared between threads (the tick workers add samples, the heartbeat and ``/metrics`` read them),
so :class:`AgentMetrics` owns one lock and every read or update goes through it. :class:`RestartLimit` is
pure (the caller passes ``now``) and owned by one camera: only that camera's tick or reader supervisor
touches it.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable

import numpy as np

__all__ = ["AgentMetrics", "RestartLimit", "LATENCY_SAMPLES"]

#: Latency samples kept per stage for percentiles.
LATENCY_SAMPLES = 2000


class RestartLimit:
    """At most ``max_restarts`` restarts per ``window_s`` seconds; past that, a cool-down that doubles
    each time (``cooldown_s`` up to ``max_cooldown_s``), so a broken camera cannot spin. Pure: the caller
    passes ``now`` (seconds, any monotonic clock)."""

    def __init__(self, max_restarts: int = 5, window_s: float = 600.0, cooldown_s: float = 60.0, max_cooldown_s: float = 3600.0):
        self.max_restarts = max_restarts
        self.window_s = window_s
        self.cooldown_s = cooldown_s
        self.max_cooldown_s = max_cooldown_s
        self._times: deque[float] = deque()
        self._strikes = 0
        self.suspended_until = 0.0

    def failure(self, now: float) -> float:
        """Record one failure; return how long (s) to stay suspended (0 = retry at the next tick)."""
        self._times.append(now)
        while self._times and self._times[0] < now - self.window_s:
            self._times.popleft()
        if len(self._times) <= self.max_restarts:
            return 0.0
        wait = min(self.max_cooldown_s, self.cooldown_s * 2.0**self._strikes)
        self._strikes += 1
        self._times.clear()
        self.suspended_until = now + wait
        return wait

    def success(self) -> None:
        """A clean run: the cool-down starts again from ``cooldown_s`` next time."""
        self._strikes = 0

    def suspended(self, now: float) -> bool:
        return now < self.suspended_until


class AgentMetrics:
    """Counters and latency samples (ms, per stage) since start, for the soak bench, status and ``/metrics``.

    Thread-safe: one lock guards the samples and the counters (``store_failures``, ``registrations_lost``,
    ``heartbeats``, ``watchdog_skipped``); :meth:`count` is the only way to change a counter.
    """

    COUNTERS = ("store_failures", "registrations_lost", "heartbeats", "watchdog_skipped")

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._latencies: dict[str, deque[float]] = {}
        self._counts: dict[str, int] = dict.fromkeys(self.COUNTERS, 0)
        #: Also called with each sample (the /metrics tick histograms), when set; outside the lock.
        self.hook: Callable[[str, float], None] | None = None

    def add(self, stage: str, ms: float) -> None:
        """One latency sample of ``stage`` in milliseconds."""
        with self._lock:
            q = self._latencies.get(stage)
            if q is None:
                q = self._latencies[stage] = deque(maxlen=LATENCY_SAMPLES)
            q.append(float(ms))
        if self.hook is not None:
            self.hook(stage, float(ms))

    def count(self, name: str, n: int = 1) -> None:
        """Add ``n`` to counter ``name`` (one of :attr:`COUNTERS`)."""
        with self._lock:
            if name not in self._counts:
                raise KeyError(f"unknown counter {name!r} (known: {', '.join(self.COUNTERS)})")
            self._counts[name] += n

    def counters(self) -> dict[str, int]:
        """A consistent copy of every counter."""
        with self._lock:
            return dict(self._counts)

    def _read(self, name: str) -> int:
        with self._lock:
            return self._counts[name]

    store_failures = property(lambda self: self._read("store_failures"), doc="Database writes that failed.")
    registrations_lost = property(lambda self: self._read("registrations_lost"),
                                  doc="Registrations made but not saved (the store failed): logged at ERROR as LOST.")
    heartbeats = property(lambda self: self._read("heartbeats"), doc="Heartbeats run.")
    watchdog_skipped = property(lambda self: self._read("watchdog_skipped"),
                                doc="Heartbeats that withheld WATCHDOG=1 (no progress).")

    @property
    def latencies_ms(self) -> dict[str, list[float]]:
        """A copy of the samples per stage (ms), oldest first."""
        with self._lock:
            return {k: list(v) for k, v in self._latencies.items()}

    def percentiles(self) -> dict[str, dict[str, float]]:
        """``{stage: {p50, p90, p99, max, n}}`` in milliseconds."""
        out = {}
        for stage, values in sorted(self.latencies_ms.items()):
            a = np.asarray(values, dtype=np.float64)
            if len(a):
                p50, p90, p99 = np.percentile(a, [50, 90, 99])
                out[stage] = {"p50": round(float(p50), 2), "p90": round(float(p90), 2), "p99": round(float(p99), 2),
                              "max": round(float(a.max()), 2), "n": len(a)}
        return out
