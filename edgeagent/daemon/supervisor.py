"""The supervisor: camera readers started and restarted, the heartbeat, systemd's watchdog.

:class:`Supervisor` owns the readers' lifecycle (it is the only one that swaps a camera's reader, under
the camera's :attr:`~edgeagent.daemon.camera.CameraRun.lock`) and the heartbeat job
(:meth:`Supervisor.heartbeat`, every :data:`HEARTBEAT_S` on the daemon's scheduler): each camera's
stream statistics and schedule into the store, stream health into the alarm monitor (through the store
guard), the ``agent`` row and the ``<database>.beat`` file, ``STATUS=`` and, while the daemon makes
progress (:meth:`Supervisor.progress_problem`), ``WATCHDOG=1``.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from edgeagent import __version__

if TYPE_CHECKING:
    from edgeagent.config import Config
    from edgeagent.daemon.camera import CameraRun, FrameReader, ReaderFactory
    from edgeagent.daemon.metrics import AgentMetrics
    from edgeagent.daemon.store_guard import StoreGuard
    from edgeagent.schedule import TickScheduler
    from edgeagent.sdnotify import Notifier
    from edgeagent.store.beat import BeatFile

__all__ = ["Supervisor", "HEARTBEAT_S"]

log = logging.getLogger("edgeagent.daemon")

#: Seconds between heartbeats (camera_state rows, agent row, sd_notify STATUS/WATCHDOG).
HEARTBEAT_S = 5.0


class Supervisor:
    """Readers, heartbeat and watchdog for the cameras in ``runs``.

    ``status_line()``: the daemon's one-line summary; ``ticks()``: the tick scheduler (None before start).
    """

    def __init__(self, cfg: Config, runs: dict[str, CameraRun], metrics: AgentMetrics, notifier: Notifier, *,
                 reader_factory: ReaderFactory | None, status_line: Callable[[], str],
                 ticks: Callable[[], TickScheduler | None], started_at: float, config_hash: str):
        self.cfg = cfg
        self.runs = runs
        self.metrics = metrics
        self.notifier = notifier
        self.guard: StoreGuard | None = None
        self.beat_file: BeatFile | None = None
        self._reader_factory = reader_factory
        self._status_line = status_line
        self._ticks = ticks
        self.started_at = started_at
        self.started_mono = time.monotonic()
        self.config_hash = config_hash
        self._beat_file_failed = False
        self.last_heartbeat = 0.0

    # ------------------------------------------------------------------ readers
    def make_reader(self, cam: Any) -> FrameReader:
        if self._reader_factory is not None:
            return self._reader_factory(cam, self.cfg.capture)
        from edgeagent.capture.reader import CameraReader

        return CameraReader(cam, self.cfg.capture)

    def start_readers(self) -> None:
        """One reader per enabled camera (each streams in its own child process)."""
        self.started_mono = time.monotonic()
        for run in self.runs.values():
            if run.cfg.enabled:
                reader = self.make_reader(run.cfg)
                reader.start()
                with run.lock:
                    run.reader = reader

    def stop_readers(self, deadline: float) -> None:
        """Stop every reader (each within what is left of ``deadline``, monotonic s; 0.5 to 3 s each)."""
        for run in self.runs.values():
            reader = run.current_reader()
            if reader is not None:
                reader.stop(timeout=max(0.5, min(3.0, deadline - time.monotonic())))

    def supervise_reader(self, run: CameraRun, mono: float, stopping: bool) -> FrameReader:
        """Restart a reader whose supervisor died, within its restart limit; returns the current reader.

        Only the heartbeat thread swaps readers; the swap is under ``run.lock`` so a tick never sees a
        half-made one (it keeps using the reader it took, which simply has no new frame).
        """
        old = run.current_reader()
        assert old is not None
        if old.alive or stopping or run.reader_limit.suspended(mono):
            return old
        wait = run.reader_limit.failure(mono)
        if wait:
            log.error("camera %s: reader keeps dying; next restart in %.0f s", run.cfg.name, wait)
            return old
        log.warning("camera %s: reader died; restarting it", run.cfg.name)
        run.reader_restarts += 1
        with contextlib.suppress(Exception):
            old.stop(timeout=1.0)
        new = self.make_reader(run.cfg)
        new.start()
        with run.lock:
            run.reader = new
        return new

    # ------------------------------------------------------------------ heartbeat
    def heartbeat(self, stopping: bool = False) -> None:
        """One heartbeat (the scheduler's job; nothing once the daemon is stopping)."""
        from edgeagent.monitor import StreamObservation

        if stopping or self.guard is None:
            return
        guard = self.guard
        now = time.time()
        mono = time.monotonic()
        ticks = self._ticks()
        sched = ticks.stats() if ticks is not None else {}
        observations = []
        for name, run in self.runs.items():
            if not run.cfg.enabled or run.current_reader() is None:
                continue
            reader = self.supervise_reader(run, mono, stopping)
            s = reader.stats()
            guard.write(lambda s=s: guard.store.save_camera_stats(s), data=False)
            if name in sched:  # the achieved interval and skipped ticks, for status and the dashboard
                t = sched[name]
                guard.write(lambda s=s, t=t, run=run: guard.store.save_schedule(
                    s.camera, s.state, interval_s=run.cfg.interval_s, achieved_interval_s=t["achieved_interval_s"],
                    ticks=run.ticks, skipped=t["skipped"]), data=False)
            observations.append((name, StreamObservation.from_stats(s)))
        guard.observe(lambda m: [ev for name, obs in observations for ev in m.observe_stream(name, obs, now)])
        status = self._status_line()
        guard.write(lambda: self.beat_store(now, status), data=False)
        self.beat_to_file(now, status)
        self.metrics.count("heartbeats")
        self.last_heartbeat = mono
        self.notifier.status(status)
        problem = self.progress_problem(mono)
        if problem is None:
            self.notifier.watchdog()
        else:
            self.metrics.count("watchdog_skipped")
            log.warning("not sending WATCHDOG=1: %s", problem)

    def beat_store(self, now: float, status: str) -> None:
        """The ``agent`` row (raises StoreError)."""
        assert self.guard is not None
        self.guard.store.beat(os.getpid(), __version__, self.config_hash, self.cfg.site.name, status, time=now)

    def beat_to_file(self, now: float, status: str) -> None:
        """The heartbeat and the store's state in ``<database>.beat``, which readers see even when the
        database row cannot be written (:mod:`edgeagent.store.beat`)."""
        if self.beat_file is None:
            return
        failing = self.guard.failing() if self.guard is not None else None
        info = {"pid": os.getpid(), "version": __version__, "started": self.started_at, "beat": now,
                "site_name": self.cfg.site.name, "status": status,
                "store_failing_since": failing[0] if failing else None, "store_error": failing[1] if failing else None}
        try:
            self.beat_file.write(info)
        except OSError as exc:
            if not self._beat_file_failed:  # once, not every 5 s
                log.warning("%s: heartbeat not written: %s", self.beat_file.path, exc)
            self._beat_file_failed = True
        else:
            self._beat_file_failed = False

    # ------------------------------------------------------------------ health
    def progress_problem(self, mono: float | None = None) -> str | None:
        """Why the daemon is *not* making progress (None when it is): the watchdog rule.

        Progress means: the scheduler runs (this is called from its heartbeat job), every enabled camera's
        job started a tick recently (within ``max(5 * interval_s, 120 s)``) unless it is suspended, and
        every reader showed a sign of life (a frame or a finished connection attempt) within the longest
        a healthy reader can be silent (open timeout + read timeout + the backoff cap + 30 s).
        """
        mono = time.monotonic() if mono is None else mono
        cap = self.cfg.capture
        reader_bound = cap.open_timeout_s + cap.read_timeout_s + cap.backoff_max_s + 30.0
        started = self.started_mono
        for name, run in self.runs.items():
            if not run.cfg.enabled:
                continue
            tick_bound = max(5 * run.cfg.interval_s, 120.0)
            last = run.last_tick or started
            if mono - last > tick_bound and not run.limit.suspended(mono):
                return f"camera {name}: no tick for {mono - last:.0f} s (bound {tick_bound:.0f} s)"
            reader = run.current_reader()
            if reader is not None and mono - max(reader.last_progress, started) > reader_bound:
                return f"camera {name}: reader silent for {mono - reader.last_progress:.0f} s (bound {reader_bound:.0f} s)"
        return None
