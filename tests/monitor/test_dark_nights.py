"""A camera that is dark every night: its night frames are refused with the reason, the health alarm says
so and clears by day, and no night ever raises a drift alarm (issue 30 item 4).

Real frames of the tiny site under the simulator's conditions (``sim_tiny_conditions``: overcast, fog,
night-dark, low-sun, clear, floodlit night), registered by the daemon's registration with the real survey
bundle, then fed to the real alarm monitor as days and nights repeat.
"""

from __future__ import annotations

import cv2
import pytest

from edgeagent.config import AlarmsConfig, CameraConfig, Config, SiteConfig
from edgeagent.monitor import AlarmEvent, AlarmMonitor
from edgeagent.registration import register_frame
from edgeagent.registration.metrics import pose_errors
from tests.fixtures.sim import TINY_CONDITIONS


@pytest.fixture(scope="module")
def by_condition(sim_tiny_conditions, reference_tiny):
    from edgeagent.bench.registration import Site, survey_picker
    from edgeagent.survey.bundle import ReferenceBundle

    site = Site(sim_tiny_conditions)
    bundle = ReferenceBundle.load(reference_tiny)
    cfg = Config(site=SiteConfig(aoi=site.aoi))
    pick, _ = survey_picker(bundle, cfg)
    out = {}
    for f in site.frames:
        rgb = cv2.cvtColor(cv2.imread(str(f["file"])), cv2.COLOR_BGR2RGB)
        res = register_frame(rgb, bundle, pick(rgb, f), cfg)
        err = pose_errors(res.camera_centre, res.camera_rotation, f["cam_from_world"]) if res.ok else None
        out[TINY_CONDITIONS[f["index"]]] = (res, err)
    cam = site.meta["cameras"][0]
    camera = CameraConfig(name=cam["name"], url="rtsp://h/1", mount="crane", mast_xy=tuple(cam["mast_xy"]),
                          jib_radius_m=float(cam["radius_m"]))
    return out, camera


def test_dark_nights_are_refused_with_the_reason_and_never_raise_drift(by_condition):
    out, camera = by_condition
    dark, _ = out["night-dark"]
    assert dark.status == "rejected" and dark.reason.startswith("too dark"), dark.reason
    # whatever registers at night is right (the drift alarm's scale: 0.5 m / 2 deg)
    night, err = out["night"]
    if night.ok:
        assert err["centre_err_m"] < 0.5 and err["rotation_err_deg"] < 2.0, err
    day = [out[c][0] for c in ("clear", "overcast", "low-sun")]
    assert all(r.ok for r in day), [(r.status, r.reason) for r in day]

    mon = AlarmMonitor(AlarmsConfig(raise_after=3, clear_after=3, baseline_registrations=3), [camera])
    events, t = [], 0.0
    for _ in range(4):  # four days: 9 daylight frames, then a night of 12 dark ones (and a floodlit one)
        for r in day * 3:
            events += mon.observe_registration(camera.name, r, t)
            t += 600.0
        for r in [dark] * 6 + [night] + [dark] * 6:
            events += mon.observe_registration(camera.name, r, t)
            t += 600.0
    alarms = [e for e in events if isinstance(e, AlarmEvent)]
    assert not [e for e in alarms if e.kind == "pose_drift"], alarms
    raised = [e for e in alarms if e.kind == "registration_failing" and e.action == "raise"]
    cleared = [e for e in alarms if e.kind == "registration_failing" and e.action == "clear"]
    assert len(raised) == 4 and len(cleared) == 3, alarms  # each night raises, each morning clears
    assert all("too dark" in e.message for e in raised), [e.message for e in raised]
