"""Agent test helpers: a loopback RTSP server streaming the sim tiny camera, configs rendered for it."""

from __future__ import annotations

import shutil
import socket
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

PASSWORD = "agent-Pa55word"


def wait_for(cond: Callable[[], bool], timeout: float, step: float = 0.25) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(step)
    return bool(cond())


def render_config(state: Path, reference: Path, cameras: dict[str, str], *, interval_s: float = 3.0, extra: str = "",
                  listen: str = "") -> str:
    """A daemon config for tests: pnp, short capture timeouts, quick alarms (raise/clear after 1); the
    metrics endpoint off unless ``listen`` is given (tests run side by side); ``extra``: more TOML."""
    cams = "".join(
        f'\n[[cameras]]\nname = "{name}"\nurl = "{url}"\ninterval_s = {interval_s}\n' for name, url in cameras.items()
    )
    return f"""
[site]
state_dir = "{state}"
reference = "{reference}"
[retrieval]
top_k = 2
rerank = false
[registration]
method = "pnp"
[capture]
open_timeout_s = 4.0
read_timeout_s = 4.0
backoff_initial_s = 0.5
backoff_max_s = 2.0
[alarms]
stream_down_s = 5.0
raise_after = 1
clear_after = 1
[http]
listen = "{listen}"
{extra}{cams}"""


class FrameSequence:
    """A reader stand-in for tests of the agent's tick (not of the capture): always live, it offers the
    given frames one per ``latest()`` and then the last one again, each with a new frame index; with
    ``fresh=False`` the last frame keeps its index (a camera whose stream offers nothing new)."""

    def __init__(self, cam, _capture, frames, *, fresh: bool = True):
        self.cam, self.frames, self.index, self.fresh = cam, list(frames), 0, fresh
        if not self.frames:
            raise ValueError("FrameSequence needs at least one frame")
        self.alive = True
        self.last_progress = time.monotonic()

    def start(self):
        pass

    def stop(self, timeout=0.0):
        pass

    def latest(self):
        from edgeagent.capture.health import Frame

        i = min(self.index, len(self.frames) - 1)
        self.index += 1
        self.last_progress = time.monotonic()
        return Frame(self.cam.name, self.frames[i], time.time(), self.index if self.fresh else i)

    def stats(self):
        from edgeagent.capture.health import CameraStats

        now = time.time()
        return CameraStats(self.cam.name, "rtsp://127.0.0.1:9/unused", "live", 1.0, 1.0, self.index, self.index, {},
                           0, 0, 0, 0, now, "", "good", 960, 540, now)


@pytest.fixture
def sim_rtsp(sim_tiny, tmp_path) -> Iterator:
    """The sim tiny crane camera streamed twice (``jib``, ``jib2``) by a real RTSP server on loopback."""
    from edgeagent.capture.loopback import LoopbackRTSP

    video = Path(sim_tiny) / "cameras" / "jib" / "video.mp4"
    with LoopbackRTSP({"jib": video, "jib2": video}, log_dir=tmp_path / "rtsp-logs") as server:
        yield server


class NotifySocket:
    """A real sd_notify datagram socket (what systemd listens on for Type=notify services).

    Read continuously by a thread, as systemd does: an unread AF_UNIX datagram queue holds only
    ``net.unix.max_dgram_qlen`` (10) messages, after which the daemon's non-blocking sends are dropped.
    """

    def __init__(self, path: Path):
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.2)
        self.messages: list[str] = []
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._closed.is_set():
            try:
                self.messages.append(self.sock.recv(65536).decode())
            except (TimeoutError, BlockingIOError):
                continue
            except OSError:
                return

    def drain(self) -> list[str]:
        time.sleep(0.1)  # a datagram sent just now
        return list(self.messages)

    def seen(self, field: str) -> bool:
        return any(field in m.split("\n") for m in self.drain())

    def close(self) -> None:
        self._closed.set()
        self._thread.join(2.0)
        self.sock.close()


@pytest.fixture
def notify_socket() -> Iterator[NotifySocket]:
    # AF_UNIX paths are limited to ~107 bytes: pytest's tmp_path can be longer.
    folder = Path(tempfile.mkdtemp(prefix="ea-notify-"))
    ns = NotifySocket(folder / "n.sock")
    yield ns
    ns.close()
    shutil.rmtree(folder, ignore_errors=True)
