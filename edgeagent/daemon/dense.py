"""Dense clouds as the lower-priority work they are: a bounded, coalescing queue beside the camera ticks.

The sparse registration (pose, alarms, drift) is the real-time part: the camera tick stores it at once
and hands the frame to :class:`DenseQueue`, which densifies on its own thread, at a lower CPU priority
(``nice`` + :data:`NICE`), and replaces the stored sparse cloud by the dense one
(:meth:`Store.replace_cloud <edgeagent.store.db.Store.replace_cloud>`). It never makes a tick wait. The
policy (docs/densify.md, "In the daemon"):

* **one pending frame per camera**: a newer frame of the camera replaces the one still waiting (the old
  one is skipped, reason ``superseded``), so the queue holds at most one frame per camera;
* **a minimum interval** per camera (``registration.densify_min_interval_s``) between dense clouds
  (reason ``interval``);
* **an unchanged view needs no new cloud**: a frame whose grey thumbnail correlates with the frame of
  the camera's last dense cloud at least :data:`~edgeagent.retrieval.retriever.SAME_VIEW_NCC` and whose
  camera centre moved less than :data:`UNCHANGED_MOVE_M` shows what that cloud shows (reason
  ``unchanged``), until that cloud is ``registration.densify_refresh_s`` old (a change too small for a
  64x36 thumbnail still reaches the site model within that time);
* **the camera that waited longest goes first** (since its last dense cloud), so every camera gets one in
  turn and a camera whose scene changes is not starved by another's;
* frames still pending at stop are dropped (reason ``stopped``, logged); a densify that fails keeps the
  sparse cloud (reason ``failed``);
* **a stereo kernel that cannot run is said once**: the worker compiles (or loads) the plane sweep's kernel
  before its first frame; where that fails (a process that may not map executable memory) it logs the
  reason at ERROR and every frame from then on keeps its sparse cloud (reason ``unavailable``).

The site model fuses each registration's final cloud: the dense one, or the sparse one when the frame
was skipped. Counters per camera: done, skipped by reason, the latency from capture to the stored dense
cloud, the achieved interval between dense clouds, and CPU seconds per densified frame (the worker's own
thread time and that of the sweep's band threads it started; OpenCV's own worker threads are not in it).
"""

from __future__ import annotations

import logging
import os
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from edgeagent.redact import redact

if TYPE_CHECKING:
    from edgeagent.daemon.metrics import AgentMetrics
    from edgeagent.daemon.store_guard import StoreGuard
    from edgeagent.registration.result import RegistrationResult
    from edgeagent.sitemodel.live import LiveSiteModel

__all__ = ["DenseQueue", "DenseJob", "SKIP_REASONS", "NICE", "UNCHANGED_MOVE_M"]

log = logging.getLogger("edgeagent.daemon")

#: Why a frame got no dense cloud.
SKIP_REASONS = ("superseded", "interval", "unchanged", "failed", "stopped", "unavailable")
#: How much nicer (lower CPU priority, Linux per-thread nice) the dense thread runs than the daemon.
NICE = 10
#: A camera centre that moved less than this (m) since the last dense cloud, with the same thumbnail,
#: is the same view (pnp's centre scatters by ~1-2 cm on the small sim).
UNCHANGED_MOVE_M = 0.10
#: Samples kept for the latency and interval figures.
SAMPLES = 500


@dataclass
class DenseJob:
    """One ok sparse registration to densify: the stored row's id, the frame and its thumbnail."""

    camera: str
    registration_id: int
    frame_rgb: np.ndarray
    result: RegistrationResult
    captured_at: float
    thumb: np.ndarray
    queued_at: float = field(default_factory=time.monotonic)


@dataclass
class _CameraDense:
    pending: DenseJob | None = None
    last_done: float | None = None  # UNIX s, capture time of the last dense cloud's frame
    last_done_mono: float | None = None
    last_thumb: np.ndarray | None = None
    last_centre: np.ndarray | None = None
    done: int = 0
    skipped: dict[str, int] = field(default_factory=lambda: dict.fromkeys(SKIP_REASONS, 0))
    intervals: deque[float] = field(default_factory=lambda: deque(maxlen=SAMPLES))


