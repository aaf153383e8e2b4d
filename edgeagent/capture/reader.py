"""Parent side of a camera: supervises one grabber child process per connection, keeps the newest frame.

:class:`CameraReader` runs a supervisor thread that

1. starts a grabber child (:func:`edgeagent.capture.grabber.grab_main`, ``spawn`` start method so no
   OpenCV/FFmpeg state or lock is inherited),
2. receives its messages, keeping only the newest accepted frame,
3. is the watchdog: a child that sends nothing for ``open_timeout_s`` (while opening) or
   ``read_timeout_s`` (while streaming) plus :data:`WATCHDOG_GRACE_S` is SIGKILLed and counted as a
   stall; this covers a native read that never returns (OpenCV issue 22677) and a child stuck behind
   OpenCV's global open lock, and cannot block any other camera because each has its own process,
4. reconnects with exponential backoff and jitter (``capture.backoff_initial_s``/``backoff_max_s``),
   reset once a connection delivered frames.

States: ``live`` (a frame within the read timeout), ``reconnecting`` (trying; fewer than
:data:`DOWN_AFTER_FAILURES` consecutive failed attempts), ``down`` (more). URLs and errors are masked.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import random
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from edgeagent.capture.grabber import grab_main
from edgeagent.capture.health import (
    REJECT_REASONS,
    CameraStats,
    EventWindow,
    Frame,
    backoff_delay,
    connection_quality,
)
from edgeagent.capture.ring import FrameRing
from edgeagent.config import CameraConfig, CaptureConfig
from edgeagent.redact import mask_url, redact

__all__ = ["CameraReader", "WATCHDOG_GRACE_S", "DOWN_AFTER_FAILURES", "SAMPLE_PERIOD_S"]

log = logging.getLogger(__name__)

#: Seconds beyond the OpenCV open/read timeout before the watchdog kills a silent child.
WATCHDOG_GRACE_S = 2.0
#: Consecutive failed attempts after which a camera is ``down`` rather than ``reconnecting``.
DOWN_AFTER_FAILURES = 3
#: Seconds between frames the child converts, checks and sends (it decodes every frame regardless).
SAMPLE_PERIOD_S = 0.5
#: Window of the fps estimate, seconds.
FPS_WINDOW_S = 5.0

_CTX = mp.get_context("spawn")


@dataclass
class _Outcome:
    delivered: bool  # the connection produced at least one accepted or rejected frame
    error: str


class CameraReader:
    """Reads one camera in the background; :meth:`latest` gives the newest accepted frame.

    ``sample_period_s``: how often the child converts and checks a frame (seconds).
    """

    def __init__(self, camera: CameraConfig, capture: CaptureConfig, *, sample_period_s: float = SAMPLE_PERIOD_S, seed: int | None = None):
        self.camera = camera
        self.capture = capture
        self.sample_period_s = sample_period_s
        self.url_masked = mask_url(camera.url)
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        self._new_frame = threading.Condition(self._lock)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._proc: mp.process.BaseProcess | None = None
        # Stats, guarded by _lock.
        self._state = "reconnecting"
        self._frame: Frame | None = None
        # A frame announced in the grabber's shared-memory ring, copied out when first asked for.
        self._ring = None
        self._pending: tuple[int, float, int] | None = None  # (seq, captured_at, index)
        self._accepted = 0
        self._rejected = dict.fromkeys(REJECT_REASONS, 0)
        self._frozen_run = 0
        self._grabbed_before = 0  # frames of earlier connections
        self._grabbed_now = 0
        self._fps_samples: deque[tuple[float, int]] = deque()
        self._stalls = EventWindow()
        self._reconnects = EventWindow()
        self._failures = 0
        self._last_error = ""
        self._nominal_fps = 0.0
        self._size = (0, 0)
        self._last_frame_at: float | None = None
        self._last_progress = time.monotonic()

    # ------------------------------------------------------------------ public
    def start(self) -> None:
        """Start the supervisor thread (returns at once; the stream opens in the background)."""
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._supervise, name=f"capture-{self.camera.name}", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Kill the child and join the supervisor (seconds)."""
        self._stop.set()
        proc = self._proc
        if proc is not None and proc.is_alive():
            proc.kill()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        with self._new_frame:
            self._new_frame.notify_all()

    def latest(self) -> Frame | None:
        """The newest accepted frame (None before the first one); the same object until a newer arrives."""
        with self._lock:
            return self._current()

    def _current(self) -> Frame | None:
        """The newest frame, copied out of the ring the first time it is asked for (call with ``_lock``)."""
        if self._pending is not None and self._ring is not None:
            seq, captured_at, index = self._pending
            rgb = self._ring.read(seq)
            if rgb is not None:
                self._frame = Frame(self.camera.name, rgb, captured_at, index)
            # else: overwritten during the copy (a stalled daemon); the next announced frame replaces it.
            self._pending = None
        return self._frame

    def wait_frame(self, after_index: int = -1, timeout: float = 10.0) -> Frame | None:
        """Block until a frame with ``index > after_index`` arrives (seconds); None on timeout or stop."""
        deadline = time.monotonic() + timeout
        with self._new_frame:
            while not self._stop.is_set():
                frame = self._current()
                if frame is not None and frame.index > after_index:
                    return frame
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._new_frame.wait(left)
        return None

    @property
    def last_progress(self) -> float:
        """``time.monotonic()`` of the last sign of life of this reader (a frame, or a finished attempt)."""
        return self._last_progress

    @property
    def child_pid(self) -> int | None:
        """Process id of the current grabber child (None between attempts)."""
        proc = self._proc
        return proc.pid if proc is not None else None

    @property
    def alive(self) -> bool:
        """Whether the supervisor thread runs (it only ends on :meth:`stop`)."""
        return self._thread is not None and self._thread.is_alive()

    def stats(self) -> CameraStats:
        """A snapshot of this camera's health (see :class:`CameraStats`)."""
        now_wall = time.time()
        now = time.monotonic()
        with self._lock:
            fps = self._fps(now)
            state = self._state
            stalls = self._stalls.count(now)
            reconnects = self._reconnects.count(now)
            return CameraStats(
                camera=self.camera.name,
                url=self.url_masked,
                state=state,
                fps=round(fps, 2),
                nominal_fps=self._nominal_fps,
                frames=self._grabbed_before + self._grabbed_now,
                accepted=self._accepted,
                rejected=dict(self._rejected),
                frozen_run=self._frozen_run,
                stalls_1h=stalls,
                reconnects_1h=reconnects,
                reconnects=self._reconnects.total,
                last_frame_at=self._last_frame_at,
                last_error=self._last_error,
                quality=connection_quality(state, fps, self._nominal_fps, stalls, reconnects),
                width=self._size[0],
                height=self._size[1],
                updated=now_wall,
            )

    # ------------------------------------------------------------------ supervisor
    def _fps(self, now: float) -> float:
        samples = self._fps_samples
        while samples and samples[0][0] < now - FPS_WINDOW_S:
            samples.popleft()
        if len(samples) < 2 or self._state != "live":
            return 0.0
        (t0, n0), (t1, n1) = samples[0], samples[-1]
        return (n1 - n0) / (t1 - t0) if t1 > t0 else 0.0

    def _supervise(self) -> None:
        attempt = 0
        first = True
        while not self._stop.is_set():
            if not first:
                with self._lock:
                    self._reconnects.add(time.monotonic())
            first = False
            outcome = self._run_child()
            if self._stop.is_set():
                break
            self._last_progress = time.monotonic()
            with self._lock:
                self._grabbed_before += self._grabbed_now
                self._grabbed_now = 0
                self._fps_samples.clear()
                if outcome.error:
                    self._last_error = redact(outcome.error)
                if outcome.delivered:
                    attempt = 0
                    self._failures = 0
                else:
                    self._failures += 1
                self._state = "down" if self._failures >= DOWN_AFTER_FAILURES else "reconnecting"
            delay = backoff_delay(attempt, self.capture.backoff_initial_s, self.capture.backoff_max_s, self._rng)
            attempt += 1
            log.warning("camera %s: %s; reconnecting in %.1f s", self.camera.name, redact(outcome.error), delay)
            self._stop.wait(delay)

    def _run_child(self) -> _Outcome:
        cap = self.capture
        recv_end, send_end = _CTX.Pipe(duplex=False)
        proc = _CTX.Process(
            target=grab_main,
            args=(self.camera.name, self.camera.url, cap.transport, cap.open_timeout_s, cap.read_timeout_s, self.sample_period_s, send_end),
            name=f"edgeagent-grab-{self.camera.name}",
            daemon=True,
        )
        try:
            proc.start()
        except OSError as exc:
            recv_end.close()
            send_end.close()
            return _Outcome(False, f"cannot start the grabber process: {exc}")
        send_end.close()  # our copy: EOF on recv_end once the child is gone
        self._proc = proc
        opened = False
        delivered = False
        error = ""
        # The child needs a moment to start Python and import OpenCV before it opens anything.
        deadline = time.monotonic() + cap.open_timeout_s + WATCHDOG_GRACE_S + 5.0
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if now > deadline:
                    what = "streaming" if opened else "opening"
                    limit = cap.read_timeout_s if opened else cap.open_timeout_s
                    error = f"grabber silent for more than {limit:g} s + {WATCHDOG_GRACE_S:g} s while {what}; killed and restarted"
                    with self._lock:
                        self._stalls.add(now)
                    break
                try:
                    if not recv_end.poll(min(0.25, max(0.0, deadline - now))):
                        continue
                    msg = recv_end.recv()
                except (EOFError, OSError):
                    if not error:
                        error = "grabber process ended without a message"
                    break
                kind = msg[0]
                now = time.monotonic()
                if kind == "opened":
                    opened = True
                    deadline = now + cap.read_timeout_s + WATCHDOG_GRACE_S
                    with self._lock:
                        self._size = (int(msg[1]), int(msg[2]))
                        self._nominal_fps = float(msg[3])
                elif kind == "beat":
                    deadline = now + cap.read_timeout_s + WATCHDOG_GRACE_S
                    self._last_progress = now
                    with self._lock:
                        self._grabbed_now = int(msg[1])
                        self._fps_samples.append((now, self._grabbed_before + self._grabbed_now))
                elif kind == "ring":
                    try:
                        ring = FrameRing.attach(msg[1], int(msg[2]), int(msg[3]), int(msg[4]))
                    except OSError as exc:
                        error = f"cannot map the grabber's frame ring: {exc}"
                        break
                    with self._lock:
                        self._ring = ring
                elif kind == "frame":
                    deadline = now + cap.read_timeout_s + WATCHDOG_GRACE_S
                    delivered = True
                    self._last_progress = now
                    with self._new_frame:
                        if isinstance(msg[2], np.ndarray):
                            self._frame = Frame(self.camera.name, msg[2], float(msg[1]), self._accepted)
                            self._pending = None
                        else:
                            self._pending = (int(msg[2]), float(msg[1]), self._accepted)
                        self._accepted += 1
                        self._frozen_run = 0
                        self._last_frame_at = float(msg[1])
                        if self._state != "live":
                            log.info("camera %s: live (%dx%d)", self.camera.name, *self._size)
                        self._state = "live"
                        self._failures = 0
                        self._new_frame.notify_all()
                elif kind == "reject":
                    deadline = now + cap.read_timeout_s + WATCHDOG_GRACE_S
                    delivered = True
                    with self._lock:
                        self._rejected[msg[1]] = self._rejected.get(msg[1], 0) + 1
                        self._frozen_run = self._frozen_run + 1 if msg[1] == "frozen" else 0
                elif kind == "error":
                    error = str(msg[1])
            if opened and error and "read timeout" in error:
                with self._lock:
                    self._stalls.add(time.monotonic())
        finally:
            if proc.is_alive():
                proc.kill()
            proc.join(5.0)
            recv_end.close()
            self._proc = None
            with self._lock:
                # The newest frame outlives its connection: copy it out before the ring goes.
                self._current()
                if self._ring is not None:
                    self._ring.close()
                    self._ring = None
                if self._state == "live":
                    self._state = "reconnecting"
        return _Outcome(delivered, error or "stopped")
