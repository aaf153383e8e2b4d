"""Named generation presets (plain dicts, hloc-style): image sizes, counts, schedules, cloud density.

Crane-camera schedules are lists of segments ``(kind, frames, amount)``:

- ``still``: the camera does not move for ``frames`` frames;
- ``pan``: the pan-tilt head turns by ``amount`` degrees (yaw) over ``frames`` frames;
- ``tilt``: the head tilts by ``amount`` degrees over ``frames`` frames;
- ``slew``: the crane slews by ``amount`` degrees about the mast over ``frames`` frames (jib and cab
  cameras ride on the slewing part, so their centre moves on the slewing circle);
- ``shift``: one sudden unplanned shift at the segment's first frame (the mount is knocked: the centre
  leaves the slewing circle and the view turns), followed by ``frames - 1`` still frames.
"""

from __future__ import annotations

from typing import Any

__all__ = ["PRESETS", "CAMERAS"]

#: The three crane cameras of the paper (heights above ground, metres). ``radius`` is the distance of
#: the camera from the mast axis; ``mount`` follows docs/alarms.md "pose_drift by mount" (crane: only deviation from the
#: slewing circle counts as drift; ptz: a pan/tilt camera on the mast, which does not slew, so its
#: pans are view changes and only a moved centre is drift).
CAMERAS: dict[str, dict[str, Any]] = {
    "jib": {"height": 30.2, "radius": 16.0, "mount": "crane", "slew0": 142.0, "pan0": 0.0, "pitch": -52.0},
    "cab": {"height": 28.2, "radius": 2.6, "mount": "crane", "slew0": 142.0, "pan0": 8.0, "pitch": -34.0},
    "mast": {"height": 14.3, "radius": 1.6, "mount": "ptz", "slew0": 130.0, "pan0": 0.0, "pitch": -22.0},
}

# Mostly still, as crane cameras are: still frames cost no extra rendering.
_SCHEDULE_30 = [
    ("still", 8, 0.0),
    ("pan", 4, 12.0),
    ("still", 5, 0.0),
    ("slew", 4, -16.0),
    ("still", 3, 0.0),
    ("pan", 2, -6.0),
    ("shift", 4, 0.0),
]

PRESETS: dict[str, dict[str, Any]] = {
    "tiny": {
        "survey_size": (800, 600),
        "survey_hfov": 72.0,
        # (name prefix, altitude m, ground radius m, number, arc degrees or 360 for a full orbit)
        "orbits": [("orbit30", 30.0, 30.0, 6, 100.0), ("orbit50", 50.0, 36.0, 4, 75.0)],
        "nadir": {"altitude": 50.0, "nx": 2, "ny": 1, "spacing": 12.0},
        "camera_names": ["jib"],
        "camera_size": (960, 540),
        "camera_hfov": 68.0,
        "schedule": [("still", 2, 0.0), ("pan", 1, 6.0), ("slew", 1, -8.0), ("still", 1, 0.0), ("shift", 1, 0.0)],
        "fps": 2.0,
        "stages": [0],
        "cloud_spacing": 0.014,  # 1 point per 1.96 cm^2
        "jpeg_quality": 92,
    },
    "small": {
        "survey_size": (1600, 1200),
        "survey_hfov": 72.0,
        "orbits": [("orbit30", 30.0, 30.0, 16, 360.0), ("orbit50", 50.0, 36.0, 12, 360.0)],
        "nadir": {"altitude": 50.0, "nx": 4, "ny": 3, "spacing": 14.0},
        "camera_names": ["jib", "cab", "mast"],
        "camera_size": (1920, 1080),
        "camera_hfov": 68.0,
        "schedule": _SCHEDULE_30,
        "fps": 2.0,
        "stages": [0, 1],
        "cloud_spacing": 0.014,
        "jpeg_quality": 92,
    },
    "paper": {
        "survey_size": (3840, 2160),
        "survey_hfov": 72.0,
        "orbits": [("orbit30", 30.0, 30.0, 36, 360.0), ("orbit50", 50.0, 36.0, 24, 360.0)],
        "nadir": {"altitude": 50.0, "nx": 5, "ny": 4, "spacing": 12.0},
        "camera_names": ["jib", "cab", "mast"],
        "camera_size": (3840, 2160),
        "camera_hfov": 68.0,
        "schedule": _SCHEDULE_30 + [("still", 4, 0.0), ("slew", 6, 25.0), ("still", 4, 0.0)],
        "fps": 2.0,
        "stages": [0, 1, 2],
        "cloud_spacing": 0.014,
        "jpeg_quality": 92,
    },
}
#: The small site where the upper site cabin is taken away, an inner block wall taken down and a timber stack
#: used up between the stages (stage 0 and so the survey as in "small"): removal larger than the depth noise,
#: where the crane cameras see it, for ``bench changes``.
PRESETS["small-removal"] = {**PRESETS["small"], "removals": True}
