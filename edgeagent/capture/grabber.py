"""The per-camera grabber, run in a child process (one connection per child).

The child opens the stream with OpenCV's FFMPEG backend, grabs (decodes) every frame so that no
buffer builds up, and every ``sample_period_s`` converts the newest frame to RGB, checks it
(:func:`edgeagent.capture.health.frame_problem`) and sends it to the parent through a pipe. It exits on
the first error; the parent decides when to reconnect. A native call that never returns (OpenCV issue
22677) or OpenCV's global open lock can only hang this child: the parent's watchdog kills it.

Messages to the parent (tuples): ``("opened", width, height, nominal_fps)``, ``("ring", path, height,
width, slots)`` (frames go through shared memory, :mod:`edgeagent.capture.ring`), ``("beat", grabbed)``,
``("frame", captured_at, rgb)`` or, with a ring, ``("frame", captured_at, seq)``, ``("reject", reason)``,
``("error", message)``. One sender thread
writes them (:class:`_Outbox`), so a slow parent never stalls the grab loop; an unsent frame is replaced
by a newer one.

Everything the native libraries print on stderr passes through :func:`edgeagent.redact.redact` first,
so a password in a URL cannot reach the journal from FFmpeg's or OpenCV's own messages.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections import deque
from multiprocessing.connection import Connection
from pathlib import Path

__all__ = ["grab_main", "is_file_source"]

#: Seconds between heartbeats while frames arrive.
BEAT_PERIOD_S = 0.5


def is_file_source(url: str) -> bool:
    """True when ``url`` is a local video file (replays, tests) rather than a network stream."""
    return "://" not in url or url.startswith("file://")


def _die_with_parent() -> None:
    """Ask Linux to SIGKILL this process when the thread that started it ends (even by ``kill -9``): a
    grabber stuck in a native call must not outlive its daemon."""
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() == 1:  # the parent was already gone before prctl took effect
        os._exit(0)


def native_line(camera: str, line: str, journal: bool) -> str:
    """One line of FFmpeg's/OpenCV's own stderr as the child writes it on: masked by the caller, named by
    camera and, when stderr is the journal, with a syslog priority (``<4>`` warning: FFmpeg prints
    warnings and errors at OpenCV's log level) so that journald files it like the daemon's own lines."""
    return f"{'<4>' if journal else ''}capture[{camera}]: {line}\n"


def _redact_native_stderr(camera: str, last_line: list[str]) -> None:
    """Route fd 2 through a pipe whose lines are masked, prefixed and kept (the last one) for errors."""
    from edgeagent.logs import stderr_is_journal
    from edgeagent.redact import redact

    journal = stderr_is_journal(sys.stderr)
    real = os.dup(2)
    r, w = os.pipe()
    os.dup2(w, 2)
    os.close(w)
    sys.stderr = os.fdopen(os.dup(2), "w", buffering=1)

    def pump() -> None:
        with os.fdopen(r, "rb") as pipe:
            for raw in pipe:
                line = redact(raw.decode("utf-8", "replace").rstrip())
                if not line:
                    continue
                last_line[0] = line
                os.write(real, native_line(camera, line, journal).encode())

    threading.Thread(target=pump, daemon=True).start()


class _Outbox:
    """Messages to the parent, written by one sender thread so that the grab loop never waits on the
    pipe (a blocked grabber stops draining the socket and every later frame arrives late): control
    messages queue up (they are tiny), a frame replaces the one not sent yet (only the newest matters)."""

    def __init__(self, conn: Connection):
        self._conn = conn
        self._cv = threading.Condition()
        self._control: deque[tuple] = deque()
        self._frame: tuple | None = None
        self._closed = False
        self.broken = False
        self.dropped = 0
        self._thread = threading.Thread(target=self._run, name="outbox", daemon=True)
        self._thread.start()

    def put(self, *msg: object) -> None:
        with self._cv:
            self._control.append(msg)
            self._cv.notify()

    def put_frame(self, *msg: object) -> None:
        with self._cv:
            if self._frame is not None:
                self.dropped += 1
            self._frame = msg
            self._cv.notify()

    def close(self, timeout: float = 2.0) -> None:
        """Flush what is queued (within ``timeout`` seconds) and stop the sender."""
        with self._cv:
            self._closed = True
            self._cv.notify()
        self._thread.join(timeout)

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._control and self._frame is None and not self._closed:
                    self._cv.wait()
                batch = list(self._control)
                self._control.clear()
                if self._frame is not None:
                    batch.append(self._frame)
                    self._frame = None
                done = self._closed and not batch
            if done:
                return
            try:
                for msg in batch:
                    self._conn.send(msg)
            except (BrokenPipeError, EOFError, OSError):
                self.broken = True
                return


def grab_main(
    camera: str,
    url: str,
    transport: str,
    open_timeout_s: float,
    read_timeout_s: float,
    sample_period_s: float,
    conn: Connection,
) -> None:
    """Child-process entry: stream ``url`` until an error, sending sampled frames on ``conn``."""
    _die_with_parent()
    last_native = [""]
    _redact_native_stderr(camera, last_native)
    # Setting this variable replaces OpenCV's own default (which prefers TCP), so say the transport.
    os.environ["OPENCV_FFMPEG_CAPTURE_OPTIONS"] = f"rtsp_transport;{transport}"
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")

    import cv2
    import numpy as np

    from edgeagent.capture.health import frame_problem, timeout_ms
    from edgeagent.redact import redact

    outbox = _Outbox(conn)
    send = outbox.put

    def fail(message: str) -> None:
        time.sleep(0.1)  # let the stderr pump catch FFmpeg's own reason, usually the useful part
        detail = f" ({last_native[0]})" if last_native[0] else ""
        send("error", redact(message + detail))
        outbox.close()

    source = url[len("file://") :] if url.startswith("file://") else url
    is_file = is_file_source(url)
    if is_file and not Path(source).is_file():
        fail(f"video file not found: {source}")
        return
    cv2.setNumThreads(1)
    params = [
        cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, timeout_ms(open_timeout_s),
        cv2.CAP_PROP_READ_TIMEOUT_MSEC, timeout_ms(read_timeout_s),
    ]  # fmt: skip
    cap = cv2.VideoCapture(source, cv2.CAP_FFMPEG, params)
    if not cap.isOpened():
        fail(f"cannot open the stream (open timeout {open_timeout_s:g} s)")
        return
    width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
    height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    nominal = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    if not 0 < nominal < 1000:
        nominal = 0.0
    send("opened", width, height, nominal)
    ring = _make_ring(camera, height, width)
    if ring is not None:
        send("ring", str(ring.path), ring.height, ring.width, ring.slots)

    grabbed = 0
    previous: bytes | None = None
    next_sample = time.monotonic()
    next_beat = time.monotonic()
    t0 = time.monotonic()
    try:
        while True:
            if not cap.grab():
                if is_file and grabbed > 0:
                    # Replays loop, paced below, like a camera that never ends.
                    cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                    if not cap.grab():
                        fail("video file ended and cannot be rewound")
                        return
                else:
                    fail(f"no frame within the read timeout ({read_timeout_s:g} s) or the stream ended")
                    return
            grabbed += 1
            if outbox.broken:
                return  # the parent went away
            now = time.monotonic()
            if is_file:
                # A file decodes faster than real time; pace it at its own frame rate.
                wait = t0 + grabbed / (nominal or 25.0) - now
                if wait > 0:
                    time.sleep(wait)
                    now = time.monotonic()
            if now >= next_beat:
                send("beat", grabbed)
                next_beat = now + BEAT_PERIOD_S
            if now < next_sample:
                continue
            next_sample = now + sample_period_s
            ok, bgr = cap.retrieve()
            image = bgr if ok else None
            reason, digest = frame_problem(image, previous)
            if digest is not None:
                previous = digest
            if reason is not None:
                send("reject", reason)
                continue
            t = time.time()
            if ring is not None and ring.fits(bgr):
                outbox.put_frame("frame", t, ring.write(bgr, t))
            else:
                outbox.put_frame("frame", t, np.ascontiguousarray(bgr[:, :, ::-1]))
    finally:
        cap.release()


def _make_ring(camera: str, height: int, width: int):  # -> FrameRing | None
    """The shared-memory ring for this connection's frames, or None (pipe fallback) when it cannot be made."""
    from edgeagent.capture.ring import FrameRing

    if height <= 0 or width <= 0:
        return None
    safe = "".join(c if c.isalnum() else "_" for c in camera)[:40]
    try:
        return FrameRing.create(f"edgeagent-{os.getpid()}-{safe}", height, width)
    except OSError:
        return None
