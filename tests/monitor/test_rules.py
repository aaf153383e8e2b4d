"""Alarm rules, hand-computed cases (no state, no I/O)."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.geometry import rotation_from_axis_angle
from edgeagent.monitor.rules import (
    StreamObservation,
    drift_bad,
    mean_pose,
    pose_deviation,
    quality_bad,
    registration_failing_bad,
    scale_bad,
    stream_down_bad,
    stream_frozen_bad,
    to_crane_reference,
)

Z = np.array([0.0, 0.0, 1.0])
X = np.array([1.0, 0.0, 0.0])
# OpenCV camera looking along +x of a z-up site frame, level.
R0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def rz(deg: float) -> np.ndarray:
    return rotation_from_axis_angle(Z, np.radians(deg))


def test_stream_down():
    assert stream_down_bad(StreamObservation("live", last_frame_time=69.0), now=100.0, since=0.0, stream_down_s=30.0) is True
    assert stream_down_bad(StreamObservation("live", last_frame_time=71.0), now=100.0, since=0.0, stream_down_s=30.0) is False
    # Never a frame: the age counts from when the camera was first watched.
    assert stream_down_bad(StreamObservation("reconnecting"), now=100.0, since=90.0, stream_down_s=30.0) is False
    assert stream_down_bad(StreamObservation("reconnecting"), now=100.0, since=60.0, stream_down_s=30.0) is True
    assert stream_down_bad(StreamObservation("down", last_frame_time=99.0), now=100.0, since=0.0, stream_down_s=30.0) is True
    assert stream_down_bad(StreamObservation("disabled"), now=100.0, since=0.0, stream_down_s=30.0) is None


def test_stream_frozen():
    assert stream_frozen_bad(StreamObservation("live", identical_frames=5), 5) is True
    assert stream_frozen_bad(StreamObservation("live", identical_frames=4), 5) is False
    assert stream_frozen_bad(StreamObservation("reconnecting", identical_frames=9), 5) is None


def test_registration_failing():
    assert registration_failing_bad("failed") and registration_failing_bad("rejected")
    assert not registration_failing_bad("ok")


def test_quality():
    assert quality_bad(0.6, 0.5, max_rmse_m=0.5, min_ratio=0.15) is True
    assert quality_bad(0.1, 0.10, max_rmse_m=0.5, min_ratio=0.15) is True
    assert quality_bad(0.4, 0.20, max_rmse_m=0.5, min_ratio=0.15) is False
    assert quality_bad(None, 0.20, max_rmse_m=0.5, min_ratio=0.15) is False
    assert quality_bad(None, None, max_rmse_m=0.5, min_ratio=0.15) is None


def test_scale():
    assert scale_bad(1.0, 0.4, [], max_spread=0.3, max_change=0.2) is True
    # median of [1.0, 1.0, 1.1] is 1.0: 1.3 is 30 % off, 1.1 is 10 % off
    assert scale_bad(1.3, 0.1, [1.0, 1.0, 1.1], max_spread=0.3, max_change=0.2) is True
    assert scale_bad(1.1, 0.1, [1.0, 1.0, 1.1], max_spread=0.3, max_change=0.2) is False
    assert scale_bad(None, None, [1.0], max_spread=0.3, max_change=0.2) is None


def test_fixed_mount_deviation():
    base_c = np.array([1.0, 2.0, 3.0])
    dev = pose_deviation("fixed", base_c + [0.3, 0.4, 0.0], R0, base_c, R0)
    assert dev.distance_m == pytest.approx(0.5) and dev.angle_deg == pytest.approx(0.0)
    assert not drift_bad(dev, drift_m=0.5, drift_deg=2.0)  # exactly at the threshold is not past it
    assert drift_bad(pose_deviation("fixed", base_c + [0.6, 0.8, 0.0], R0, base_c, R0), 0.5, 2.0)
    tilted = rotation_from_axis_angle(X, np.radians(3.0)) @ R0
    dev = pose_deviation("fixed", base_c, tilted, base_c, R0)
    assert dev.angle_deg == pytest.approx(3.0) and drift_bad(dev, 0.5, 2.0)


def test_ptz_rotation_alone_is_not_drift():
    c = np.array([5.0, 5.0, 8.0])
    dev = pose_deviation("ptz", c, rz(40.0) @ R0, c, R0)
    assert dev.angle_deg is None and dev.distance_m == pytest.approx(0.0)
    assert not drift_bad(dev, 0.5, 2.0)
    assert drift_bad(pose_deviation("ptz", c + [1.0, 0.0, 0.0], R0, c, R0), 0.5, 2.0)


def test_crane_slew_is_not_drift():
    mast = (0.0, 0.0)
    base_c, base_r = to_crane_reference(np.array([12.0, 0.0, 30.0]), R0, mast)
    np.testing.assert_allclose(base_c, [12.0, 0.0, 30.0])
    # Slewed 90 degrees: on the circle, orientation turned with the jib.
    dev = pose_deviation("crane", np.array([0.0, 12.0, 30.0]), rz(90.0) @ R0, base_c, base_r, mast, 12.0)
    assert dev.distance_m == pytest.approx(0.0, abs=1e-9) and dev.angle_deg is None
    assert not drift_bad(dev, 0.5, 2.0)
    # 0.6 m outward and 0.4 m up: sqrt(0.36 + 0.16) = 0.7211 m off the circle.
    dev = pose_deviation("crane", np.array([0.0, 12.6, 30.4]), rz(90.0) @ R0, base_c, base_r, mast, 12.0)
    assert dev.radial_m == pytest.approx(0.6) and dev.height_m == pytest.approx(0.4)
    assert dev.distance_m == pytest.approx(0.72111, abs=1e-4) and drift_bad(dev, 0.5, 2.0)
    # On the circle but panned 30 degrees on its own head beyond the slew: a view change, not drift.
    dev = pose_deviation("crane", np.array([0.0, 12.0, 30.0]), rz(120.0) @ R0, base_c, base_r, mast, 12.0)
    assert dev.angle_deg is None and not drift_bad(dev, 0.5, 2.0)


def test_crane_reference_of_a_slewed_pose():
    c, r = to_crane_reference(np.array([-10.0, 10.0, 20.0]), rz(135.0) @ R0, (2.0, -2.0))
    # distance from the mast is hypot(12, 12); azimuth 135 deg -> back to +x
    np.testing.assert_allclose(c, [2.0 + np.hypot(12.0, 12.0), -2.0, 20.0], atol=1e-9)
    np.testing.assert_allclose(r, R0, atol=1e-9)


def test_mean_pose():
    centres = [np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]), np.array([10.0, 0.0, 0.0])]
    rotations = [rz(-5.0) @ R0, R0, rz(5.0) @ R0]
    c, r = mean_pose(centres, rotations)
    np.testing.assert_allclose(c, [1.0, 0.0, 0.0])  # the median ignores the outlier
    np.testing.assert_allclose(r, R0, atol=1e-9)
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_stream_observation_from_capture_stats():
    from edgeagent.capture.health import CameraStats

    stats = CameraStats(camera="c", url="rtsp://h/1", state="live", fps=5.0, nominal_fps=5.0, frames=10, accepted=3,
                        rejected={"frozen": 6}, frozen_run=6, stalls_1h=0, reconnects_1h=0, reconnects=0,
                        last_frame_at=12.0, last_error="", quality="good", width=64, height=48, updated=13.0)
    obs = StreamObservation.from_stats(stats)
    assert obs == StreamObservation("live", 12.0, 6, "")
    assert stream_frozen_bad(obs, 5) is True
