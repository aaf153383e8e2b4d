"""A real RTSP server on loopback, fed by ffmpeg, for the tests and the demo.

:class:`LoopbackRTSP` starts GStreamer's gst-rtsp-server (through ``gst_rtsp_server.py``, run by the
system Python with Debian's PyGObject) bound to 127.0.0.1 only, and one ffmpeg pusher per stream that
loops a video file in real time (``-re -stream_loop -1``), re-encodes it to H.264 (ultrafast,
zerolatency, one keyframe a second so a client joining mid-stream decodes within a second) and sends it
as MPEG-TS over UDP to the server's mount. Clients read ``rtsp://127.0.0.1:PORT/NAME`` over TCP or UDP.

Debian's rtsp-server-perl was the first choice; it serves UDP clients only (``rtsp_transport=tcp`` gets
"Failed to find client RTP start port in SETUP request"), and the daemon's default transport is TCP.

Every process is started in its own session (process group) and killed as a group on exit; the server
also exits by itself when its stdin (held by this object) closes, so nothing outlives a crashed test.

Debian packages: ``ffmpeg python3-gi gir1.2-gst-rtsp-server-1.0 gstreamer1.0-plugins-good
gstreamer1.0-plugins-bad``.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path
from types import TracebackType

from edgeagent.errors import StreamError

__all__ = ["LoopbackRTSP", "gst_python", "DEBIAN_PACKAGES"]

#: What the machine needs for :class:`LoopbackRTSP` (scripts/setup.sh installs them).
DEBIAN_PACKAGES = ("ffmpeg", "python3-gi", "gir1.2-gst-rtsp-server-1.0", "gstreamer1.0-plugins-good", "gstreamer1.0-plugins-bad")

_SERVER_SCRIPT = Path(__file__).with_name("gst_rtsp_server.py")
_PROBE = "import gi; gi.require_version('Gst', '1.0'); gi.require_version('GstRtspServer', '1.0'); from gi.repository import GstRtspServer"


def gst_python() -> str:
    """The Python interpreter that can import GStreamer's RTSP server (``EDGEAGENT_GST_PYTHON`` or the system one).

    Raises :class:`StreamError` naming the Debian packages to install when none can.
    """
    candidates = [os.environ.get("EDGEAGENT_GST_PYTHON", ""), "/usr/bin/python3", shutil.which("python3") or ""]
    for exe in dict.fromkeys(c for c in candidates if c):
        try:
            ok = subprocess.run([exe, "-c", _PROBE], capture_output=True, timeout=30).returncode == 0
        except (OSError, subprocess.TimeoutExpired):
            ok = False
        if ok:
            return exe
    raise StreamError(
        "no Python with GStreamer's RTSP server found (tried " + ", ".join(c for c in candidates if c) + "); "
        "install the Debian packages: apt-get install " + " ".join(DEBIAN_PACKAGES)
    )


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    # PR_SET_PDEATHSIG = 1: a SIGKILLed test run must not leave pushers behind (Linux only).
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def _kill_group(proc: subprocess.Popen | None, timeout: float = 5.0) -> None:
    if proc is None or proc.poll() is not None:
        if proc is not None:
            proc.wait()
        return
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):  # a SIGKILLed process always goes
        proc.wait(timeout)


class LoopbackRTSP:
    """RTSP server on 127.0.0.1 with one looping ffmpeg pusher per stream (a context manager).

    ``streams`` maps mount names to video files. ``port`` 0 picks a free RTSP port, kept across
    :meth:`restart_server` so that clients reconnect to the same URL.
    """

    def __init__(self, streams: dict[str, str | os.PathLike[str]] | None = None, *, port: int = 0, log_dir: str | os.PathLike[str] | None = None):
        self._initial = {name: Path(video) for name, video in (streams or {}).items()}
        self._want_port = port
        self.port = 0
        self._log_dir = Path(log_dir) if log_dir else None
        self._python = ""
        self._server: subprocess.Popen | None = None
        self._streams: dict[str, tuple[Path, int]] = {}  # name -> (video, udp port)
        self._pushers: dict[str, subprocess.Popen] = {}
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> LoopbackRTSP:
        self.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    def start(self) -> None:
        """Start the server and a pusher for every stream given at construction."""
        if shutil.which("ffmpeg") is None:
            raise StreamError("ffmpeg not found on PATH; install the Debian package ffmpeg")
        self._python = gst_python()
        try:
            self._start_server()
            for name, video in self._initial.items():
                self.start_stream(name, video)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Kill every pusher and the server (process groups); idempotent."""
        with self._lock:
            for proc in self._pushers.values():
                _kill_group(proc)
            self._pushers.clear()
            self._stop_server()

    # ------------------------------------------------------------------ streams
    def url(self, name: str, *, user: str | None = None, password: str | None = None) -> str:
        """The client URL of stream ``name`` (credentials are embedded but not checked by the server)."""
        auth = f"{user or ''}:{password}@" if password is not None else (f"{user}@" if user else "")
        return f"rtsp://{auth}127.0.0.1:{self.port}/{name}"

    def start_stream(self, name: str, video: str | os.PathLike[str]) -> None:
        """Mount ``/name`` and start its pusher looping ``video``; a stream already running is restarted."""
        path = Path(video)
        if not path.is_file():
            raise StreamError(f"{path}: video file not found for loopback stream {name!r}")
        with self._lock:
            old = self._pushers.pop(name, None)
            _kill_group(old)
            udp_port = self._streams[name][1] if name in self._streams else _free_udp_port()
            self._streams[name] = (path, udp_port)
            if self._server is not None and self._server.poll() is None:
                self._command(f"add {name} {udp_port}")
            self._pushers[name] = self._start_pusher(name, path, udp_port)

    def stop_stream(self, name: str) -> None:
        """Stop the pusher and unmount ``/name``: new clients get 404, connected ones stop receiving."""
        with self._lock:
            _kill_group(self._pushers.pop(name, None))
            if name in self._streams:
                del self._streams[name]
                if self._server is not None and self._server.poll() is None:
                    self._command(f"remove {name}")

    def kill_server(self) -> None:
        """SIGKILL the server (clients see the connection drop); pushers keep sending into the void."""
        with self._lock:
            self._stop_server()

    def restart_server(self) -> None:
        """Start the server again on the same port and re-mount every stream; restart dead pushers."""
        with self._lock:
            self._stop_server()
            self._start_server()
            for name, (video, udp_port) in self._streams.items():
                self._command(f"add {name} {udp_port}")
                proc = self._pushers.get(name)
                if proc is None or proc.poll() is not None:
                    self._pushers[name] = self._start_pusher(name, video, udp_port)

    @property
    def pids(self) -> list[int]:
        """Process ids of the server and pushers still running (for orphan checks)."""
        procs = [self._server, *self._pushers.values()]
        return [p.pid for p in procs if p is not None and p.poll() is None]

    # ------------------------------------------------------------------ internals
    def _log(self, name: str):  # noqa: ANN202 - a file object or DEVNULL
        if self._log_dir is None:
            return subprocess.DEVNULL
        self._log_dir.mkdir(parents=True, exist_ok=True)
        return open(self._log_dir / f"{name}.log", "ab")  # noqa: SIM115 - handed to the child

    def _start_server(self) -> None:
        port = self.port or self._want_port
        err = self._log("server")
        deadline = time.monotonic() + 10.0
        while True:
            proc = subprocess.Popen(
                [self._python, str(_SERVER_SCRIPT), "--address", "127.0.0.1", "--port", str(port)],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err, text=True, start_new_session=True, preexec_fn=_die_with_parent,
            )
            line = proc.stdout.readline().strip() if proc.stdout else ""
            if line.startswith("ready "):
                break
            _kill_group(proc)
            # The old server's port may linger for a moment after a kill; retry briefly.
            if time.monotonic() > deadline:
                raise StreamError(f"loopback RTSP server did not start on 127.0.0.1:{port}: {line or 'no output'}")
            time.sleep(0.2)
        if err is not subprocess.DEVNULL:
            err.close()
        self._server = proc
        self.port = int(line.split()[1])

    def _stop_server(self) -> None:
        proc, self._server = self._server, None
        if proc is not None:
            _kill_group(proc)
            for stream in (proc.stdin, proc.stdout):
                if stream is not None:
                    with contextlib.suppress(OSError):
                        stream.close()

    def _command(self, line: str) -> None:
        assert self._server is not None and self._server.stdin is not None and self._server.stdout is not None
        self._server.stdin.write(line + "\n")
        self._server.stdin.flush()
        answer = self._server.stdout.readline().strip()
        if not answer.startswith("ok "):
            raise StreamError(f"loopback RTSP server refused {line!r}: {answer or 'no answer'}")

    def _start_pusher(self, name: str, video: Path, udp_port: int) -> subprocess.Popen:
        cmd = [
            "ffmpeg", "-hide_banner", "-nostdin", "-loglevel", "error",
            "-re", "-stream_loop", "-1", "-i", str(video), "-an",
            "-c:v", "libx264", "-preset", "ultrafast", "-tune", "zerolatency", "-pix_fmt", "yuv420p",
            "-force_key_frames", "expr:gte(t,n_forced*1)",
            "-f", "mpegts", f"udp://127.0.0.1:{udp_port}?pkt_size=1316",
        ]  # fmt: skip
        log = self._log(f"push-{name}")
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=log, start_new_session=True, preexec_fn=_die_with_parent)
        if log is not subprocess.DEVNULL:
            log.close()
        return proc
