"""Frames reach the daemon through the grabber's shared-memory ring (real RTSP over loopback)."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.capture import CameraReader
from edgeagent.capture.ring import SHM_DIR
from edgeagent.config import CameraConfig, CaptureConfig

pytestmark = pytest.mark.rtsp

CAPTURE = CaptureConfig(transport="tcp", open_timeout_s=3.0, read_timeout_s=3.0, backoff_initial_s=0.5, backoff_max_s=2.0)


def test_frames_come_through_the_ring_and_leave_nothing_in_dev_shm(rtsp_server):
    cam = CameraReader(CameraConfig(name="cam1", url=rtsp_server.url("cam1")), CAPTURE, seed=0)
    cam.start()
    try:
        frame = cam.wait_frame(timeout=30)
        assert frame is not None and frame.rgb.shape == (240, 320, 3) and frame.rgb.dtype == np.uint8
        assert cam._ring is not None  # the shared-memory path, not the pipe fallback
        assert frame.rgb.std() > 5  # a picture, not an empty slot
        assert cam.latest() is cam.latest()  # copied out once, the same frame until a newer one
        newer = cam.wait_frame(frame.index, timeout=10)
        assert newer is not None and newer.index > frame.index and not np.shares_memory(newer.rgb, frame.rgb)
        pid = cam.child_pid
        assert not list(SHM_DIR.glob(f"edgeagent-{pid}-*"))  # unlinked as soon as the daemon mapped it
    finally:
        cam.stop()
    assert cam.latest() is not None  # the newest frame outlives its connection
