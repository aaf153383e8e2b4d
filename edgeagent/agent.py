"""The daemon: one :class:`Agent` assembles the stages, runs them on a schedule and stops cleanly.

Order of work (each step fails fast with the error class of its stage):

``init_config`` → ``init_reference`` (:meth:`ReferenceBundle.load`) → ``init_models``
(:func:`load_pointmap_source`: a bad model stops start-up) → ``init_retrieval`` (``Retriever`` +
``ViewCache``) → ``init_densify`` (the multi-view-stereo :class:`Densifier` for pnp clouds, unless
``registration.densify = "none"``) → ``init_database`` (:class:`Store`, integrity check, migrations, cameras) →
``init_notify`` (the outbox sender's sinks, :mod:`edgeagent.notify`) → ``init_alarms`` (:class:`AlarmMonitor`
resumed from the store) → ``init_http`` (the read-only metrics endpoint) → ``READY=1`` → ``start_readers`` (one
:class:`CameraReader` per enabled camera, each in its own process) → ``start_scheduler`` (camera ticks on a
:class:`~edgeagent.schedule.TickScheduler`: a bounded pool of workers, never two ticks of one camera at once,
fair across cameras, every skipped tick counted with its reason; APScheduler for retention and the
heartbeat) → ``start_notify`` (the outbox sender thread) → ``start_http``.

One stop event ends everything: SIGTERM/SIGINT set it, :meth:`Agent.stop` shuts the scheduler down,
kills the grabbers and closes the database within :data:`STOP_TIMEOUT_S`.

Per camera tick: the reader's newest frame → retrieval (cached per camera in a ``ViewCache``,
re-retrieved when the view changes or the last registration failed) → ``register_frame`` →
(``Densifier.densify``: the pnp cloud made dense) → ``Store.add_registration`` → alarms. Pointmap inference is serialised on one lock (one ONNX Runtime
session); a tick runs on one of ``registration.workers`` worker threads (default: one per CPU), so that
cameras share the cores in turn instead of all slowing down together. A database write failure raises ``store_failing`` (once writes work
again the monitor and the store are reconciled) and never stops the daemon. A camera whose job keeps
crashing is suspended with a growing cool-down (:class:`RestartLimit`) instead of spinning.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import logging
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from edgeagent import __version__
from edgeagent.config import CameraConfig, Config
from edgeagent.errors import ConfigError, EdgeAgentError, RetrievalError, StoreError
from edgeagent.redact import redact

if TYPE_CHECKING:
    from apscheduler.schedulers.background import BackgroundScheduler

    from edgeagent.capture.health import CameraStats, Frame
    from edgeagent.config import CaptureConfig
    from edgeagent.densify.live import Densifier
    from edgeagent.http import MetricsServer
    from edgeagent.monitor import AlarmMonitor, Event
    from edgeagent.notify import OutboxSender
    from edgeagent.pointmap.base import PairPointmaps, PointmapSource
    from edgeagent.retrieval.retriever import Retriever, ViewCache
    from edgeagent.schedule import TickScheduler
    from edgeagent.sdnotify import Notifier
    from edgeagent.store import Store
    from edgeagent.store.beat import BeatFile
    from edgeagent.store.lock import InstanceLock
    from edgeagent.survey.bundle import ReferenceBundle

__all__ = ["Agent", "AgentMetrics", "FrameReader", "RestartLimit", "LockedSource", "STOP_TIMEOUT_S", "HEARTBEAT_S"]

log = logging.getLogger(__name__)

#: Seconds :meth:`Agent.stop` may take (systemd's TimeoutStopSec is larger).
STOP_TIMEOUT_S = 10.0
#: Seconds between heartbeats (camera_state rows, agent row, sd_notify STATUS/WATCHDOG).
HEARTBEAT_S = 5.0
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


class FrameReader(Protocol):
    """What the agent needs of a camera reader (:class:`edgeagent.capture.CameraReader`, or a test's)."""

    alive: bool
    last_progress: float

    def start(self) -> None: ...

    def stop(self, timeout: float = ...) -> None: ...

    def latest(self) -> Frame | None: ...

    def stats(self) -> CameraStats: ...


ReaderFactory = Callable[["CameraConfig", "CaptureConfig"], FrameReader]


class LockedSource:
    """A pointmap source whose ``infer`` runs under one lock: one inference at a time, whichever camera."""

    def __init__(self, source: PointmapSource, lock: threading.Lock | None = None):
        self.source = source
        self.lock = lock or threading.Lock()
        self.name = getattr(source, "name", type(source).__name__)
        self.wait_ms: deque[float] = deque(maxlen=LATENCY_SAMPLES)

    def infer(self, frame_rgb: np.ndarray, survey_rgb: np.ndarray, *, survey_name: str | None = None) -> PairPointmaps:
        t0 = time.perf_counter()
        with self.lock:
            self.wait_ms.append(1e3 * (time.perf_counter() - t0))
            return self.source.infer(frame_rgb, survey_rgb, survey_name=survey_name)

    def __getattr__(self, item: str) -> Any:
        return getattr(self.source, item)


@dataclass
class _CameraRun:
    """One camera's run state. ``reader`` is swapped by the heartbeat (restart) while the camera's job
    reads it: both go through :attr:`lock`, and a tick works on the reader it took at its start."""

    cfg: CameraConfig
    reader: FrameReader | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)
    last_index: int = -1
    survey_names: list[str] = field(default_factory=list)
    last_tick: float = 0.0  # monotonic, start of the last tick
    ticks: int = 0
    no_frame: int = 0  # ticks that found no new frame
    same_view: int = 0  # ticks whose frame showed the view last described: no descriptor, no retrieval
    missed: int = 0  # ticks the scheduler skipped (TickScheduler's reasons: busy, stale, late)
    crashes: int = 0
    reader_restarts: int = 0
    lost: int = 0  # registrations made but not saved (store failure)
    registrations: dict[str, int] = field(default_factory=lambda: {"ok": 0, "rejected": 0, "failed": 0})
    limit: RestartLimit = field(default_factory=RestartLimit)
    reader_limit: RestartLimit = field(default_factory=lambda: RestartLimit(max_restarts=3, window_s=3600.0))


