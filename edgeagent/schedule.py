"""Camera ticks on a bounded pool of workers: never two ticks of one camera at once, fair across
cameras, and every tick that cannot run counted with its reason.

Each camera is due every ``interval_s`` (drift-free: the n-th tick is due at ``first + n * interval``).
A due tick is put at the back of one FIFO queue that ``workers`` threads take from, so under overload the
cameras are served in turn (round robin by due time) instead of all at once on the same cores, which made
every registration slow and every camera late (docs/daemon.md). What happens to a due tick is the pure
decision :func:`on_due`:

* the camera's previous tick is still **running**: the new one waits until it ends and then goes to the
  back of the queue (deferred, not skipped: a camera whose ticks take longer than its interval runs as
  often as its ticks allow, instead of every second interval);
* a tick of the camera is already **pending** (deferred, or queued for a worker): the pending one is
  skipped, reason ``busy`` (it waited for the camera's own previous tick) or ``stale`` (it waited for a
  worker), and the new one takes its place, so a camera never loses its turn to the cameras queued after
  it and never runs a tick whose frame is older than necessary;
* the dispatcher itself woke more than one interval late (a stalled machine): each tick it slept past is
  skipped, reason ``late``.

The tick function gets the monotonic time the tick was due, so the caller can measure the end-to-end
latency (due to stored row) including the wait for a worker. Per camera, :meth:`TickScheduler.stats`
gives ticks due, run and skipped by reason, and the achieved interval (median start-to-start of the
last :data:`INTERVAL_SAMPLES` runs) to hold against the configured one.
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

__all__ = ["SKIP_REASONS", "CameraSchedule", "TickScheduler", "on_due", "default_workers", "usable_cpus", "INTERVAL_SAMPLES"]

log = logging.getLogger(__name__)

#: Why a due tick did not run (see the module docstring).
SKIP_REASONS = ("busy", "stale", "late")
#: Start-to-start intervals kept per camera for the achieved interval.
INTERVAL_SAMPLES = 16


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask; ``os.cpu_count()`` where there is none), >= 1."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def default_workers(cameras: int, cpus: int | None = None) -> int:
    """Worker threads for ``cameras`` cameras: one per CPU (``cpus``, default :func:`usable_cpus`), at most
    one per camera, at least one."""
    return max(1, min(int(cameras), usable_cpus() if cpus is None else int(cpus)))


@dataclass
class CameraSchedule:
    """One camera's schedule state and counters (monotonic seconds). Guarded by the scheduler's lock."""

    name: str
    interval_s: float
    next_due: float
    queued_due: float | None = None  # due time of the pending tick (deferred or in the queue), if any
    in_queue: bool = False  # the pending tick is in the queue (else it waits for the running one)
    running: bool = False
    due: int = 0  # ticks that came due
    runs: int = 0  # ticks started
    skipped: dict[str, int] = field(default_factory=lambda: dict.fromkeys(SKIP_REASONS, 0))
    last_start: float | None = None
    starts: deque[float] = field(default_factory=lambda: deque(maxlen=INTERVAL_SAMPLES))
    max_concurrent: int = 0  # most ticks of this camera ever running at once (1 by construction)
    _active: int = 0

    @property
    def skipped_total(self) -> int:
        return sum(self.skipped.values())

    def achieved_interval_s(self) -> float | None:
        """Median seconds between the starts of the last runs (None before two runs)."""
        s = list(self.starts)
        if len(s) < 2:
            return None
        return float(statistics.median(b - a for a, b in zip(s, s[1:], strict=False)))

    def as_dict(self) -> dict[str, object]:
        ach = self.achieved_interval_s()
        return {"interval_s": self.interval_s, "achieved_interval_s": None if ach is None else round(ach, 3),
                "due": self.due, "runs": self.runs, "skipped": dict(self.skipped),
                "skipped_total": self.skipped_total, "running": self.running, "queued": self.queued_due is not None,
                "max_concurrent": self.max_concurrent}


def on_due(cam: CameraSchedule, due: float) -> str:
    """What to do with ``cam``'s tick due at ``due``: ``"queue"`` (put it at the back of the queue),
    ``"defer"`` (the previous tick still runs: queue this one when it ends), ``"busy"`` or ``"stale"`` (a
    pending tick is superseded by this one, which takes its place: count the pending one with that reason:
    it waited for the camera's running tick, or for a worker). Pure; the caller applies it."""
    if cam.queued_due is not None:
        return "stale" if cam.in_queue else "busy"
    if cam.running:
        return "defer"
    return "queue"


class TickScheduler:
    """Runs ``tick(name, due)`` for each camera every ``interval_s`` on ``workers`` threads.

    ``stop``: the daemon's one stop event (also set by :meth:`stop`). ``clock``: monotonic seconds.
    Exceptions from ``tick`` are logged and do not stop the worker (the agent's own job wrapper counts them).
    """

    def __init__(self, tick: Callable[[str, float], None], *, workers: int, stop: threading.Event | None = None,
                 clock: Callable[[], float] = time.monotonic):
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers!r}")
        self._tick = tick
        self.workers = int(workers)
        self._stop = stop or threading.Event()
        self._clock = clock
        self._cv = threading.Condition()
        self._cams: dict[str, CameraSchedule] = {}
        self._queue: deque[str] = deque()
        self._threads: list[threading.Thread] = []

    # ------------------------------------------------------------------ set-up
    def add(self, name: str, interval_s: float, first_due: float | None = None) -> None:
        """Schedule camera ``name`` every ``interval_s`` seconds, first at ``first_due`` (monotonic; default now)."""
        if not interval_s > 0:
            raise ValueError(f"camera {name!r}: interval_s must be > 0, got {interval_s!r}")
        with self._cv:
            self._cams[name] = CameraSchedule(name, float(interval_s), self._clock() if first_due is None else float(first_due))
            self._cv.notify_all()

    def start(self) -> None:
        """Start the dispatcher and the workers (daemon threads)."""
        if self._threads:
            return
        self._threads.append(threading.Thread(target=self._dispatch, name="ticks-dispatch", daemon=True))
        self._threads += [threading.Thread(target=self._work, name=f"ticks-worker-{i}", daemon=True) for i in range(self.workers)]
        for t in self._threads:
            t.start()

    def stop(self, timeout: float = 0.0) -> None:
        """Set the stop event and wake every thread; wait up to ``timeout`` s for running ticks."""
        self._stop.set()
        with self._cv:
            self._queue.clear()
            for cam in self._cams.values():
                cam.queued_due = None
                cam.in_queue = False
            self._cv.notify_all()
        deadline = time.monotonic() + timeout
        for t in self._threads:
            t.join(max(0.0, deadline - time.monotonic()))

    # ------------------------------------------------------------------ read
    def stats(self) -> dict[str, dict[str, object]]:
        """Per camera: interval_s, achieved_interval_s, due, runs, skipped {reason: n}, skipped_total, ..."""
        with self._cv:
            return {n: c.as_dict() for n, c in self._cams.items()}

    def running(self) -> bool:
        """Whether any tick is running now."""
        with self._cv:
            return any(c.running for c in self._cams.values())

    # ------------------------------------------------------------------ threads
    def _dispatch(self) -> None:
        with self._cv:
            while not self._stop.is_set():
                now = self._clock()
                if not self._cams:
                    self._cv.wait(0.5)
                    continue
                cam = min(self._cams.values(), key=lambda c: c.next_due)
                if cam.next_due > now:
                    self._cv.wait(min(cam.next_due - now, 1.0))
                    continue
                due = cam.next_due
                # Woken more than one interval late: the ticks slept past are lost, say so.
                while due + cam.interval_s <= now:
                    cam.due += 1
                    cam.skipped["late"] += 1
                    due += cam.interval_s
                cam.next_due = due + cam.interval_s
                cam.due += 1
                action = on_due(cam, due)
                if action in ("busy", "stale"):
                    cam.skipped[action] += 1
                    cam.queued_due = due  # keeps the pending one's place
                elif action == "defer":
                    cam.queued_due = due  # queued by the worker when the running tick ends
                else:
                    cam.queued_due = due
                    cam.in_queue = True
                    self._queue.append(cam.name)
                    self._cv.notify_all()

    def _work(self) -> None:
        while True:
            with self._cv:
                while not self._queue and not self._stop.is_set():
                    self._cv.wait(1.0)
                if self._stop.is_set():
                    return
                name = self._queue.popleft()
                cam = self._cams[name]
                due = cam.queued_due
                cam.queued_due = None
                cam.in_queue = False
                if due is None:  # cleared by stop()
                    continue
                cam.running = True
                cam._active += 1
                cam.max_concurrent = max(cam.max_concurrent, cam._active)
                cam.runs += 1
                start = self._clock()
                cam.starts.append(start)
                cam.last_start = start
            try:
                self._tick(name, due)
            except Exception:  # noqa: BLE001 - the agent's wrapper handles its own; never lose a worker
                log.exception("tick of camera %s raised", name)
            finally:
                with self._cv:
                    cam._active -= 1
                    cam.running = False
                    if cam.queued_due is not None and not cam.in_queue and not self._stop.is_set():
                        cam.in_queue = True  # the tick deferred while this one ran
                        self._queue.append(name)
                    self._cv.notify_all()
