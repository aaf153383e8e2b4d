"""edgeagent sets OpenCV's thread-pool spin waits off before OpenCV loads (edgeagent/__init__.py), and keeps
an operator's own values."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import edgeagent

PROBE = ("import sys, os, json; import edgeagent; loaded = 'cv2' in sys.modules; import cv2; "
         "print(json.dumps({'loaded_before': loaded, 'env': {k: os.environ.get(k) for k in edgeagent.OPENCV_POOL_DEFAULTS}}))")


def _probe(env: dict[str, str]) -> dict:
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True, timeout=120)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_spin_waits_are_off_before_opencv_loads_and_an_operator_s_value_wins():
    base = {k: v for k, v in os.environ.items() if k not in edgeagent.OPENCV_POOL_DEFAULTS}
    got = _probe(base)
    assert got["loaded_before"] is False  # the package itself does not import cv2: the values are in time
    assert got["env"] == edgeagent.OPENCV_POOL_DEFAULTS
    got = _probe({**base, "OPENCV_THREAD_POOL_ACTIVE_WAIT_WORKER": "2000"})
    assert got["env"]["OPENCV_THREAD_POOL_ACTIVE_WAIT_WORKER"] == "2000"
    assert got["env"]["OPENCV_THREAD_POOL_ACTIVE_WAIT_MAIN"] == "0"
