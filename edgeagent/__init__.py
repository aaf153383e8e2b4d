"""edgeagent: registered, metric 3D point clouds of a construction site from its surveillance cameras."""

import os as _os

__version__ = "0.1.0"
__all__ = ["__version__", "OPENCV_POOL_DEFAULTS"]

#: OpenCV's own thread pool (pthreads in the opencv-python wheels) lets an idle worker spin, and the caller
#: spin while it waits, before either sleeps (``OPENCV_THREAD_POOL_ACTIVE_WAIT_*``, read once when OpenCV
#: loads). On the site PC's few cores every spin is taken from a camera thread or the plane sweep doing
#: work: measured on this project's 2-core machine, quiet (docs/densify.md "Where the time goes"), SIFT on a
#: 1080p frame 0.50 -> 0.42 CPU-s and 0.29 -> 0.24 s wall, `bench dense` 1.48 -> 1.35 CPU-s a frame, with
#: the spins off. Set here, before any module imports cv2; a value already in the environment is kept.
OPENCV_POOL_DEFAULTS = {"OPENCV_THREAD_POOL_ACTIVE_WAIT_WORKER": "0", "OPENCV_THREAD_POOL_ACTIVE_WAIT_MAIN": "0"}
for _k, _v in OPENCV_POOL_DEFAULTS.items():
    _os.environ.setdefault(_k, _v)
