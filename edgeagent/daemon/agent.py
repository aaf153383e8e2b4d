"""The assembler: :class:`Agent` builds the daemon's parts in order, starts them, and stops them cleanly.

Order of work (each step fails fast with the error class of its stage):

``init_config`` (the instance lock, the heartbeat file, systemd) → ``init_reference``
(:meth:`ReferenceBundle.load`; the one AOI rule, :func:`~edgeagent.daemon.frame_path.with_site_aoi`) →
``init_models`` (:func:`load_pointmap_source`: a bad model stops start-up) → ``init_retrieval``
(:class:`~edgeagent.retrieval.camera_views.CameraViews`) → ``init_densify``
(:func:`~edgeagent.daemon.frame_path.make_densifier`) → ``init_database`` (:class:`Store`, integrity
check, migrations, cameras; the live site model) → ``init_notify`` (the outbox sender's sinks) →
``init_alarms`` (:class:`AlarmMonitor` resumed from the store, and the
:class:`~edgeagent.daemon.store_guard.StoreGuard` that owns it) → ``init_progress`` (with ``[progress] ifc``:
whether the plan is judged live; nothing is read yet) → ``init_http`` (the read-only metrics
endpoint) → ``READY=1`` → ``start_progress`` (the as-planned IFC read and placed on a thread of its own, then
judged after each site-model save: a large IFC does not hold ``READY=1``; a file that cannot be read raises an
alarm, never stops the daemon) → ``start_readers`` (:class:`~edgeagent.daemon.supervisor.Supervisor`: one
:class:`CameraReader` per enabled camera, each in its own process) → ``start_scheduler`` (camera ticks
on a :class:`~edgeagent.schedule.TickScheduler`; APScheduler for the heartbeat, retention and the site
model's saves) → the outbox sender thread → the HTTP endpoint.

The parts, each with its own state and lock (docs/architecture.md, "Threads and shared state"):
:class:`~edgeagent.daemon.camera.CameraPipeline` (the tick), :class:`StoreGuard` (the outage state and
every alarm/event write), :class:`Supervisor` (readers, heartbeat, watchdog),
:class:`~edgeagent.daemon.metrics.AgentMetrics` (counters and samples).

One stop event ends everything: SIGTERM/SIGINT set it, and :meth:`Agent.stop` stops the schedulers and
*joins* the tick workers before anything they use is closed: the readers, the sender, the site model
and, last, the database.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import signal
import threading
import time
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from edgeagent.config import Config
from edgeagent.daemon.camera import CameraPipeline, CameraRun, FrameReader, ReaderFactory
from edgeagent.daemon.frame_path import FramePath, LockedSource, make_densifier, with_site_aoi
from edgeagent.daemon.metrics import AgentMetrics
from edgeagent.daemon.supervisor import HEARTBEAT_S, Supervisor
from edgeagent.errors import ConfigError, EdgeAgentError, StoreError
from edgeagent.redact import redact

if TYPE_CHECKING:
    from apscheduler.schedulers.background import BackgroundScheduler

    from edgeagent.daemon.dense import DenseQueue
    from edgeagent.daemon.store_guard import StoreGuard
    from edgeagent.densify.live import Densifier
    from edgeagent.http import MetricsServer
    from edgeagent.monitor import AlarmMonitor
    from edgeagent.notify import OutboxSender
    from edgeagent.pointmap.base import PointmapSource
    from edgeagent.progress.live import LiveProgress
    from edgeagent.retrieval.camera_views import CameraViews
    from edgeagent.retrieval.retriever import Retriever
    from edgeagent.schedule import TickScheduler
    from edgeagent.sdnotify import Notifier
    from edgeagent.sitemodel.live import LiveSiteModel
    from edgeagent.store import Store
    from edgeagent.store.lock import InstanceLock
    from edgeagent.survey.bundle import ReferenceBundle

__all__ = ["Agent", "STOP_TIMEOUT_S"]

log = logging.getLogger("edgeagent.daemon")

#: Seconds :meth:`Agent.stop` may take (systemd's TimeoutStopSec is larger).
STOP_TIMEOUT_S = 10.0
#: Seconds between looks at the pointmap server's state (the pointmap_unavailable alarm).
POINTMAP_POLL_S = 2.0


class Agent:
    """The daemon. ``Agent(cfg).run()`` blocks until SIGTERM/SIGINT; tests use :meth:`initialise`,
    :meth:`start` and :meth:`stop` directly.

    ``notifier``: an :class:`edgeagent.sdnotify.Notifier` (default: from ``$NOTIFY_SOCKET``).
    ``reader_factory(camera_cfg, capture_cfg)``: builds a camera reader (default :class:`CameraReader`).
    The bundle, the retriever's index and the config are read-only after :meth:`initialise`.
    """

    def __init__(self, cfg: Config, *, notifier: Notifier | None = None, reader_factory: ReaderFactory | None = None):
        self.cfg = cfg
        self.stop_event = threading.Event()
        self.metrics = AgentMetrics()
        self.started_at = time.time()
        self.bundle: ReferenceBundle | None = None
        self.sitemodel: LiveSiteModel | None = None
        self.progress: LiveProgress | None = None
        #: The thread that reads the plan after READY=1 (:meth:`start_progress`); None when there is none to read.
        self.progress_loader: threading.Thread | None = None
        self._progress_due = False
        self._progress_lock = threading.Lock()
        self.source: PointmapSource | None = None
        self.retriever: Retriever | None = None
        self.views: CameraViews | None = None
        self.densifier: Densifier | None = None
        self.store: Store | None = None
        self.monitor: AlarmMonitor | None = None
        self.guard: StoreGuard | None = None
        self.pipeline: CameraPipeline | None = None
        self.dense: DenseQueue | None = None
        self.frame_path: FramePath | None = None
        self.scheduler: BackgroundScheduler | None = None
        self.ticks: TickScheduler | None = None
        self.sender: OutboxSender | None = None
        self.http: MetricsServer | None = None
        self._notifier = notifier
        self._reader_factory = reader_factory
        self._cams: dict[str, CameraRun] = {c.name: CameraRun(c) for c in cfg.cameras}
        self._ready = False
        self._stopped = False
        self._instance_lock: InstanceLock | None = None
        self._watchdog_s: float | None = None
        self.config_hash = _config_hash(cfg)
        self.supervisor: Supervisor | None = None

    # ------------------------------------------------------------------ init
    def init_config(self) -> None:
        """Check what the config alone cannot (the reference path is set, the state folder exists); take
        the instance lock; open the heartbeat file; find systemd."""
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
        if self._notifier is None:
            from edgeagent.sdnotify import Notifier

            self._notifier = Notifier()
        from edgeagent.sdnotify import watchdog_interval_s

        self._watchdog_s = watchdog_interval_s()
        self.supervisor = Supervisor(cfg, self._cams, self.metrics, self._notifier, reader_factory=self._reader_factory,
                                     status_line=self.status_line, ticks=lambda: self.ticks, started_at=self.started_at,
                                     config_hash=self.config_hash)
        # The heartbeat that survives a full disk (the database row may not): made now, while there is room.
        from edgeagent.store.beat import BeatFile

        try:
            self.supervisor.beat_file = BeatFile(db).open()
        except OSError as exc:
            log.warning("%s: cannot create the heartbeat file (%s); status relies on the database row alone",
                        db.with_name(db.name + ".beat"), exc.strerror)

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
        self.cfg = with_site_aoi(self.cfg, self.bundle)
        log.info("reference bundle %s: %d survey images, %d files verified (%.1f s)", self.bundle.root,
                 len(self.bundle.image_names), checked.files, time.perf_counter() - t0)

    def init_models(self) -> None:
        """Load the pointmap source (``none`` -> None); a bad model fails start-up with ModelError."""
        from edgeagent.pointmap.base import load_pointmap_source

        source = load_pointmap_source(self.cfg.pointmap)
        # A server model bounds its own requests in flight (pointmap.max_in_flight) with a deadline each:
        # one lock around it would make every camera wait behind the slowest request.
        self.source = source if source is None or hasattr(source, "health") else LockedSource(source)
        if self.source is not None:
            log.info("pointmap source: %s", self.source.name)

    def init_retrieval(self) -> None:
        """Survey-image retrieval over the bundle, and the per-camera choice of survey images."""
        from edgeagent.retrieval.camera_views import CameraViews
        from edgeagent.retrieval.retriever import Retriever

        r = self.cfg.retrieval
        self.retriever = Retriever(self.bundle, top_k=r.top_k, rerank=r.rerank)
        self.views = CameraViews(self.retriever, reretrieve_below=r.reretrieve_below, view_change_below=r.view_change_below)

    def init_densify(self) -> None:
        """The densifier that turns pnp's sparse clouds into dense ones (``registration.densify``)."""
        self.densifier = make_densifier(self.cfg, self.bundle)
        if self.densifier is not None:
            reg = self.cfg.registration
            log.info("densify: multi-view stereo at %d px, %d planes, up to %d sources", reg.densify_long_side,
                     reg.densify_planes, reg.densify_sources)

    def init_database(self) -> None:
        """Open (create, check, migrate) the database and record the cameras; open the live site model."""
        from edgeagent.store.db import Store

        self.store = Store.open(self.cfg.database_path)
        if self._instance_lock is not None:
            self._instance_lock.lock_database()  # the file as the store left it (a new one was renamed into place)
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
            from edgeagent.sitemodel.changes import ChangeParams

            self.sitemodel.change_params = ChangeParams(min_persist_s=self.cfg.sitemodel.min_persist_s,
                                                        min_occupied_share=self.cfg.sitemodel.min_occupied_share)

    def init_notify(self) -> None:
        """The outbox sender for the ``[[notify]]`` sinks; their cursors are registered now, before any
        alarm of this run is written, so a sink configured for the first time gets those too."""
        if not self.cfg.notify:
            self.store.set_sinks([])
            return
        from edgeagent.notify import OutboxSender

        self.sender = OutboxSender.from_config(self.store, self.cfg.notify, self.cfg.site.name, stats=self._camera_stats)
        self.store.set_sinks([s.name for s in self.sender.sinks])
        log.info("notify: %s", ", ".join(s.name for s in self.sender.sinks))

    def init_alarms(self) -> None:
        """The alarm monitor, resumed from the store's active alarms and baselines, behind the store guard;
        the camera pipeline that writes through it."""
        from edgeagent.daemon.store_guard import StoreGuard
        from edgeagent.monitor import AlarmMonitor, reconcile

        now = time.time()
        self.monitor = AlarmMonitor.from_store(self.cfg.alarms, self.cfg.cameras, self.store, now,
                                              registration=self.cfg.registration)
        reconcile(self.store, self.monitor, now)
        self.guard = StoreGuard(self.store, self.monitor, self.metrics,
                                on_events=None if self.sender is None else self.sender.wake)
        self.supervisor.guard = self.guard
        aside = None if self.sitemodel is None else self.sitemodel.set_aside
        if aside is not None:  # raised after init_notify registered the sinks: every sink hears of it
            from edgeagent.store.sitemodel import SITEMODEL_SET_ASIDE

            where = "could not be moved aside" if aside.row is None else f"kept in table sitemodel_set_aside, row id {aside.row}"
            self.guard.write(lambda: self.store.raise_alarm(
                SITEMODEL_SET_ASIDE, f"{aside.database}: the stored site model could not be read ({aside.reason}); "
                f"{where}; a new model started (clear with: edgeagent changes --reset)", severity="warning"), data=False)
        from edgeagent.registration.self_calibration import SelfCalibration

        # Each camera's self-calibration as the database last held it (a restart keeps the fits).
        calibration = SelfCalibration.from_config(self.cfg.registration, list(self.store.calibrations().values()))
        path = self.frame_path = FramePath(self.cfg, self.bundle, self.views, self.source, self.densifier, calibration)
        if self.densifier is not None:
            from edgeagent.daemon.dense import DenseQueue

            self.dense = DenseQueue(path.densify, self.guard, self.metrics, cameras=list(self._cams),
                                    min_interval_s=self.cfg.registration.densify_min_interval_s,
                                    refresh_s=self.cfg.registration.densify_refresh_s, sitemodel=self.sitemodel,
                                    prepare=_warm_sweep)
        self.pipeline = CameraPipeline(self._cams, path, self.guard, self.metrics, self.stop_event, sitemodel=self.sitemodel,
                                       dense=self.dense)

    def init_progress(self) -> None:
        """With ``[progress] ifc`` (and ``interval_s`` > 0, the site model on): the plan is to be read by
        :meth:`start_progress`, after ``READY=1``; without, any ``progress_ifc_failed`` of an earlier start is
        cleared. Nothing is read here: a large IFC must not hold the daemon's readiness."""
        from edgeagent.store.progress import PROGRESS_IFC_FAILED

        pr = self.cfg.progress
        def clear() -> None:  # a warning of an earlier start, if any
            self.guard.write(lambda: self.store.clear_alarm(PROGRESS_IFC_FAILED), data=False)

        if not pr.ifc:
            clear()
            return
        if pr.interval_s <= 0:
            log.info("progress: live judging off ([progress] interval_s = 0); `edgeagent progress` judges %s on demand",
                     pr.ifc)
            clear()
            return
        if self.sitemodel is None:
            log.warning("progress: [progress] ifc is set but the site model is off ([sitemodel] enabled = false): the "
                        "daemon does not judge the plan live; `edgeagent progress` judges it from the stored clouds")
            clear()
            return
        self._progress_due = True

    def start_progress(self) -> threading.Thread | None:
        """Read the plan that :meth:`init_progress` found due on a thread of its own (``progress_loader``),
        the first thing :meth:`start` does, after ``READY=1``; the thread, or None when there is no plan to read."""
        if not self._progress_due or self.progress_loader is not None:
            return self.progress_loader
        self.progress_loader = threading.Thread(target=self._load_progress, name="edgeagent-progress-plan", daemon=True)
        self.progress_loader.start()
        return self.progress_loader

    def _load_progress(self) -> None:
        """The loader thread: read and place the plan once, compute its geometry on the site model's grid, then
        judge it after each site-model save (:class:`~edgeagent.progress.live.LiveProgress`). A file that cannot
        be read or placed never stops the daemon: logged at ERROR with the file and the reason, and the
        agent-wide ``progress_ifc_failed`` warning raised (cleared by the next start that reads the plan, or
        that has no plan to read). Nothing is written once the daemon stops (the lock :meth:`stop` takes before
        it closes the database)."""
        from edgeagent.progress.live import LiveProgress, read_plan
        from edgeagent.store.progress import PROGRESS_IFC_FAILED

        pr = self.cfg.progress
        t0 = time.perf_counter()
        try:
            plan = read_plan(pr)
            live = LiveProgress(self.store, plan, interval_s=pr.interval_s, confirm=pr.confirm, notify=pr.notify)
            live.prepare(self.sitemodel.model.grid)
        except Exception as exc:  # noqa: BLE001 - a plan that cannot be read must not stop the cameras
            reason = redact(str(exc) if isinstance(exc, EdgeAgentError) else f"{type(exc).__name__}: {exc}")
            with self._progress_lock:
                if self.stop_event.is_set():
                    return
                log.error("progress: [progress] ifc = %s cannot be read or placed: %s; the daemon runs on without "
                          "judging the plan", pr.ifc, reason)
                self.guard.write(lambda: self.store.raise_alarm(
                    PROGRESS_IFC_FAILED, f"[progress] ifc {pr.ifc}: the as-planned IFC could not be read or placed "
                    f"({reason}); progress is not judged (fix the file or the key, then restart)", severity="warning"),
                    data=False)
            return
        with self._progress_lock:
            if self.stop_event.is_set():
                return
            self.guard.write(lambda: self.store.clear_alarm(PROGRESS_IFC_FAILED), data=False)
            self.progress = live
            self.sitemodel.on_saved = self._judge_progress
        log.info("progress: %s: %d elements (%s, read and placed in %.1f s after READY), judged after the site "
                 "model's saves at most every %g s; a status change is confirmed by %d judgement(s)%s", plan.path,
                 len(plan.elements), plan.placement, time.perf_counter() - t0, pr.interval_s, pr.confirm,
                 "" if pr.notify else "; no progress_changed events ([progress] notify = false)")
        if pr.notify and self.cfg.notify and not any(n.min_severity == "info" for n in self.cfg.notify):
            log.info("progress: progress_changed events are info: no [[notify]] sink has min_severity = \"info\", so "
                     "none delivers them (the dashboard's Progress pane and the alarm history still show them)")

    def _judge_progress(self, model: Any, write: Any) -> None:
        """The site model's ``on_saved``: judge the plan against the saved copy (not at the final save of a stop)."""
        if self.progress is not None and not self.stop_event.is_set():
            self.progress.judge(model, write)

    def _camera_stats(self) -> dict[str, dict[str, Any]]:
        """Each camera's MQTT stats payload, judged as the dashboard judges it (read from the database)."""
        from edgeagent.notify.events import stats_payload
        from edgeagent.store.freshness import camera_views
        from edgeagent.store.reader import read_snapshot

        snap = read_snapshot(self.cfg)
        views = camera_views(snap, {c.name: c.interval_s for c in self.cfg.cameras})
        return {v.name: stats_payload(v, self.cfg.site.name, snap.now) for v in views}

    def init_http(self) -> None:
        """The read-only metrics endpoint (``[http] listen``; ``""`` = off); started by :meth:`start`."""
        if not self.cfg.http.listen:
            return
        from edgeagent.http import MetricsServer, build_registry, snapshot_dict
        from edgeagent.http.metrics import read_snapshot

        registry, ticks = build_registry(self.cfg, self.camera_counters,
                                         pointmap=self.pointmap_health if self.pointmap_health() is not None else None)
        self.metrics.hook = ticks.observe
        intervals = {c.name: c.interval_s for c in self.cfg.cameras}
        self.http = MetricsServer(self.cfg.http.listen, registry, lambda: snapshot_dict(read_snapshot(self.cfg), intervals),
                                  allow_remote=self.cfg.http.allow_remote)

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
        self.init_progress()
        self.init_http()
        self._ready = True
        self._notifier.ready(self.status_line())

    # ------------------------------------------------------------------ start
    def start_readers(self) -> None:
        """One reader per enabled camera (each streams in its own child process)."""
        self.supervisor.start_readers()

    def start_scheduler(self) -> None:
        """Camera ticks on the :class:`TickScheduler` (``registration.workers`` threads, 0 = one per CPU);
        APScheduler jobs for the heartbeat, retention and the site model's saves."""
        from apscheduler.executors.pool import ThreadPoolExecutor
        from apscheduler.schedulers.background import BackgroundScheduler

        from edgeagent.schedule import TickScheduler, default_workers

        cams = [r for r in self._cams.values() if r.cfg.enabled]
        workers = self.cfg.registration.workers or default_workers(len(cams))
        ticks = TickScheduler(self.pipeline.run_tick, workers=max(1, workers), stop=self.stop_event)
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
        sched.add_job(lambda: self.supervisor.heartbeat(self.stop_event.is_set()), "interval", id="heartbeat",
                      seconds=beat_s, coalesce=True, max_instances=1, misfire_grace_time=max(1, int(beat_s)),
                      next_run_time=_utc(start + 0.5))
        if self.pointmap_health() is not None:
            sched.add_job(self._pointmap_job, "interval", id="pointmap", seconds=POINTMAP_POLL_S, coalesce=True,
                          max_instances=1, misfire_grace_time=max(1, int(POINTMAP_POLL_S)))
        if self.sitemodel is not None:
            # Saves (a SQLite write and the change extraction) off the camera workers.
            sched.add_job(self._sitemodel_job, "interval", id="sitemodel", seconds=max(1.0, self.cfg.sitemodel.save_every_s),
                          coalesce=True, max_instances=1, misfire_grace_time=60)
        logging.getLogger("apscheduler").setLevel(logging.ERROR)
        sched.start()
        self.scheduler = sched
        ticks.start()
        self.ticks = ticks
        if self.dense is not None:
            self.dense.start()
        log.info("camera ticks on %d worker thread(s)", ticks.workers)

    def start(self) -> None:
        """The plan's reader thread, readers, then the scheduler, the sender and the HTTP endpoint (call
        :meth:`initialise` first)."""
        if not self._ready:
            raise EdgeAgentError("Agent.start(): call initialise() first")
        self.start_progress()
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
        """Stop everything, idempotently: the schedulers, then (joined) the tick workers, the readers, the
        HTTP endpoint, the sender, the site model and last the database.

        The workers are joined before anything they use is closed, so a tick is never cut off by a closed
        database (it sees the stop event and drops its frame, logged). A worker still running after
        ``timeout`` (stuck in a native call) keeps the database open: it is left to the process's exit,
        never closed under a running tick.
        """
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
            self.ticks.stop(timeout=max(0.0, deadline - time.monotonic() - 1.0))
        busy = self.pipeline.busy() if self.pipeline is not None else []
        if self.dense is not None and not self.dense.stop(timeout=max(0.0, deadline - time.monotonic() - 1.0)):
            busy.append(f"densify ({self.dense.busy() or '?'})")
        if self.supervisor is not None:
            self.supervisor.stop_readers(deadline)
        if self.http is not None:
            with contextlib.suppress(Exception):
                self.http.stop()
        if self.sender is not None:
            # Before the database closes; whatever it has not sent stays in the outbox for the next start.
            self.sender.stop(timeout=max(0.5, min(3.0, deadline - time.monotonic() - 1.0)))
        # The plan's reader writes nothing once the stop event is set (it checks under this lock): wait for a
        # write it may be in; a read still going is left to the process's exit (a daemon thread).
        with self._progress_lock:
            pass
        if busy:
            log.warning("stop: the tick of %s is still running after %.0f s; the database is left open to it "
                        "(closed when the process exits)", ", ".join(busy), timeout)
        else:
            if self.sitemodel is not None:
                self.sitemodel.close(self._guarded_write)
            if self.store is not None:
                try:
                    self.supervisor.beat_store(time.time(), "stopped")
                except StoreError as exc:
                    log.warning("final heartbeat not saved: %s", exc)
                with contextlib.suppress(Exception):
                    self.store.close()
        if self.supervisor is not None and self.supervisor.beat_file is not None:
            self.supervisor.beat_file.close(remove=True)  # before the lock goes: a stopped daemon has no heartbeat
        if self._instance_lock is not None:
            self._instance_lock.release()
        log.info("stopped")

    # ------------------------------------------------------------------ jobs
    def _guarded_write(self, fn: Any) -> Any:
        return self.guard.write(fn, data=False) if self.guard is not None else fn()

    def _sitemodel_job(self) -> None:
        if self.stop_event.is_set() or self.sitemodel is None or not self.sitemodel.save_due():
            return
        self.sitemodel.save(self._guarded_write)

    def _pointmap_job(self) -> None:
        """Raise ``pointmap_unavailable`` once the pointmap server has been away ``pointmap.unavailable_alarm_s``,
        clear it when it answers (its state comes from the frames' own requests: no extra traffic)."""
        h = self.pointmap_health()
        if self.stop_event.is_set() or h is None or self.guard is None:
            return
        self.guard.observe(lambda m: m.observe_pointmap(h["down_since"], time.time(), self.cfg.pointmap.unavailable_alarm_s,
                                                        h["last_error"]))

    def pointmap_health(self) -> dict[str, Any] | None:
        """The pointmap server's state (:meth:`RemotePointmap.health`), or None without a server model."""
        health = getattr(self.source, "health", None)
        return health() if callable(health) else None

    def _retention_job(self) -> None:
        if self.stop_event.is_set():
            return
        st = self.cfg.storage
        t0 = time.perf_counter()
        report = self.guard.write(lambda: self.store.apply_retention(st.keep_clouds, st.keep_days), data=False)
        if report is not None and (report.cloud_ids or report.registration_ids or report.alarm_ids):
            self.guard.works()  # it deleted rows, which needs room in the WAL: the store works
        if report is not None:
            with contextlib.suppress(StoreError):
                self.store.checkpoint("PASSIVE")
            self.metrics.add("retention", 1e3 * (time.perf_counter() - t0))

    # ------------------------------------------------------------------ the pipeline, for tests and benches
    def process_tick(self, name: str, *, due: float | None = None) -> int | None:
        """One registration of camera ``name`` (:meth:`CameraPipeline.process_tick`); the registration id or None."""
        return self.pipeline.process_tick(name, due=due)

    # ------------------------------------------------------------------ health
    def store_failing(self) -> tuple[float, str] | None:
        """``(since, reason)`` while database writes fail (UNIX s, the last StoreError), else None."""
        return self.guard.failing() if self.guard is not None else None

    def progress_problem(self, mono: float | None = None) -> str | None:
        """Why the daemon is *not* making progress (None when it is): :meth:`Supervisor.progress_problem`."""
        return self.supervisor.progress_problem(mono) if self.supervisor is not None else None

    def status_line(self) -> str:
        """One-line summary (systemd STATUS=, the agent row): cameras by state, registrations, alarms."""
        states: dict[str, int] = {}
        for run in self._cams.values():
            reader = run.current_reader()
            if not run.cfg.enabled:
                st = "disabled"
            elif reader is None:
                st = "starting"
            else:
                st = reader.stats().state
            states[st] = states.get(st, 0) + 1
        regs = {k: sum(dict(r.registrations).get(k, 0) for r in self._cams.values()) for k in ("ok", "rejected", "failed")}
        active = self.guard.active_alarms() if self.guard is not None else 0
        cams = ", ".join(f"{n} {s}" for s, n in sorted(states.items())) or "no cameras"
        lost = sum(r.lost for r in self._cams.values())
        line = (f"{len(self._cams)} cameras ({cams}); registrations {regs['ok']} ok, {regs['rejected']} rejected, "
                f"{regs['failed']} failed" + (f", {lost} not saved" if lost else "") + f"; {active} alarm(s) active")
        h = self.pointmap_health()
        if h is not None:
            errors = sum(h["errors"].values())
            p50 = "" if h["latency_p50_ms"] is None else f", p50 {h['latency_p50_ms']:.0f} ms"
            line += f"; pointmap server {h['state']}{p50}, {errors} error(s)"
        return line

    def camera_counters(self) -> dict[str, dict[str, Any]]:
        """Per camera: ticks run, no-frame ticks, same-view ticks, missed ticks (skipped by the scheduler)
        and ``skipped`` by reason (busy, stale, late), ``interval_s`` and ``achieved_interval_s`` (median
        start-to-start of the last runs; None before two), crashes, reader restarts, registrations made
        (by status), lost (made but not saved) and dropped (at stop); with the dense queue, ``dense``: dense
        clouds ``done``, ``skipped`` by reason, ``pending`` and their ``achieved_interval_s``; with
        ``registration.keyframes``, ``keyframes``: ``count`` and ``bytes`` held."""
        sched = self.ticks.stats() if self.ticks is not None else {}
        same = self.views.same_view if self.views is not None else {}
        dense = self.dense.counters() if self.dense is not None else None
        kf = self.frame_path.keyframes if self.frame_path is not None and self.frame_path.keyframes.enabled else None
        out: dict[str, dict[str, Any]] = {}
        for name, r in self._cams.items():
            s = sched.get(name, {})
            out[name] = {"ticks": r.ticks, "no_frame": r.no_frame, "same_view": same.get(name, 0),
                         "missed": int(s.get("skipped_total", 0)), "skipped": dict(s.get("skipped", {})),
                         "interval_s": r.cfg.interval_s, "achieved_interval_s": s.get("achieved_interval_s"),
                         "crashes": r.crashes, "reader_restarts": r.reader_restarts,
                         "registrations": dict(r.registrations), "lost": r.lost, "dropped": r.dropped}
            if dense is not None:
                out[name]["dense"] = dense.get(name, {})
            if kf is not None:
                out[name]["keyframes"] = {"count": kf.count(name), "bytes": kf.nbytes(name)}
        return out

    def reader(self, name: str) -> FrameReader | None:
        """The camera's current reader (None when disabled or not started)."""
        return self._cams[name].current_reader()


def _warm_sweep() -> None:
    """Compile or load the plane sweep's kernel (the dense thread calls it before its first frame)."""
    from edgeagent.densify.sweep_kernel import warm_up

    warm_up()


def _utc(t: float) -> datetime:
    from datetime import UTC, datetime

    return datetime.fromtimestamp(t, tz=UTC)


def _config_hash(cfg: Config) -> str:
    if cfg.source and Path(cfg.source).is_file():
        data = Path(cfg.source).read_bytes()
    else:
        data = redact(repr(cfg)).encode()
    return hashlib.sha256(data).hexdigest()[:16]