@dataclass
class AgentMetrics:
    """Counters and latency samples (ms, per stage) since start, for the soak bench and status."""

    latencies_ms: dict[str, deque[float]] = field(default_factory=dict)
    store_failures: int = 0
    #: Registrations made but not saved (the store failed): logged at ERROR as LOST, never as ok.
    registrations_lost: int = 0
    heartbeats: int = 0
    watchdog_skipped: int = 0
    #: Also called with each sample (the /metrics tick histograms), when set.
    hook: Callable[[str, float], None] | None = None

    def add(self, stage: str, ms: float) -> None:
        self.latencies_ms.setdefault(stage, deque(maxlen=LATENCY_SAMPLES)).append(float(ms))
        if self.hook is not None:
            self.hook(stage, float(ms))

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


class Agent:
    """The daemon. ``Agent(cfg).run()`` blocks until SIGTERM/SIGINT; tests use :meth:`initialise`,
    :meth:`start` and :meth:`stop` directly.

    ``notifier``: an :class:`edgeagent.sdnotify.Notifier` (default: from ``$NOTIFY_SOCKET``).
    ``reader_factory(camera_cfg, capture_cfg)``: builds a camera reader (default :class:`CameraReader`).

    Threads: the tick workers (:class:`~edgeagent.schedule.TickScheduler`), the heartbeat, retention. Shared state has one owner lock each:
    the monitor ``_monitor_lock``, a camera's reader its ``_CameraRun.lock``, the store's outage flag
    ``_dirty_lock``; the bundle, retriever and config are read-only after :meth:`initialise`.
    """

    def __init__(self, cfg: Config, *, notifier: Notifier | None = None, reader_factory: ReaderFactory | None = None):
        self.cfg = cfg
        self.stop_event = threading.Event()
        self.metrics = AgentMetrics()
        self.started_at = time.time()
        self.bundle: ReferenceBundle | None = None
        self.sitemodel: Any = None  # edgeagent.sitemodel.live.LiveSiteModel when [sitemodel] enabled
        self.source: LockedSource | None = None
        self.retriever: Retriever | None = None
        self.view_cache: ViewCache | None = None
        self.densifier: Densifier | None = None
        self.store: Store | None = None
        self.monitor: AlarmMonitor | None = None
        self.scheduler: BackgroundScheduler | None = None
        self.ticks: TickScheduler | None = None
        self.sender: OutboxSender | None = None
        self.http: MetricsServer | None = None
        self._notifier = notifier
        self._reader_factory = reader_factory
        self._cams: dict[str, _CameraRun] = {c.name: _CameraRun(c) for c in cfg.cameras}
        self._monitor_lock = threading.Lock()
        self._dirty_lock = threading.Lock()
        self._store_dirty = False
        self._store_failing_since: float | None = None
        self._store_error: str | None = None
        self._last_heartbeat = 0.0
        self._watchdog_s: float | None = None
        self._ready = False
        self._stopped = False
        # Every key exists from the start: job threads only assign, stop() iterates.
        self._in_tick: dict[str, bool] = dict.fromkeys(self._cams, False)
        self._instance_lock: InstanceLock | None = None
        self._beat_file: BeatFile | None = None
        self._beat_file_failed = False
        self._started_mono = time.monotonic()
        self.config_hash = _config_hash(cfg)

    # ------------------------------------------------------------------ init
    def init_config(self) -> None:
        """Check what the config alone cannot (the reference path is set, the state folder exists)."""
        cfg = self.cfg
        if not cfg.site.reference:
            raise ConfigError(f"{cfg.source or 'config'}: site.reference: the daemon needs a reference bundle (make one with `edgeagent survey build`)")
        if not cfg.cameras:
            log.warning("no [[cameras]] configured: the daemon only keeps its heartbeat")
        db = cfg.database_path
        try:
            db.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"{cfg.source or 'config'}: storage: cannot create {db.parent}: {exc}") from None
        # One daemon per database, checked before anything slow is loaded (StoreError naming the PID).
        from edgeagent.store.lock import InstanceLock

        self._instance_lock = InstanceLock(db).acquire()
        # The heartbeat that survives a full disk (the database row may not): made now, while there is room.
        from edgeagent.store.beat import BeatFile

        try:
            self._beat_file = BeatFile(db).open()
        except OSError as exc:
            log.warning("%s: cannot create the heartbeat file (%s); status relies on the database row alone",
                        db.with_name(db.name + ".beat"), exc.strerror)
        if self._notifier is None:
            from edgeagent.sdnotify import Notifier

            self._notifier = Notifier()
        from edgeagent.sdnotify import watchdog_interval_s

        self._watchdog_s = watchdog_interval_s()

    def init_reference(self) -> None:
        """Check every file of the reference bundle against its checksums, then load it (BundleError
        naming the file on any problem: a corrupt bundle stops start-up, it never half-works)."""
        from edgeagent.survey.bundle import ReferenceBundle

        t0 = time.perf_counter()
        root = Path(self.cfg.site.reference).expanduser()
        self.bundle = ReferenceBundle.load(root, hashes=True)
        checked = self.bundle.checked
        for note in checked.notes:
            log.warning("reference bundle %s: %s", root, note)
        log.info("reference bundle %s: %d survey images, %d files verified (%.1f s)", self.bundle.root,
                 len(self.bundle.image_names), checked.files, time.perf_counter() - t0)

    def init_models(self) -> None:
        """Load the pointmap source (``none`` -> None); a bad model fails start-up with ModelError."""
        from edgeagent.pointmap.base import load_pointmap_source

        source = load_pointmap_source(self.cfg.pointmap)
        self.source = LockedSource(source) if source is not None else None
        if self.source is not None:
            log.info("pointmap source: %s", self.source.name)

    def init_retrieval(self) -> None:
        """Survey-image retrieval over the bundle, and the per-camera view cache."""
        from edgeagent.retrieval.retriever import Retriever, ViewCache

        r = self.cfg.retrieval
        self.retriever = Retriever(self.bundle, top_k=r.top_k, rerank=r.rerank)
        self.view_cache = ViewCache(self.retriever.matrix, self.retriever.names, r.reretrieve_below)

    def init_densify(self) -> None:
        """The densifier that turns pnp's sparse clouds into dense ones (``registration.densify``)."""
        reg = self.cfg.registration
        if reg.densify != "mvs" or reg.method != "pnp":
            return
        from edgeagent.densify.cloud import DenseParams
        from edgeagent.densify.live import Densifier

        self.densifier = Densifier(self.bundle, DenseParams.from_config(reg), keep_per_camera=reg.densify_keep_per_camera,
                                   max_age_s=reg.densify_max_age_s, voxel_m=reg.voxel_m, max_points=reg.max_points,
                                   aoi=tuple(self.cfg.site.aoi))
        log.info("densify: multi-view stereo at %d px, %d planes, up to %d sources", reg.densify_long_side,
                 reg.densify_planes, reg.densify_sources)

    def init_database(self) -> None:
        """Open (create, check, migrate) the database and record the cameras."""
        from edgeagent.store.db import Store

        self.store = Store.open(self.cfg.database_path)
        self.store.outbox_max = self.cfg.storage.outbox_max_events
        for run in self._cams.values():
            self.store.upsert_camera(run.cfg)
            self.store.set_camera_state(run.cfg.name, "reconnecting" if run.cfg.enabled else "disabled", frames=0, rejected_frames=0)
        log.info("database %s", self.cfg.database_path)
        if self.cfg.sitemodel.enabled:
            from edgeagent.sitemodel.live import LiveSiteModel, params_from_config

            self.sitemodel = LiveSiteModel.open(self.store, tuple(self.cfg.site.aoi), params_from_config(self.cfg.sitemodel),
                                                self.cfg.sitemodel.save_every_s, None if self.bundle is None else self.bundle.points_xyz,
                                                notify_min_m3=self.cfg.sitemodel.notify_min_m3)

    def init_alarms(self) -> None:
        """The alarm monitor, resumed from the store's active alarms and baselines."""
        from edgeagent.monitor import AlarmMonitor, reconcile

        now = time.time()
        self.monitor = AlarmMonitor.from_store(self.cfg.alarms, self.cfg.cameras, self.store, now,
                                              registration=self.cfg.registration)
        reconcile(self.store, self.monitor, now)

    def init_notify(self) -> None:
        """The outbox sender for the ``[[notify]]`` sinks; their cursors are registered now, before any
        alarm of this run is written, so a sink configured for the first time gets those too."""
        if not self.cfg.notify:
            self.store.set_sinks([])
            return
        from edgeagent.notify import OutboxSender

        self.sender = OutboxSender.from_config(self.store, self.cfg.notify, self.cfg.site.name)
        self.store.set_sinks([s.name for s in self.sender.sinks])
        log.info("notify: %s", ", ".join(s.name for s in self.sender.sinks))

    def init_http(self) -> None:
        """The read-only metrics endpoint (``[http] listen``; ``""`` = off); started by :meth:`start`."""
        if not self.cfg.http.listen:
            return
        from edgeagent.http import MetricsServer, build_registry, snapshot_dict
        from edgeagent.http.metrics import read_snapshot

        registry, ticks = build_registry(self.cfg, self.camera_counters)
        self.metrics.hook = ticks.observe
        self.http = MetricsServer(self.cfg.http.listen, registry, lambda: snapshot_dict(read_snapshot(self.cfg)))

    def initialise(self) -> None:
        """Every ``init_*`` in order, then ``READY=1`` (bundle, models and database are loaded)."""
        self.init_config()
        self.init_reference()
        self.init_models()
        self.init_retrieval()
        self.init_densify()
        self.init_database()
        self.init_notify()
        self.init_alarms()
        self.init_http()
        self._ready = True
        self._notifier.ready(self.status_line())

    # ------------------------------------------------------------------ start
    def start_readers(self) -> None:
        """One reader per enabled camera (each streams in its own child process)."""
        for run in self._cams.values():
            if run.cfg.enabled:
                reader = self._make_reader(run.cfg)
                reader.start()
                with run.lock:
                    run.reader = reader

    def _make_reader(self, cam: CameraConfig) -> FrameReader:
        if self._reader_factory is not None:
            return self._reader_factory(cam, self.cfg.capture)
        from edgeagent.capture.reader import CameraReader

        return CameraReader(cam, self.cfg.capture)

    def start_scheduler(self) -> None:
        """Camera ticks on the :class:`TickScheduler` (``registration.workers`` threads, 0 = one per CPU);
        APScheduler jobs for retention and the heartbeat."""
        from apscheduler.executors.pool import ThreadPoolExecutor
        from apscheduler.schedulers.background import BackgroundScheduler

        from edgeagent.schedule import TickScheduler, default_workers

        cams = [r for r in self._cams.values() if r.cfg.enabled]
        workers = self.cfg.registration.workers or default_workers(len(cams))
        ticks = TickScheduler(self._camera_job, workers=max(1, workers), stop=self.stop_event)
        mono = time.monotonic()
        for i, run in enumerate(cams):
            # First tick soon, staggered over the interval so that cameras of one interval do not all
            # come due together (the pool would serve them in turn anyway, but later ones would wait).
            ticks.add(run.cfg.name, run.cfg.interval_s, first_due=mono + 2.0 + run.cfg.interval_s * i / max(1, len(cams)))
        sched = BackgroundScheduler(executors={"default": ThreadPoolExecutor(max_workers=3)}, timezone="UTC")
        start = time.time()
        sched.add_job(self._retention_job, "interval", id="retention", seconds=self.cfg.storage.retention_interval_s,
                      coalesce=True, max_instances=1, misfire_grace_time=60, next_run_time=_utc(start + 30.0))
        # The heartbeat carries WATCHDOG=1: at least as often as systemd's advised period (WATCHDOG_USEC / 2).
        beat_s = min(HEARTBEAT_S, self._watchdog_s) if self._watchdog_s else HEARTBEAT_S
        sched.add_job(self._heartbeat_job, "interval", id="heartbeat", seconds=beat_s,
                      coalesce=True, max_instances=1, misfire_grace_time=max(1, int(beat_s)), next_run_time=_utc(start + 0.5))
        logging.getLogger("apscheduler").setLevel(logging.ERROR)
        sched.start()
        self.scheduler = sched
        ticks.start()
        self.ticks = ticks
        log.info("camera ticks on %d worker thread(s)", ticks.workers)

    def start(self) -> None:
        """Readers, then the scheduler (call :meth:`initialise` first)."""
        if not self._ready:
            raise EdgeAgentError("Agent.start(): call initialise() first")
        self._started_mono = time.monotonic()
        self.start_readers()
        self.start_scheduler()
        if self.sender is not None:
            self.sender.start()
        if self.http is not None:
            try:
                self.http.start()
            except ConfigError as exc:
                # Metrics are for IT's dashboards; alarms and registrations must not stop for a taken port.
                log.error("%s; running without the metrics endpoint", exc)
                self.http = None
        log.info("started: %s", self.status_line())

    def run(self) -> int:
        """Initialise, start, and block until SIGTERM/SIGINT (or :attr:`stop_event`); then stop. Returns 0."""
        previous: dict[int, Any] = {}  # signal handlers as signal.signal returns them
        main = threading.current_thread() is threading.main_thread()

        def install() -> None:
            for sig in (signal.SIGTERM, signal.SIGINT):
                old = signal.signal(sig, self._on_signal)
                previous.setdefault(sig, old)

        # pycolmap's glog installs its own SIGTERM handler (print a stack trace, abort) when imported:
        # import it first, then ours, and once more after start-up in case another library did the same.
        with contextlib.suppress(ImportError):
            import pycolmap  # noqa: F401
        if main:
            install()
        try:
            self.initialise()
            self.start()
            if main:
                install()
            while not self.stop_event.wait(1.0):
                pass
        finally:
            self.stop()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        return 0

    def _on_signal(self, signum: int, _frame: object) -> None:
        log.info("received %s: stopping", signal.Signals(signum).name)
        self.stop_event.set()

    # ------------------------------------------------------------------ stop
    def stop(self, timeout: float = STOP_TIMEOUT_S) -> None:
        """Stop everything within ``timeout`` seconds: scheduler, readers, database. Idempotent."""
        if self._stopped:
            return
        self._stopped = True
        deadline = time.monotonic() + timeout
        self.stop_event.set()
        if self._notifier is not None:
            self._notifier.stopping("stopping")
        if self.scheduler is not None:
            with contextlib.suppress(Exception):
                self.scheduler.shutdown(wait=False)
        if self.ticks is not None:
            self.ticks.stop()
        for run in self._cams.values():
            with run.lock:
                reader = run.reader
            if reader is not None:
                reader.stop(timeout=max(0.5, min(3.0, deadline - time.monotonic())))
        # A tick may be inside registration; it checks the stop event before writing. Give it a moment.
        while time.monotonic() < deadline - 2.0 and self._jobs_running():
            time.sleep(0.1)
        if self.http is not None:
            with contextlib.suppress(Exception):
                self.http.stop()
        if self.sender is not None:
            # Before the database closes; whatever it has not sent stays in the outbox for the next start.
            self.sender.stop(timeout=max(0.5, min(3.0, deadline - time.monotonic() - 1.0)))
        if self.sitemodel is not None:
            self.sitemodel.close()
        if self.store is not None:
            try:
                self._beat_store(time.time(), "stopped")
            except StoreError as exc:
                log.warning("final heartbeat not saved: %s", exc)
            with contextlib.suppress(Exception):
                self.store.close()
        if self._beat_file is not None:
            self._beat_file.close(remove=True)  # before the lock goes: a stopped daemon has no heartbeat
        if self._instance_lock is not None:
            self._instance_lock.release()
        log.info("stopped")

    def _jobs_running(self) -> bool:
        return any(self._in_tick.values())

    # ------------------------------------------------------------------ jobs
    def _camera_job(self, name: str, due: float | None = None) -> None:
        """One scheduled tick (``due``: when it was due, monotonic s); a crash counts toward the camera's
        restart limit."""
        run = self._cams[name]
        now = time.monotonic()
        if self.stop_event.is_set() or run.limit.suspended(now):
            return
        run.last_tick = now
        self._in_tick[name] = True
        try:
            self.process_tick(name, due=due)
            run.limit.success()
        except Exception as exc:  # noqa: BLE001 - one camera's bug must not stop the others
            run.crashes += 1
            wait = run.limit.failure(time.monotonic())
            log.error("camera %s: tick failed: %s%s", name, redact(f"{type(exc).__name__}: {exc}"),
                      f"; suspended for {wait:.0f} s (too many failures)" if wait else "", exc_info=True)
        finally:
            self._in_tick[name] = False

    def process_tick(self, name: str, *, due: float | None = None) -> int | None:
        """One registration of camera ``name`` from its newest frame; returns the registration id (or None).

        Called by the camera's job; public so that tests and the pipeline bench can drive it directly.
        ``due``: when the tick was due (monotonic s): the timings then hold ``queue`` (due to start) and
        ``e2e`` (due to stored row), the end-to-end latency the soak bench reports.
        """
        t_start = time.monotonic()
        from edgeagent.registration import RegistrationResult, register_frame

        run = self._cams[name]
        run.ticks += 1
        with run.lock:
            reader = run.reader
        frame = reader.latest() if reader is not None else None
        if frame is None or frame.index == run.last_index:
            run.no_frame += 1
            return None
        run.last_index = frame.index
        # How old the newest frame already is when the tick starts (capture latency + sampling).
        timings: dict[str, float] = {"frame_age": 1e3 * max(0.0, time.time() - frame.captured_at)}
        t_all = time.perf_counter()
        # pnp: the frame's SIFT once, for the pose and for ranking the retrieved views (by pnp's own
        # matches) instead of a second SIFT and matching inside retrieval's re-ranking.
        one_sift = self.cfg.registration.method == "pnp"
        feats = None
        if one_sift:
            from edgeagent.registration.pnp import sift_features

            feats = sift_features(frame.rgb)
            timings["features"] = 1e3 * (time.perf_counter() - t_all)
        t0 = time.perf_counter()
        new_desc = None
        try:
            new_desc = self._retrieve(name, run, frame.rgb, rerank=not one_sift)
        except RetrievalError as exc:
            run.survey_names = []
            retrieval_error: str | None = str(exc)
        else:
            retrieval_error = None
        timings["retrieval"] = 1e3 * (time.perf_counter() - t0)
        if self.stop_event.is_set():
            return None
        t0 = time.perf_counter()
        if retrieval_error is not None or not run.survey_names:
            # Stored like any failed frame, so that the dashboard shows why and registration_failing can rise.
            result = RegistrationResult(status="failed", method=self.cfg.registration.method,
                                        reason=f"retrieval failed: {retrieval_error or 'no survey image'}")
        elif one_sift:
            result = self._register_pnp(frame.rgb, run.survey_names, feats)
            if new_desc is not None and result.survey_image in run.survey_names:
                # Retrieved this tick: cache the view pnp matched best, and try it first from now on.
                self.view_cache.choose(name, result.survey_image, new_desc)
                run.survey_names = [result.survey_image] + [n for n in run.survey_names if n != result.survey_image]
        else:
            result = register_frame(frame.rgb, self.bundle, run.survey_names, self.cfg, self.source)
        timings["registration"] = 1e3 * (time.perf_counter() - t0)
        if self.densifier is not None and result.ok and not self.stop_event.is_set():
            t0 = time.perf_counter()
            try:
                result = self.densifier.densify(name, frame.rgb, result, now=frame.captured_at)
            except Exception as exc:  # noqa: BLE001 - a densify bug must not cost the registration
                log.error("camera %s: densify failed, keeping the sparse cloud: %s", name, redact(f"{type(exc).__name__}: {exc}"),
                          exc_info=True)
                result = dataclasses.replace(result, extras={**result.extras, "densify": {
                    "points": 0, "sources": [], "time_s": 0.0, "reason": f"failed: {type(exc).__name__}: {exc}"}})
            timings["densify"] = 1e3 * (time.perf_counter() - t0)
        if not result.ok:
            # A failure with the cached survey image may mean the view moved: choose again next time.
            self.view_cache.forget(name)
            run.survey_names = []
        run.registrations[result.status] = run.registrations.get(result.status, 0) + 1
        merged = {**result.timings_ms, **timings}
        if self.stop_event.is_set():
            return None
        t0 = time.perf_counter()
        rid, store_error = self._store_attempt(
            lambda: self.store.add_registration(name, dataclasses.replace(result, timings_ms=merged), time=frame.captured_at))
        merged["store"] = 1e3 * (time.perf_counter() - t0)
        merged["total"] = 1e3 * (time.perf_counter() - t_all)
        if due is not None:
            merged["queue"] = 1e3 * max(0.0, t_start - due)
            merged["e2e"] = 1e3 * max(0.0, time.monotonic() - due)
        for stage, ms in merged.items():
            self.metrics.add(stage, ms)
        with self._monitor_lock:
            events = self.monitor.observe_registration(name, result, time.time())
        self._write_events(events)
        if store_error is not None:
            # Made but not stored: say so plainly (and count it), never as a registration that happened.
            run.lost += 1
            self.metrics.registrations_lost += 1
            log.error("camera %s: registration %s LOST (not saved: %s)", name, result.status, store_error)
            return None
        if self.sitemodel is not None:
            self.sitemodel.observe(name, result, frame.captured_at)  # never raises; ok results only
        log.info("camera %s: registration %s%s (%d inliers, %.0f ms)", name, result.status,
                 f" ({redact(result.reason)})" if result.reason else "", result.n_inliers or 0, merged["total"])
        # Last, once the registration is stored and observed: the camera's view for the dashboard, one
        # small JPEG per camera, replaced each time. Not while the store is failing: replacing a JPEG on a
        # full disk frees and takes pages that registrations need, and the view can wait.
        if self.store_failing() is None:
            from edgeagent.store.thumbs import make_thumbnail
            self._store_write(lambda: self.store.put_thumbnail(
                name, rid, result.status, make_thumbnail(frame.rgb, result), time=frame.captured_at), data=False)
        return rid

    def _retrieve(self, name: str, run: _CameraRun, frame_rgb: np.ndarray, *, rerank: bool = True) -> np.ndarray | None:
        """Keep ``run.survey_names`` (top-k, best first) for this frame: cached while the view holds.

        ``rerank=False``: cosine ranking only (pnp ranks the views by its own matches). Returns the frame's
        descriptor when it retrieved anew this tick, else None. A frame whose thumbnail shows the view
        of the frame last described costs no descriptor at all (``same_view`` counts those ticks).
        """
        from edgeagent.retrieval.retriever import view_thumbnail

        thumb = view_thumbnail(frame_rgb)
        if run.survey_names and self.view_cache.same_view(name, thumb):
            run.same_view += 1
            return None
        desc = self.retriever.describe(frame_rgb)
        self.view_cache.remember_view(name, thumb)
        decision = self.view_cache.check(name, desc)
        if not (decision.retrieve or not run.survey_names):
            return None
        cands = self.retriever.query(frame_rgb, desc) if rerank else self.retriever.rank(desc)
        run.survey_names = [c.name for c in cands]
        if run.survey_names:
            self.view_cache.choose(name, run.survey_names[0], desc)
        if decision.view_changed:
            log.info("camera %s: view changed, now matched to %s", name, run.survey_names[:1])
        return desc

    def _register_pnp(self, frame_rgb: np.ndarray, names: list[str], feats: Any) -> Any:
        """pnp on the retrieved views with the frame's features computed once (``register_frame``'s pnp
        path, plus ``frame_features`` and the views ranked by pnp's own matches)."""
        from edgeagent.registration import RegistrationResult, survey_view
        from edgeagent.registration.pnp import METHOD, register_pnp

        try:
            views = [survey_view(self.bundle, n) for n in names]
        except Exception as exc:  # noqa: BLE001 - a bundle problem is this frame's failure, not the daemon's
            return RegistrationResult(status="failed", method=METHOD, reason=f"survey image unusable: {exc}",
                                      survey_image=names[0] if names else None)
        return register_pnp(frame_rgb, views, self.cfg.registration, aoi=self.cfg.site.aoi, frame_features=feats,
                            rank_views=True)

    def _mark_dirty(self, exc: StoreError | None = None) -> None:
        """A write failed: the alarms need re-aligning later, and the outage starts now (if it had not)."""
        with self._dirty_lock:
            self._store_dirty = True
            if exc is not None:
                if self._store_failing_since is None:
                    self._store_failing_since = time.time()
                self._store_error = str(exc)

    def _store_works(self) -> None:
        """A data write succeeded: the outage (if any) is over."""
        with self._dirty_lock:
            self._store_failing_since = None
            self._store_error = None

    def store_failing(self) -> tuple[float, str] | None:
        """``(since, reason)`` while database writes fail (UNIX s, the last StoreError), else None."""
        with self._dirty_lock:
            if self._store_failing_since is None:
                return None
            return self._store_failing_since, self._store_error or ""

    def _take_dirty(self) -> bool:
        """True once per outage: the caller that takes it re-aligns the alarms (and puts it back on failure)."""
        with self._dirty_lock:
            dirty, self._store_dirty = self._store_dirty, False
        return dirty

    def _store_write(self, write: Callable[[], Any], *, data: bool = True) -> Any:
        """Run one store write; a StoreError feeds ``store_failing`` and returns None instead of raising.

        ``data``: a write of pipeline data (a registration) whose success also counts as "the store
        works" for the alarm and ends "store failing since"; heartbeat writes (in-place row updates that
        can succeed on a full disk) and retention (a run that deletes nothing commits on a full disk
        too: :meth:`_retention_job` counts only one that deleted rows) only report failures.
        """
        return self._store_attempt(write, data=data)[0]

    def _store_attempt(self, write: Callable[[], Any], *, data: bool = True) -> tuple[Any, StoreError | None]:
        """:meth:`_store_write`, returning ``(value, None)`` or ``(None, the StoreError)``."""
        try:
            value = write()
        except StoreError as exc:
            self.metrics.store_failures += 1
            self._mark_dirty(exc)
            log.error("%s", exc)
            with self._monitor_lock:
                events = self.monitor.observe_store(False, time.time(), str(exc))
            self._write_events(events, quiet=True)
            return None, exc
        if data:
            self._store_success()
        return value, None

    def _store_success(self) -> None:
        """A write that proves the store works again: end the outage, clear the alarm, re-align."""
        from edgeagent.monitor import reconcile

        self._store_works()
        with self._monitor_lock:
            events = self.monitor.observe_store(True, time.time())
        self._write_events(events, quiet=True)
        if self._take_dirty():
            try:
                with self._monitor_lock:
                    raised, cleared = reconcile(self.store, self.monitor, time.time())
                log.info("database writes work again; alarms re-aligned (%d raised, %d cleared)", raised, cleared)
            except StoreError as exc:
                self._mark_dirty(exc)
                log.warning("re-aligning alarms after a database outage failed: %s", exc)

    def _write_events(self, events: list[Event], *, quiet: bool = False) -> None:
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
            if self.sender is not None:
                self.sender.wake()
        except StoreError as exc:
            # The monitor holds the truth; reconcile() writes it once the database works again.
            self._mark_dirty(exc)
            if not quiet:
                self.metrics.store_failures += 1
                with self._monitor_lock:
                    more = self.monitor.observe_store(False, time.time(), str(exc))
                with contextlib.suppress(StoreError):
                    write_events(self.store, more)

    def _retention_job(self) -> None:
        if self.stop_event.is_set():
            return
        st = self.cfg.storage
        t0 = time.perf_counter()
        report = self._store_write(lambda: self.store.apply_retention(st.keep_clouds, st.keep_days), data=False)
        if report is not None and (report.cloud_ids or report.registration_ids or report.alarm_ids):
            self._store_success()  # it deleted rows, which needs room in the WAL: the store works
        if report is not None:
            with contextlib.suppress(StoreError):
                self.store.checkpoint("PASSIVE")
            self.metrics.add("retention", 1e3 * (time.perf_counter() - t0))

    def _heartbeat_job(self) -> None:
        from edgeagent.monitor import StreamObservation

        if self.stop_event.is_set():
            return
        now = time.time()
        mono = time.monotonic()
        events: list[Event] = []
        sched = self.ticks.stats() if self.ticks is not None else {}
        for name, run in self._cams.items():
            if not run.cfg.enabled or run.reader is None:
                continue
            reader = self._supervise_reader(run, mono)
            s = reader.stats()
            self._store_write(lambda s=s: self.store.save_camera_stats(s), data=False)
            if name in sched:  # the achieved interval and skipped ticks, for status and the dashboard
                t = sched[name]
                self._store_write(lambda s=s, t=t, run=run: self.store.save_schedule(
                    s.camera, s.state, interval_s=run.cfg.interval_s, achieved_interval_s=t["achieved_interval_s"],
                    ticks=run.ticks, skipped=t["skipped"]), data=False)
            obs = StreamObservation.from_stats(s)
            with self._monitor_lock:
                events += self.monitor.observe_stream(name, obs, now)
        self._write_events(events)
        status = self.status_line()
        self._store_write(lambda: self._beat_store(now, status), data=False)
        self._beat_to_file(now, status)
        self.metrics.heartbeats += 1
        self._last_heartbeat = mono
        self._notifier.status(status)
        problem = self.progress_problem(mono)
        if problem is None:
            self._notifier.watchdog()
        else:
            self.metrics.watchdog_skipped += 1
            log.warning("not sending WATCHDOG=1: %s", problem)

    def _beat_store(self, now: float, status: str) -> None:
        self.store.beat(os.getpid(), __version__, self.config_hash, self.cfg.site.name, status, time=now)

    def _beat_to_file(self, now: float, status: str) -> None:
        """The heartbeat and the store's state in ``<database>.beat``, which readers see even when the
        database row cannot be written (:mod:`edgeagent.store.beat`)."""
        if self._beat_file is None:
            return
        failing = self.store_failing()
        info = {"pid": os.getpid(), "version": __version__, "started": self.started_at, "beat": now,
                "site_name": self.cfg.site.name, "status": status,
                "store_failing_since": failing[0] if failing else None, "store_error": failing[1] if failing else None}
        try:
            self._beat_file.write(info)
        except OSError as exc:
            if not self._beat_file_failed:  # once, not every 5 s
                log.warning("%s: heartbeat not written: %s", self._beat_file.path, exc)
            self._beat_file_failed = True
        else:
            self._beat_file_failed = False

    def _supervise_reader(self, run: _CameraRun, mono: float) -> FrameReader:
        """Restart a reader whose supervisor died, within its restart limit; returns the current reader.

        Only the heartbeat thread swaps readers; the swap is under ``run.lock`` so a tick never sees a
        half-made one (it keeps using the reader it took, which simply has no new frame).
        """
        with run.lock:
            old = run.reader
        assert old is not None
        if old.alive or self.stop_event.is_set() or run.reader_limit.suspended(mono):
            return old
        wait = run.reader_limit.failure(mono)
        if wait:
            log.error("camera %s: reader keeps dying; next restart in %.0f s", run.cfg.name, wait)
            return old
        log.warning("camera %s: reader died; restarting it", run.cfg.name)
        run.reader_restarts += 1
        with contextlib.suppress(Exception):
            old.stop(timeout=1.0)
        new = self._make_reader(run.cfg)
        new.start()
        with run.lock:
            run.reader = new
        return new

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
        started = self._started_mono
        for name, run in self._cams.items():
            if not run.cfg.enabled:
                continue
            tick_bound = max(5 * run.cfg.interval_s, 120.0)
            last = run.last_tick or started
            if mono - last > tick_bound and not run.limit.suspended(mono):
                return f"camera {name}: no tick for {mono - last:.0f} s (bound {tick_bound:.0f} s)"
            with run.lock:
                reader = run.reader
            if reader is not None and mono - max(reader.last_progress, started) > reader_bound:
                return f"camera {name}: reader silent for {mono - reader.last_progress:.0f} s (bound {reader_bound:.0f} s)"
        return None

    def status_line(self) -> str:
        """One-line summary (systemd STATUS=, the agent row): cameras by state, registrations, alarms."""
        states: dict[str, int] = {}
        for run in self._cams.values():
            with run.lock:
                reader = run.reader
            if not run.cfg.enabled:
                st = "disabled"
            elif reader is None:
                st = "starting"
            else:
                st = reader.stats().state
            states[st] = states.get(st, 0) + 1
        regs = {k: sum(r.registrations.get(k, 0) for r in self._cams.values()) for k in ("ok", "rejected", "failed")}
        active = 0
        if self.monitor is not None:
            with self._monitor_lock:
                active = len(self.monitor.active())
        cams = ", ".join(f"{n} {s}" for s, n in sorted(states.items())) or "no cameras"
        lost = sum(r.lost for r in self._cams.values())
        return (f"{len(self._cams)} cameras ({cams}); registrations {regs['ok']} ok, {regs['rejected']} rejected, "
                f"{regs['failed']} failed" + (f", {lost} not saved" if lost else "") + f"; {active} alarm(s) active")

    def camera_counters(self) -> dict[str, dict[str, Any]]:
        """Per camera: ticks run, no-frame ticks, missed ticks (skipped by the scheduler) and ``skipped``
        by reason (busy, stale, late), ``interval_s`` and ``achieved_interval_s`` (median start-to-start of
        the last runs; None before two), crashes, reader restarts, registrations made (by status) and lost
        (made but not saved)."""
        sched = self.ticks.stats() if self.ticks is not None else {}
        out: dict[str, dict[str, Any]] = {}
        for name, r in self._cams.items():
            s = sched.get(name, {})
            out[name] = {"ticks": r.ticks, "no_frame": r.no_frame, "same_view": r.same_view, "missed": int(s.get("skipped_total", r.missed)),
                         "skipped": dict(s.get("skipped", {})), "interval_s": r.cfg.interval_s,
                         "achieved_interval_s": s.get("achieved_interval_s"), "crashes": r.crashes,
                         "reader_restarts": r.reader_restarts, "registrations": dict(r.registrations), "lost": r.lost}
        return out

    def reader(self, name: str) -> FrameReader | None:
        """The camera's current reader (None when disabled or not started)."""
        run = self._cams[name]
        with run.lock:
            return run.reader


def _utc(t: float) -> datetime:
    from datetime import UTC, datetime

    return datetime.fromtimestamp(t, tz=UTC)


def _config_hash(cfg: Config) -> str:
    if cfg.source and Path(cfg.source).is_file():
        data = Path(cfg.source).read_bytes()
    else:
        data = redact(repr(cfg)).encode()
    return hashlib.sha256(data).hexdigest()[:16]