class DenseQueue:
    """The daemon's densify queue and its one worker thread.

    ``densify(camera, frame_rgb, result, captured_at) -> result``: the frame path's densify
    (:meth:`FramePath.densify <edgeagent.daemon.frame_path.FramePath.densify>`).
    """

    def __init__(self, densify: Callable[[str, np.ndarray, RegistrationResult, float], RegistrationResult],
                 guard: StoreGuard, metrics: AgentMetrics, *, cameras: list[str], min_interval_s: float = 0.0,
                 refresh_s: float = 30.0, sitemodel: LiveSiteModel | None = None,
                 prepare: Callable[[], None] | None = None):
        self._densify = densify
        self._prepare = prepare
        #: Why no frame can be densified (the stereo kernel cannot run here), or None.
        self.unavailable: str | None = None
        self.guard = guard
        self.metrics = metrics
        self.sitemodel = sitemodel
        self.min_interval_s = float(min_interval_s)
        self.refresh_s = float(refresh_s)
        self._cams = {c: _CameraDense() for c in cameras}
        self._cv = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._busy: str | None = None
        self._latency_ms: deque[float] = deque(maxlen=SAMPLES)
        self._cpu_s: deque[float] = deque(maxlen=SAMPLES)

    # ------------------------------------------------------------------ the tick's side
    def submit(self, job: DenseJob) -> str | None:
        """Offer an ok sparse registration; returns the skip reason when it will not be densified
        (its sparse cloud is then what the site model fuses), None when it was queued."""
        from edgeagent.retrieval.retriever import SAME_VIEW_NCC

        with self._cv:
            cam = self._cams.setdefault(job.camera, _CameraDense())
            reason = None
            if self._stop.is_set():
                reason = "stopped"
            elif self.unavailable is not None:
                reason = "unavailable"
            elif cam.last_done is not None and job.captured_at - cam.last_done < self.min_interval_s:
                reason = "interval"
            elif cam.last_thumb is not None and job.captured_at - cam.last_done < self.refresh_s \
                    and cam.last_thumb.shape == job.thumb.shape \
                    and float(cam.last_thumb @ job.thumb) >= SAME_VIEW_NCC and self._same_place(cam, job.result):
                reason = "unchanged"
            if reason is not None:
                cam.skipped[reason] += 1
            else:
                if cam.pending is not None:
                    cam.skipped["superseded"] += 1
                    self._fuse(cam.pending.camera, cam.pending.result, cam.pending.captured_at)
                cam.pending = job
                self._cv.notify_all()
        if reason is not None:
            self._fuse(job.camera, job.result, job.captured_at)
        elif self._thread is None:
            # Not started (a test or bench driving ticks by hand): densify now, on the caller's thread.
            with self._cv:
                queued, cam.pending = cam.pending, None
            if queued is not None:
                self._run(queued)
        return reason

    @staticmethod
    def _same_place(cam: _CameraDense, result: RegistrationResult) -> bool:
        if cam.last_centre is None or result.camera_centre is None:
            return False
        return float(np.linalg.norm(np.asarray(result.camera_centre, float) - cam.last_centre)) < UNCHANGED_MOVE_M

    # ------------------------------------------------------------------ the worker
    def start(self) -> None:
        self._thread = threading.Thread(target=self._work, name="densify", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 0.0) -> bool:
        """Stop taking frames, drop the pending ones (logged), wait up to ``timeout`` s for the running one;
        True when the worker has ended."""
        self._stop.set()
        dropped = []
        with self._cv:
            for name, cam in self._cams.items():
                if cam.pending is not None:
                    cam.skipped["stopped"] += 1
                    dropped.append(name)
                    cam.pending = None
            self._cv.notify_all()
        if dropped:
            log.info("densify: frames of %s dropped at stop (their sparse clouds stay)", ", ".join(dropped))
        if self._thread is not None:
            self._thread.join(max(0.0, timeout))
            return not self._thread.is_alive()
        return True

    def busy(self) -> str | None:
        """The camera whose frame is being densified now."""
        return self._busy

    def _next(self) -> DenseJob | None:
        """The pending job of the camera that waited longest since its last dense cloud (under the lock)."""
        waiting = [(n, c) for n, c in self._cams.items() if c.pending is not None]
        if not waiting:
            return None
        name, cam = min(waiting, key=lambda nc: (nc[1].last_done_mono or -1.0, nc[1].pending.queued_at))
        job, cam.pending = cam.pending, None
        return job

    def _work(self) -> None:
        try:
            tid = threading.get_native_id()  # this thread only (Linux: nice is per thread)
            os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + NICE))
        except (OSError, AttributeError) as exc:
            log.info("densify: cannot lower the dense thread's priority (%s); it runs at the daemon's", exc)
        if self._prepare is not None:
            try:
                self._prepare()  # on this thread, so the sweep's workers it starts inherit its priority
            except (OSError, RuntimeError, ImportError) as exc:
                self._refuse(exc)
                return
        while not self._stop.is_set():
            with self._cv:
                job = self._next()
                while job is None and not self._stop.is_set():
                    self._cv.wait(1.0)
                    job = self._next()
                if job is None:
                    return
                self._busy = job.camera
            try:
                self._run(job)
            finally:
                self._busy = None

    def _refuse(self, exc: BaseException) -> None:
        """The stereo kernel cannot run: say so once, keep every frame's sparse cloud from now on."""
        self.unavailable = f"{type(exc).__name__}: {exc}"
        hint = (" (the process may not map executable memory: systemd's MemoryDenyWriteExecute=yes or an SELinux"
                " execmem denial; the unit `edgeagent service install` writes has it off)"
                if isinstance(exc, PermissionError) else "")
        log.error("densify: the plane-sweep kernel cannot run, dense clouds are off and every frame keeps its "
                  "sparse cloud: %s%s", redact(self.unavailable), hint)
        left = []
        with self._cv:
            for cam in self._cams.values():
                if cam.pending is not None:
                    cam.skipped["unavailable"] += 1
                    left.append(cam.pending)
                    cam.pending = None
        for job in left:
            self._fuse(job.camera, job.result, job.captured_at)

    def _run(self, job: DenseJob) -> None:
        from edgeagent.densify.sweep_kernel import helper_cpu_s

        cpu0, helpers0 = time.thread_time(), helper_cpu_s()
        dense = self._densify(job.camera, job.frame_rgb, job.result, job.captured_at)
        cpu = time.thread_time() - cpu0 + helper_cpu_s() - helpers0  # this thread and its sweep workers
        note = dense.extras.get("densify", {})
        cam = self._cams[job.camera]
        if not note.get("points") or dense.cloud_xyz is job.result.cloud_xyz:
            with self._cv:
                cam.skipped["failed"] += 1
            self._fuse(job.camera, job.result, job.captured_at)
            return
        if self._stop.is_set():
            with self._cv:
                cam.skipped["stopped"] += 1
            log.info("camera %s: dense cloud of registration %d dropped at stop (the sparse one stays)",
                     job.camera, job.registration_id)
            return
        stored = self.guard.write(lambda: self.guard.store.replace_cloud(
            job.registration_id, dense.cloud_xyz, dense.cloud_rgb, extras=dense.extras, timings_ms=dense.timings_ms,
            weight=dense.cloud_weight, sight=dense.sight_xyz),
            data=False)
        now = time.time()
        with self._cv:
            if stored:
                if cam.last_done_mono is not None:
                    cam.intervals.append(time.monotonic() - cam.last_done_mono)
                cam.done += 1
                cam.last_done, cam.last_done_mono = job.captured_at, time.monotonic()
                cam.last_thumb = job.thumb
                cam.last_centre = None if job.result.camera_centre is None else np.asarray(job.result.camera_centre, float)
                self._latency_ms.append(1e3 * max(0.0, now - job.captured_at))
                self._cpu_s.append(cpu)
            else:
                cam.skipped["failed"] += 1
        if stored:
            self.metrics.add("dense_e2e", 1e3 * max(0.0, now - job.captured_at))
            self.metrics.add("densify_cpu", 1e3 * cpu)
        self._fuse(job.camera, dense if stored else job.result, job.captured_at)

    def _fuse(self, camera: str, result: RegistrationResult, when: float) -> None:
        if self.sitemodel is not None:
            self.sitemodel.observe(camera, result, when)  # never raises; ok results only

    # ------------------------------------------------------------------ figures
    def counters(self) -> dict[str, dict[str, Any]]:
        """Per camera: ``done``, ``skipped`` by reason, ``pending`` (0/1), ``achieved_interval_s`` and
        ``max_interval_s`` (median and longest seconds between its dense clouds; None before two)."""
        with self._cv:
            return {n: {"done": c.done, "skipped": dict(c.skipped), "pending": int(c.pending is not None),
                        "achieved_interval_s": statistics.median(c.intervals) if c.intervals else None,
                        "max_interval_s": max(c.intervals) if c.intervals else None}
                    for n, c in self._cams.items()}

    def figures(self) -> dict[str, Any]:
        """``latency_ms`` {p50, p95} (capture to stored dense cloud), ``cpu_s_per_frame`` (median)."""
        with self._cv:
            lat, cpu = list(self._latency_ms), list(self._cpu_s)
        out: dict[str, Any] = {"latency_ms": None, "cpu_s_per_frame": None, "frames": len(lat)}
        if lat:
            p50, p95 = np.percentile(np.asarray(lat), [50, 95])
            out["latency_ms"] = {"p50": round(float(p50), 1), "p95": round(float(p95), 1)}
        if cpu:
            out["cpu_s_per_frame"] = round(float(statistics.median(cpu)), 3)
        return out
