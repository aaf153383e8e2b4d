"""The camera pipeline's tick: one frame of one camera read, registered, stored and observed, top to bottom.

:meth:`CameraPipeline.process_tick` is the path a newcomer should follow: the camera's reader (its newest
:class:`~edgeagent.capture.health.Frame`) -> :meth:`FramePath.register
<edgeagent.daemon.frame_path.FramePath.register>` (retrieval, registration) ->
:meth:`Store.add_registration <edgeagent.store.db.Store.add_registration>` through the
:class:`~edgeagent.daemon.store_guard.StoreGuard` -> the alarm monitor (through the same guard) -> the
live site model (or, for an ok pnp frame, the :class:`~edgeagent.daemon.dense.DenseQueue`, which
densifies it later at a lower priority and fuses the dense cloud) -> the dashboard's thumbnail. Every stage
is timed.

State: a :class:`CameraRun` per camera. Its counters are changed only by that camera's tick (the scheduler
never runs two ticks of one camera at once) and read by the heartbeat and ``/metrics``; its reader is
swapped by the supervisor under :attr:`CameraRun.lock`, and a tick works on the reader it took.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

from edgeagent.daemon.metrics import RestartLimit
from edgeagent.redact import redact

if TYPE_CHECKING:
    from edgeagent.capture.health import CameraStats, Frame
    from edgeagent.config import CameraConfig, CaptureConfig
    from edgeagent.daemon.dense import DenseQueue
    from edgeagent.daemon.frame_path import FramePath
    from edgeagent.daemon.metrics import AgentMetrics
    from edgeagent.daemon.store_guard import StoreGuard
    from edgeagent.sitemodel.live import LiveSiteModel

__all__ = ["CameraPipeline", "CameraRun", "FrameReader", "ReaderFactory"]

log = logging.getLogger("edgeagent.daemon")


class FrameReader(Protocol):
    """What the daemon needs of a camera reader (:class:`edgeagent.capture.CameraReader`, or a test's)."""

    alive: bool
    last_progress: float

    def start(self) -> None: ...

    def stop(self, timeout: float = ...) -> None: ...

    def latest(self) -> Frame | None: ...

    def stats(self) -> CameraStats: ...


ReaderFactory = Callable[["CameraConfig", "CaptureConfig"], FrameReader]


@dataclass
class CameraRun:
    """One camera's run state. ``reader`` is swapped by the supervisor (restart) while the camera's tick
    reads it: both go through :attr:`lock`, and a tick works on the reader it took at its start. The
    counters are written by the camera's own tick only."""

    cfg: CameraConfig
    reader: FrameReader | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)
    last_index: int = -1
    last_tick: float = 0.0  # monotonic, start of the last tick
    in_tick: bool = False
    ticks: int = 0
    no_frame: int = 0  # ticks that found no new frame
    crashes: int = 0
    reader_restarts: int = 0
    lost: int = 0  # registrations made but not saved (store failure)
    dropped: int = 0  # frames dropped at stop, mid-tick
    registrations: dict[str, int] = field(default_factory=lambda: {"ok": 0, "rejected": 0, "failed": 0})
    limit: RestartLimit = field(default_factory=RestartLimit)
    reader_limit: RestartLimit = field(default_factory=lambda: RestartLimit(max_restarts=3, window_s=3600.0))

    def current_reader(self) -> FrameReader | None:
        with self.lock:
            return self.reader


