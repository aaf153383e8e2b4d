"""Camera readers against a real RTSP server on loopback (gst-rtsp-server fed by ffmpeg).

Each test waits for what a user would see (a frame, a state, a reconnect) with a bounded wait; the
bounds are the issue's (reconnect within 15 s, silence detected within read timeout + 5 s).
"""

from __future__ import annotations

import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from edgeagent.capture import CameraReader
from edgeagent.capture.loopback import LoopbackRTSP
from edgeagent.config import CameraConfig, CaptureConfig
from tests.fixtures.rtsp import make_test_video

pytestmark = pytest.mark.rtsp

#: Short timeouts so that faults show up quickly; same code path as the defaults.
CAPTURE = CaptureConfig(transport="tcp", open_timeout_s=3.0, read_timeout_s=3.0, backoff_initial_s=0.5, backoff_max_s=2.0)
PASSWORD = "s3cr3t-Pa55"


def wait_for(cond: Callable[[], bool], timeout: float, step: float = 0.2) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(step)
    return cond()


@pytest.fixture
def readers() -> Iterator[list[CameraReader]]:
    made: list[CameraReader] = []
    yield made
    for r in made:
        r.stop()


def reader(readers: list[CameraReader], name: str, url: str, capture: CaptureConfig = CAPTURE) -> CameraReader:
    r = CameraReader(CameraConfig(name=name, url=url), capture, seed=0)
    readers.append(r)
    r.start()
    return r


