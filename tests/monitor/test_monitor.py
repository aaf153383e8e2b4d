"""AlarmMonitor over sequences of real RegistrationResult records (no I/O)."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.config import AlarmsConfig, CameraConfig, RegistrationConfig
from edgeagent.geometry import rotation_from_axis_angle, sim3_matrix
from edgeagent.monitor import AlarmEvent, AlarmMonitor, BaselineEvent, StreamObservation
from edgeagent.registration.result import RegistrationResult

R0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
CFG = AlarmsConfig(raise_after=3, clear_after=2, baseline_registrations=3)
CAMS = (
    CameraConfig(name="fix", url="rtsp://u:pw@h/1", mount="fixed"),
    CameraConfig(name="ptz", url="rtsp://h/2", mount="ptz"),
    CameraConfig(name="crane", url="rtsp://h/3", mount="crane", mast_xy=(0.0, 0.0), jib_radius_m=12.0),
)


def rz(deg: float) -> np.ndarray:
    return rotation_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.radians(deg))


def ok(centre, rotation=R0, **kw) -> RegistrationResult:
    c = np.asarray(centre, dtype=np.float64)
    return RegistrationResult(status="ok", method="pnp", world_from_camera=sim3_matrix(1.0, rotation, c),
                              inlier_rmse_m=0.05, inlier_ratio=0.6, **kw)


def failed(reason="no matches") -> RegistrationResult:
    return RegistrationResult(status="failed", method="pnp", reason=reason)


def kinds(events, action=None):
    return [(e.camera, e.kind) for e in events if isinstance(e, AlarmEvent) and (action is None or e.action == action)]


def feed(mon, camera, results, t0=0.0):
    events = []
    for i, r in enumerate(results):
        events += mon.observe_registration(camera, r, t0 + i)
    return events


def test_registration_failing_raises_after_three_and_clears_after_two():
    mon = AlarmMonitor(CFG, CAMS)
    events = feed(mon, "fix", [failed(), failed(), failed("survey image has no tie points")])
    assert kinds(events) == [("fix", "registration_failing")]
    ev = events[0]
    assert ev.action == "raise" and ev.time == 2.0 and "no tie points" in ev.message and ev.severity == "warning"
    events = feed(mon, "fix", [ok([0, 0, 0]), ok([0, 0, 0])], t0=10.0)
    assert kinds(events, "clear") == [("fix", "registration_failing")]


def test_baseline_then_drift_on_a_fixed_camera():
    mon = AlarmMonitor(CFG, CAMS)
    events = feed(mon, "fix", [ok([1.0, 0, 0]), ok([1.1, 0, 0]), ok([0.9, 0, 0])])
    base = [e for e in events if isinstance(e, BaselineEvent)]
    assert len(base) == 1 and base[0].n_registrations == 3
    np.testing.assert_allclose(base[0].centre, [1.0, 0, 0])
    assert feed(mon, "fix", [ok([1.3, 0, 0])] * 5, t0=3) == []  # 0.3 m < drift_m
    events = feed(mon, "fix", [ok([2.0, 0, 0])] * 3, t0=10)
    assert kinds(events, "raise") == [("fix", "pose_drift")]
    assert "1.00 m" in events[0].message and events[0].severity == "critical"
    mon.reset_baseline("fix")
    assert mon.baseline("fix") is None and ("fix", "pose_drift") not in mon.active()


def test_crane_slewing_never_raises_but_leaving_the_circle_does():
    mon = AlarmMonitor(CFG, CAMS)
    slewing = [ok([12 * np.cos(np.radians(a)), 12 * np.sin(np.radians(a)), 30.0], rz(a) @ R0) for a in range(0, 360, 15)]
    events = feed(mon, "crane", slewing)
    assert kinds(events) == [] and mon.baseline("crane") is not None
    off = [ok([0.0, 13.0, 30.0], rz(90.0) @ R0)] * 3  # 1 m outside the 12 m circle
    events = feed(mon, "crane", off, t0=100)
    assert kinds(events, "raise") == [("crane", "pose_drift")] and "off the slewing circle" in events[0].message


def test_ptz_panning_is_a_view_change():
    mon = AlarmMonitor(CFG, CAMS)
    events = feed(mon, "ptz", [ok([5, 5, 8], rz(a) @ R0) for a in (0, 30, 60, 90, 120, 150, 180)])
    assert kinds(events) == []


def test_quality_and_scale():
    mon = AlarmMonitor(CFG, CAMS)
    bad = RegistrationResult(status="rejected", method="2dfm-ransac", reason="rmse", inlier_rmse_m=0.9, inlier_ratio=0.5)
    events = feed(mon, "fix", [bad] * 3)
    assert set(kinds(events, "raise")) == {("fix", "quality_degraded"), ("fix", "registration_failing")}
    msg = next(e.message for e in events if e.kind == "quality_degraded")
    assert "inlier RMSE 0.90 m (warn above 0.3)" in msg
    # 2dfm scales: steady at 1.0, then three frames 50 % off
    steady = [ok([0, 0, 0], scale=1.0, scale_spread=0.05)] * 4
    jump = [ok([0, 0, 0], scale=1.5, scale_spread=0.05)] * 3
    events = feed(mon, "fix", steady + jump, t0=10)
    assert kinds(events, "raise") == [("fix", "scale_unstable")]


def test_stream_rules():
    mon = AlarmMonitor(CFG, CAMS, now=0.0)
    events = []
    for t in (40.0, 50.0, 60.0):  # stream_down_s 30: no frame since start
        events += mon.observe_stream("fix", StreamObservation("reconnecting", last_error="rtsp://u:pw@h/1 refused"), t)
    assert kinds(events) == [("fix", "stream_down")] and "pw" not in events[0].message
    for t in (61.0, 62.0):
        events = mon.observe_stream("fix", StreamObservation("live", last_frame_time=t, identical_frames=6), t)
    assert kinds(events, "clear") == [("fix", "stream_down")]
    events = mon.observe_stream("fix", StreamObservation("live", last_frame_time=63.0, identical_frames=7), 63.0)
    assert kinds(events, "raise") == [("fix", "stream_frozen")]


def test_store_failing_and_resume_from_active():
    mon = AlarmMonitor(CFG, CAMS)
    events = []
    for t in range(3):
        events += mon.observe_store(False, float(t), "database or disk is full")
    assert kinds(events) == [(None, "store_failing")] and "disk is full" in events[0].message
    assert (None, "store_failing") in mon.active()
    # A restarted monitor that finds the alarm active clears it after clear_after good writes.
    mon2 = AlarmMonitor(CFG, CAMS, active=[(None, "store_failing"), ("fix", "stream_down"), ("gone", "stream_down")])
    assert mon2.active() == {(None, "store_failing"), ("fix", "stream_down")}
    assert mon2.observe_store(True, 10.0) == []
    assert kinds(mon2.observe_store(True, 11.0), "clear") == [(None, "store_failing")]


@pytest.mark.parametrize("status", ["failed", "rejected"])
def test_no_pose_from_results_that_are_not_ok(status):
    # A not-ok result that carries a pose anyway (a method's bug, a hand-made record) must still not
    # feed the baseline: the monitor reads the status, not the presence of a pose.
    mon = AlarmMonitor(CFG, CAMS)
    pose = sim3_matrix(1.0, R0, np.array([1.0, 2.0, 3.0]))
    r = RegistrationResult(status=status, method="pnp", reason="too few inliers", world_from_camera=pose,
                           camera_centre=np.array([1.0, 2.0, 3.0]), camera_rotation=R0)
    events = feed(mon, "fix", [r] * 5)
    assert mon.baseline("fix") is None
    assert not [e for e in events if isinstance(e, BaselineEvent)]
    # The same records marked ok do make the baseline (so the test can tell the two apart).
    mon_ok = AlarmMonitor(CFG, CAMS)
    feed(mon_ok, "fix", [RegistrationResult(status="ok", method="pnp", world_from_camera=pose)] * 5)
    assert mon_ok.baseline("fix") is not None


def test_unknown_camera_is_named():
    with pytest.raises(KeyError, match="'nope' is not configured"):
        AlarmMonitor(CFG, CAMS).observe_registration("nope", failed(), 0.0)


def test_quality_warns_on_accepted_frames_ahead_of_the_registration_thresholds():
    """One threshold per quantity lives in [registration]; the alarm warns at quality_margin of it, so an
    accepted frame (RMSE under registration.max_inlier_rmse_m) can still raise quality_degraded."""
    reg = RegistrationConfig(max_inlier_rmse_m=0.4, min_inlier_ratio=0.2, max_scale_spread=0.5)
    mon = AlarmMonitor(AlarmsConfig(raise_after=2, clear_after=2, quality_margin=0.5), CAMS, registration=reg)
    assert (mon.max_inlier_rmse_m, mon.min_inlier_ratio, mon.max_scale_spread) == pytest.approx((0.2, 0.4, 0.25))
    fine = ok([0, 0, 0])  # RMSE 0.05, ratio 0.6
    assert kinds(feed(mon, "fix", [fine, fine])) == []
    worn = RegistrationResult(status="ok", method="pnp", world_from_camera=fine.world_from_camera,
                              inlier_rmse_m=0.3, inlier_ratio=0.6)
    assert kinds(feed(mon, "fix", [worn, worn], t0=5), "raise") == [("fix", "quality_degraded")]
    thin = RegistrationResult(status="ok", method="pnp", world_from_camera=fine.world_from_camera,
                              inlier_rmse_m=0.05, inlier_ratio=0.3)
    mon2 = AlarmMonitor(AlarmsConfig(raise_after=2, clear_after=2, quality_margin=0.5), CAMS, registration=reg)
    assert kinds(feed(mon2, "fix", [thin, thin]), "raise") == [("fix", "quality_degraded")]
