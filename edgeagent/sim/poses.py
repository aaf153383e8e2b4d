"""Survey flight plan and crane-camera schedules (pure: presets in, poses out)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from edgeagent.sim.render import Pose, look_at, yaw_pitch_rotation
from edgeagent.sim.scene import BUILDING, MAST_XY

__all__ = ["SurveyShot", "FrameState", "survey_plan", "camera_schedule", "building_centre", "mount_point"]


def building_centre() -> np.ndarray:
    """Centre of the building footprint at ground level (site frame, metres)."""
    x0, y0, x1, y1 = BUILDING
    return np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])


def mount_point(radius: float, height: float, slew_deg: float) -> np.ndarray:
    """Point at ``radius`` from the mast axis in direction ``slew_deg`` at ``height`` (site frame, metres)."""
    a = np.radians(slew_deg)
    return np.array([MAST_XY[0] + radius * np.cos(a), MAST_XY[1] + radius * np.sin(a), height])


@dataclass(frozen=True)
class SurveyShot:
    """One UAV survey image: name (file name), kind (orbit30/orbit50/nadir), pose."""

    name: str
    kind: str
    altitude: float
    pose: Pose


def survey_plan(preset: dict, arc_centre_deg: float) -> list[SurveyShot]:
    """Oblique orbits around the building at the preset's altitudes plus a nadir grid.

    Partial arcs (tiny preset) are centred on ``arc_centre_deg`` (azimuth from the building centre,
    degrees), so that the few survey images look at what the crane camera sees.
    """
    bc = building_centre()
    target = bc + np.array([0, 0, 1.5])
    shots: list[SurveyShot] = []
    for prefix, alt, radius, count, arc in preset["orbits"]:
        if arc >= 360.0:
            az = arc_centre_deg + np.arange(count) * 360.0 / count
        else:
            az = arc_centre_deg + np.linspace(-arc / 2, arc / 2, count)
        for k, a in enumerate(az):
            r = np.radians(a)
            c = bc + np.array([radius * np.cos(r), radius * np.sin(r), alt])
            shots.append(SurveyShot(f"{prefix}_{k:03d}.jpg", prefix, alt, Pose.from_centre(look_at(c, target), c)))
    nd = preset["nadir"]
    k = 0
    for iy in range(nd["ny"]):
        for ix in range(nd["nx"]):
            # Serpentine flight lines, image "up" along +y.
            jx = ix if iy % 2 == 0 else nd["nx"] - 1 - ix
            c = bc + np.array(
                [(jx - (nd["nx"] - 1) / 2) * nd["spacing"], (iy - (nd["ny"] - 1) / 2) * nd["spacing"], nd["altitude"]]
            )
            shots.append(SurveyShot(f"nadir_{k:03d}.jpg", "nadir", nd["altitude"], Pose.from_centre(yaw_pitch_rotation(90.0, -90.0), c)))
            k += 1
    return shots


@dataclass(frozen=True)
class FrameState:
    """One crane-camera frame: schedule state and its ground-truth pose (site frame)."""

    index: int
    segment: int
    kind: str
    slew_deg: float
    pan_deg: float
    pitch_deg: float
    shifted: bool
    stage: int
    pose: Pose = field(repr=False)


def camera_schedule(
    spec: dict, schedule: list, stages: list[int], shift: dict
) -> list[FrameState]:
    """Expand a schedule (see :mod:`edgeagent.sim.presets`) into per-frame states and poses.

    ``spec``: the camera's height, radius, mount, initial slew, pan and pitch. ``shift``: the unplanned
    shift applied from its frame on (``translation`` metres in the site frame, ``yaw``/``pitch``/``roll``
    degrees). Frames are split evenly over ``stages`` in order (site progress over time).
    """
    slew, pan, pitch = spec["slew0"], spec["pan0"], spec["pitch"]
    shifted = False
    n_total = sum(n for _, n, _ in schedule)
    frames: list[FrameState] = []
    i = 0
    for s, (kind, n, amount) in enumerate(schedule):
        for j in range(n):
            if kind == "pan":
                pan += amount / n
            elif kind == "tilt":
                pitch += amount / n
            elif kind == "slew" and spec["mount"] == "crane":
                # A camera on the mast does not ride the slewing part: a slew leaves its view unchanged.
                slew += amount / n
            elif kind == "shift" and j == 0:
                shifted = True
            centre = mount_point(spec["radius"], spec["height"], slew)
            yaw = slew + pan
            roll = 0.0
            p = pitch
            if shifted:
                centre = centre + np.asarray(shift["translation"], np.float64)
                yaw += shift["yaw"]
                p += shift["pitch"]
                roll = shift["roll"]
            R = yaw_pitch_rotation(yaw, p, roll)
            stage = stages[min(len(stages) - 1, i * len(stages) // n_total)]
            frames.append(FrameState(i, s, kind, float(slew), float(pan), float(p), shifted, stage, Pose.from_centre(R, centre)))
            i += 1
    return frames