def socket_kinds(pid: int) -> set[str]:
    """Which IP socket kinds (``tcp``, ``udp``) process ``pid`` holds open, from /proc."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    kinds = set()
    for kind in ("tcp", "udp"):
        for line in Path(f"/proc/{pid}/net/{kind}").read_text().splitlines()[1:]:
            if line.split()[9] in inodes:
                kinds.add(kind)
    return kinds


@pytest.mark.parametrize("transport", ["tcp", "udp"])
def test_reads_frames_with_the_configured_transport(rtsp_server, readers, transport):
    import dataclasses

    capture = dataclasses.replace(CAPTURE, transport=transport)
    cam = reader(readers, "cam1", rtsp_server.url("cam1"), capture)
    frame = cam.wait_frame(timeout=30)
    # RTP over the RTSP TCP connection, or separate UDP ports for RTP/RTCP.
    assert socket_kinds(cam.child_pid) == ({"tcp"} if transport == "tcp" else {"tcp", "udp"})
    assert frame is not None and frame.rgb.shape == (240, 320, 3) and frame.camera == "cam1"
    newer = cam.wait_frame(frame.index, timeout=10)
    assert newer is not None and newer.index > frame.index and newer.captured_at >= frame.captured_at
    s = cam.stats()
    assert s.state == "live" and s.width == 320 and s.height == 240 and s.frames > 0 and s.accepted >= 2
    assert s.nominal_fps == pytest.approx(10.0, rel=0.2)
    assert s.rejected_total == 0


def test_video_file_source_loops(rtsp_video, readers):
    cam = reader(readers, "replay", str(rtsp_video))  # 3 s file: must keep delivering past its end
    assert cam.wait_frame(timeout=30) is not None
    assert wait_for(lambda: cam.stats().frames > 45, 20)
    assert cam.stats().state == "live" and cam.stats().reconnects == 0


def test_server_killed_then_restarted_reconnects_while_other_camera_delivers(rtsp_server, rtsp_video, tmp_path, readers):
    with LoopbackRTSP({"other": rtsp_video}) as other_server:
        a = reader(readers, "cam1", rtsp_server.url("cam1"))
        b = reader(readers, "other", other_server.url("other"))
        assert a.wait_frame(timeout=30) is not None and b.wait_frame(timeout=30) is not None
        rtsp_server.kill_server()
        assert wait_for(lambda: a.stats().state != "live", CAPTURE.read_timeout_s + 5)
        # While cam1 is gone the other camera keeps delivering new frames.
        seen = b.latest().index
        assert b.wait_frame(seen, timeout=5) is not None
        assert b.wait_frame(seen + 2, timeout=5) is not None
        rtsp_server.restart_server()
        restarted = time.monotonic()
        last = a.latest().index
        assert a.wait_frame(last, timeout=15) is not None, "cam1 did not reconnect within 15 s of the restart"
        assert time.monotonic() - restarted <= 15
        s = a.stats()
        assert s.state == "live" and s.reconnects_1h >= 1 and s.last_error
        assert b.stats().reconnects == 0


class SilentServer:
    """Accepts TCP connections on loopback and never answers (a camera whose RTSP stack hung)."""

    def __init__(self) -> None:
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.accepts: list[float] = []
        self._conns: list[socket.socket] = []
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            self._conns.append(conn)
            self.accepts.append(time.monotonic())

    def close(self) -> None:
        self.sock.close()
        for c in self._conns:
            c.close()


def test_silent_server_detected_and_reopened_within_read_timeout_plus_5s(readers):
    silent = SilentServer()
    try:
        cam = reader(readers, "hung", f"rtsp://viewer:{PASSWORD}@127.0.0.1:{silent.port}/stream")
        assert wait_for(lambda: len(silent.accepts) >= 1, 20)
        first = silent.accepts[0]
        assert wait_for(lambda: len(silent.accepts) >= 2, CAPTURE.read_timeout_s + 5 + 1)
        assert silent.accepts[1] - first <= CAPTURE.read_timeout_s + 5
        s = cam.stats()
        assert s.state != "live" and s.accepted == 0 and s.last_error
        assert PASSWORD not in repr(s)
    finally:
        silent.close()


def test_stuck_grabber_is_killed_by_the_watchdog_without_blocking_others(rtsp_server, rtsp_video, readers):
    rtsp_server.start_stream("cam2", rtsp_video)
    a = reader(readers, "cam1", rtsp_server.url("cam1"))
    b = reader(readers, "cam2", rtsp_server.url("cam2"))
    assert a.wait_frame(timeout=30) is not None and b.wait_frame(timeout=30) is not None
    stuck_pid = a.child_pid
    assert stuck_pid is not None
    os.kill(stuck_pid, signal.SIGSTOP)  # the grabber hangs like a native read that never returns
    seen = b.latest().index
    assert b.wait_frame(seen + 2, timeout=5) is not None  # cam2 is not blocked
    assert wait_for(lambda: a.stats().stalls_1h >= 1, CAPTURE.read_timeout_s + 5)
    assert "killed and restarted" in a.stats().last_error
    last = a.latest().index
    assert a.wait_frame(last, timeout=20) is not None
    assert a.child_pid != stuck_pid


def test_camera_down_at_start_is_picked_up_when_it_appears(rtsp_server, rtsp_video, readers):
    cam = reader(readers, "late", rtsp_server.url("late"))  # no such mount yet: 404
    assert wait_for(lambda: cam.stats().reconnects >= 2, 30)
    s = cam.stats()
    assert s.state in ("reconnecting", "down") and s.accepted == 0 and "404" in s.last_error
    rtsp_server.start_stream("late", rtsp_video)
    assert cam.wait_frame(timeout=20) is not None
    assert cam.stats().state == "live"


@pytest.mark.parametrize(("source", "reason"), [("color=c=black", "black"), ("color=c=0x808080", "frozen")])
def test_garbage_frames_rejected_and_counted(rtsp_server, tmp_path, readers, source, reason):
    video = make_test_video(tmp_path / f"{reason}.mp4", source=source)
    rtsp_server.start_stream("bad", video)
    cam = reader(readers, "bad", rtsp_server.url("bad"))
    assert wait_for(lambda: cam.stats().rejected[reason] >= 3, 30)
    s = cam.stats()
    if reason == "black":
        assert cam.latest() is None and s.accepted == 0  # nothing reaches registration
    else:
        # The first picture cannot be known frozen; every repeat of it is rejected, so no new frame
        # ever reaches registration after it.
        assert s.accepted == 1 and cam.latest().index == 0 and s.frozen_run >= 3


def test_password_never_in_logs_errors_or_stats(rtsp_server, readers, capfd, caplog):
    caplog.set_level("DEBUG", logger="edgeagent")
    cam = reader(readers, "cam1", rtsp_server.url("cam1", user="viewer", password=PASSWORD))
    missing = reader(readers, "gone", rtsp_server.url("gone", user="viewer", password=PASSWORD))
    assert cam.wait_frame(timeout=30) is not None
    rtsp_server.kill_server()
    assert wait_for(lambda: cam.stats().reconnects >= 2 and missing.stats().reconnects >= 2, 30)
    texts = [repr(cam.stats()), repr(missing.stats()), cam.stats().last_error, missing.stats().last_error, caplog.text]
    out, err = capfd.readouterr()
    texts += [out, err]
    assert "viewer:***@" in " ".join(texts)  # the URL does appear, masked
    for text in texts:
        assert PASSWORD not in text


def test_loopback_leaves_no_process_behind(rtsp_video):
    with LoopbackRTSP({"a": rtsp_video, "b": rtsp_video}) as server:
        pids = server.pids
        assert len(pids) == 3
        server.kill_server()
        server.restart_server()
        pids += server.pids
    for pid in set(pids):
        assert not Path(f"/proc/{pid}").exists() or "Z" in Path(f"/proc/{pid}/stat").read_text().split()[2]


def test_a_clean_stop_signal_to_the_whole_group_does_not_look_like_a_lost_stream(rtsp_server, readers, caplog):
    """Ctrl+C (SIGINT to the process group) and systemd's stop (SIGTERM to the cgroup) reach the grabber
    child too; it leaves stopping to its daemon, so no 'reconnecting' WARNING is logged (issue 32)."""
    import logging
    import signal
    import time

    cam = reader(readers, "cam1", rtsp_server.url("cam1"))
    assert cam.wait_frame(timeout=30) is not None
    pid = cam.child_pid
    with caplog.at_level(logging.WARNING, logger="edgeagent"):
        os.kill(pid, signal.SIGINT)
        os.kill(pid, signal.SIGTERM)
        time.sleep(1.5)
        assert cam.child_pid == pid and cam.stats().reconnects == 0  # the same child, still streaming
        cam.stop()
    assert not [r for r in caplog.records if "reconnecting" in r.getMessage()]
