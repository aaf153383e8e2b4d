"""capture stage (docs/capture.md; its room and arrows: docs/architecture.md): one supervised reader per camera, newest frame only.

:class:`CameraReader` (``reader.py``) runs each camera's OpenCV/FFmpeg grabber in a child process with a
parent-side watchdog; :mod:`edgeagent.capture.health` holds the pure rules (frame checks, backoff,
connection quality); :class:`edgeagent.capture.loopback.LoopbackRTSP` is a real RTSP server on loopback
for tests and the demo. See docs/capture.md.
"""

from edgeagent.capture.health import CameraStats, Frame
from edgeagent.capture.reader import CameraReader

__all__ = ["CameraReader", "CameraStats", "Frame"]
