"""Pure capture rules: frame checks, backoff, connection quality, event windows."""

from __future__ import annotations

import random

import numpy as np
import pytest

from edgeagent.capture.health import EventWindow, backoff_delay, connection_quality, frame_problem


def scene(seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (48, 64, 3), dtype=np.uint8)


def test_scene_passes_and_identical_repeat_is_frozen():
    a = scene()
    reason, digest = frame_problem(a, None)
    assert reason is None and digest is not None
    assert frame_problem(a.copy(), digest)[0] == "frozen"
    b = a.copy()
    b[0, 0, 0] ^= 1  # one grey level in one pixel is a different frame
    assert frame_problem(b, digest)[0] is None


def test_black_frame_rejected_even_with_sensor_noise():
    noisy_black = np.random.default_rng(1).integers(0, 6, (48, 64, 3), dtype=np.uint8)
    assert frame_problem(noisy_black, None)[0] == "black"
    dark_scene = (scene() // 8).astype(np.uint8)  # dark but textured: mean ~16, large spread
    assert frame_problem(dark_scene, None)[0] is None


@pytest.mark.parametrize(
    "image",
    [None, np.zeros((0, 0, 3), np.uint8), np.zeros((48, 64), np.uint8), np.zeros((48, 64, 3), np.float32), np.zeros((8, 8, 3), np.uint8)],
    ids=["none", "empty", "grey", "float", "tiny"],
)
def test_undecodable(image):
    assert frame_problem(image, None) == ("undecodable", None)


def test_backoff_grows_exponentially_with_jitter_and_cap():
    rng = random.Random(0)
    for attempt, step in [(0, 1.0), (1, 2.0), (2, 4.0), (3, 8.0), (10, 30.0)]:
        delays = [backoff_delay(attempt, 1.0, 30.0, rng) for _ in range(200)]
        assert step / 2 <= min(delays) and max(delays) <= step
        assert max(delays) - min(delays) > step / 4  # jitter spreads the cameras out


def test_connection_quality_labels():
    assert connection_quality("live", 10.0, 10.0, 0, 0) == "good"
    assert connection_quality("live", 10.0, 10.0, 1, 1) == "fair"
    assert connection_quality("live", 4.0, 10.0, 0, 0) == "poor"
    assert connection_quality("live", 10.0, 10.0, 3, 2) == "poor"
    assert connection_quality("reconnecting", 10.0, 10.0, 0, 0) == "poor"
    assert connection_quality("live", 3.0, 0.0, 0, 0) == "good"  # unknown nominal rate


def test_event_window_forgets_old_events():
    w = EventWindow(3600.0)
    for t in (0.0, 100.0, 3000.0):
        w.add(t)
    assert w.count(3000.0) == 3
    assert w.count(3650.0) == 2
    assert w.count(7000.0) == 0
    assert w.total == 3