class CameraPipeline:
    """The tick of every camera: :meth:`run_tick` (the scheduler's job) and :meth:`process_tick`."""

    def __init__(self, runs: dict[str, CameraRun], path: FramePath, guard: StoreGuard, metrics: AgentMetrics,
                 stop: threading.Event, *, sitemodel: LiveSiteModel | None = None, dense: DenseQueue | None = None):
        self.runs = runs
        self.path = path
        self.guard = guard
        self.metrics = metrics
        self.stop = stop
        self.sitemodel = sitemodel
        #: Where ok pnp frames go to be densified (lower priority, after the sparse row is stored); None:
        #: the frame path densifies inline (no densifier, or 2dfm-ransac's clouds are dense already).
        self.dense = dense

    def run_tick(self, name: str, due: float | None = None) -> None:
        """One scheduled tick (``due``: when it was due, monotonic s); a crash counts toward the camera's
        restart limit and is logged with its traceback."""
        run = self.runs[name]
        now = time.monotonic()
        if self.stop.is_set() or run.limit.suspended(now):
            return
        run.last_tick = now
        run.in_tick = True
        try:
            self.process_tick(name, due=due)
            run.limit.success()
        except Exception as exc:  # noqa: BLE001 - one camera's bug must not stop the others
            run.crashes += 1
            wait = run.limit.failure(time.monotonic())
            log.error("camera %s: tick failed: %s%s", name, redact(f"{type(exc).__name__}: {exc}"),
                      f"; suspended for {wait:.0f} s (too many failures)" if wait else "", exc_info=True)
        finally:
            run.in_tick = False

    def busy(self) -> list[str]:
        """The cameras whose tick is running now."""
        return [n for n, r in self.runs.items() if r.in_tick]

    def process_tick(self, name: str, *, due: float | None = None) -> int | None:
        """One registration of camera ``name`` from its newest frame; returns the registration id (or None).

        ``due``: when the tick was due (monotonic s): the timings then hold ``queue`` (due to start) and
        ``e2e`` (due to stored row), the end-to-end latency the soak bench reports.
        """
        t_start = time.monotonic()
        run = self.runs[name]
        run.ticks += 1
        reader = run.current_reader()
        frame = reader.latest() if reader is not None else None
        if frame is None or frame.index == run.last_index:
            run.no_frame += 1
            return None
        run.last_index = frame.index
        # How old the newest frame already is when the tick starts (capture latency + sampling).
        timings: dict[str, float] = {"frame_age": 1e3 * max(0.0, time.time() - frame.captured_at)}
        t_all = time.perf_counter()
        outcome = self.path.register(name, frame.rgb, frame.captured_at, stop=self.stop.is_set, densify=self.dense is None)
        if outcome.calibration is not None:
            # The camera's self-calibration (a fit, a refused fit, a frame collected): kept across restarts.
            state = outcome.calibration
            self.guard.write(lambda: self.guard.store.save_calibration(state), data=False)
        result = outcome.result
        if result is None or self.stop.is_set():
            run.dropped += 1
            if result is not None:
                log.info("camera %s: registration %s dropped at stop (not stored)", name, result.status)
            return None
        run.registrations[result.status] = run.registrations.get(result.status, 0) + 1
        merged = {**result.timings_ms, **timings, **outcome.timings_ms}
        t0 = time.perf_counter()
        stored = dataclasses.replace(result, timings_ms=merged)
        rid, store_error = self.guard.attempt(lambda: self.guard.store.add_registration(name, stored, time=frame.captured_at))
        merged["store"] = 1e3 * (time.perf_counter() - t0)
        merged["total"] = 1e3 * (time.perf_counter() - t_all)
        if due is not None:
            merged["queue"] = 1e3 * max(0.0, t_start - due)
            merged["e2e"] = 1e3 * max(0.0, time.monotonic() - due)
        for stage, ms in merged.items():
            self.metrics.add(stage, ms)
        self.guard.observe(lambda m: m.observe_registration(name, result, time.time()))
        if store_error is not None:
            # Made but not stored: say so plainly (and count it), never as a registration that happened.
            run.lost += 1
            self.metrics.count("registrations_lost")
            log.error("camera %s: registration %s LOST (not saved: %s)", name, result.status, store_error)
            return None
        if self.dense is not None and result.ok:
            from edgeagent.daemon.dense import DenseJob
            from edgeagent.retrieval.retriever import view_thumbnail

            # The dense cloud replaces this row's sparse one later; the queue fuses the final cloud.
            self.dense.submit(DenseJob(name, rid, frame.rgb, result, frame.captured_at, view_thumbnail(frame.rgb)))
        elif self.sitemodel is not None:
            self.sitemodel.observe(name, result, frame.captured_at)  # never raises; ok results only
        log.info("camera %s: registration %s%s (%d inliers, %.0f ms)", name, result.status,
                 f" ({redact(result.reason)})" if result.reason else "", result.n_inliers or 0, merged["total"])
        # Last, once the registration is stored and observed: the camera's view for the dashboard, one
        # small JPEG per camera, replaced each time. Not while the store is failing: replacing a JPEG on a
        # full disk frees and takes pages that registrations need, and the view can wait.
        if self.guard.failing() is None:
            from edgeagent.store.thumbs import make_thumbnail

            self.guard.write(lambda: self.guard.store.put_thumbnail(
                name, rid, result.status, make_thumbnail(frame.rgb, result), time=frame.captured_at), data=False)
        return rid
