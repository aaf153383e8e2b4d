"""A camera's own recent registrations as a check on its next one: focal length and, for fixed mounts, pose.

pnp estimates the focal length with the pose (P4Pf), so a wrong consensus can come with any focal; and a
fixed camera does not move between frames unless it is knocked. :class:`CameraHistory` holds the
camera's last accepted frames (focal length in frame pixels, centre and rotation in the site frame) and
:meth:`CameraHistory.judge` gives the reason a new frame disagrees with them ('' when it does not):

- **focal**: the frame's focal differs from the median of the accepted ones by more than
  ``registration.max_focal_change_rel`` (relative). Skipped for ``ptz`` mounts (they zoom).
- **pose** (``fixed`` mounts only): the frame's centre is more than ``registration.max_pose_jump_m``
  from the median accepted centre, or its rotation more than ``registration.max_pose_jump_deg`` from
  the accepted rotation nearest that median. A camera that was really moved would be refused for ever,
  so the poses refused by this check are kept too: when the last :data:`REBASE_FRAMES` of them agree
  with each other within the same limits (and none was accepted in between), the frame passes and the
  history restarts from them (the ``pose_drift`` alarm reports the move against the stored baseline).

:meth:`CameraHistory.judge_pose` checks a pose that has no focal of its own: 2dfm-ransac's Sim3 standing
alone where pnp refused the frame (or its pose was declined). The Sim3 alone is the weaker estimator (its
camera about 1.4 % of the depth off on the `site` profile, docs/registration.md), so it is held against the
camera's recent accepted poses on every mount, as far as the mount fixes the pose: ``fixed`` the centre and
the rotation, ``ptz`` the centre (pan and tilt turn the camera about it), ``crane`` the slewing circle (the
height, and with ``mast_xy`` the radius from the mast axis: a slew moves the camera along the circle only).
Its refused poses join the same rebase as pnp's.

Both checks need :data:`MIN_HISTORY` accepted frames first. The history is in memory, one per camera,
kept by the daemon's frame path (:mod:`edgeagent.daemon.frame_path`); it starts empty at each start.
Frames: site frame (metres, z up), rotations camera -> site (3x3).
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from edgeagent.geometry import pose_deviation, rotation_angle_deg

if TYPE_CHECKING:
    from edgeagent.config import RegistrationConfig
    from edgeagent.records import RegistrationResult

__all__ = ["CameraHistory", "MIN_HISTORY", "REBASE_FRAMES", "focal_of", "mount_jump", "pose_jump"]

#: Accepted frames needed before the focal and pose checks apply.
MIN_HISTORY = 3
#: Consecutive refused poses that agree with each other and so become the new history (the camera moved).
REBASE_FRAMES = 3


@dataclass(frozen=True)
class _Pose:
    focal_px: float | None
    centre: np.ndarray
    rotation: np.ndarray


def focal_of(result: RegistrationResult) -> float | None:
    """The focal length (frame px) a result used: pnp's ``extras["focal_px"]``, or pnp's focal adopted by
    2dfm-ransac (``extras["pose_refine"]["focal_px"]``); None when it has none (a Sim3 alone)."""
    ex = result.extras or {}
    refine = ex.get("pose_refine")
    if isinstance(refine, dict) and refine.get("source") == "pnp" and refine.get("focal_px") is not None:
        return float(refine["focal_px"])
    if result.method == "pnp" and ex.get("focal_px") is not None:
        return float(ex["focal_px"])
    return None


def _medoid(poses: Sequence[_Pose]) -> _Pose:
    # The pose nearest the median centre: a real pose (its rotation too), robust to one odd frame.
    med = np.median(np.stack([p.centre for p in poses]), axis=0)
    return min(poses, key=lambda p: float(np.linalg.norm(p.centre - med)))


def pose_jump(centre: np.ndarray, rotation: np.ndarray, poses: Sequence[_Pose], reg: RegistrationConfig,
              mount: str = "fixed") -> str:
    """Why (centre, rotation) is not the pose of ``poses`` within ``max_pose_jump_m`` / ``_deg``; '' if it is.
    ``mount = "ptz"``: the centre only (pan and tilt turn the camera about it)."""
    ref = _medoid(poses)
    shift = float(np.linalg.norm(np.asarray(centre, np.float64) - ref.centre))
    if shift > reg.max_pose_jump_m:
        return (f"pose jump: camera centre {shift:.2f} m from its recent poses > registration.max_pose_jump_m = "
                f"{reg.max_pose_jump_m} ({mount} mount)")
    if mount == "ptz":
        return ""
    turn = rotation_angle_deg(np.asarray(rotation, np.float64), ref.rotation)
    if turn > reg.max_pose_jump_deg:
        return (f"pose jump: rotation {turn:.2f} deg from its recent poses > registration.max_pose_jump_deg = "
                f"{reg.max_pose_jump_deg} ({mount} mount)")
    return ""


def mount_jump(mount: str, centre: np.ndarray, rotation: np.ndarray, poses: Sequence[_Pose], reg: RegistrationConfig,
               mast_xy: Sequence[float] = ()) -> str:
    """Why (centre, rotation) is not a pose the ``mount`` allows from ``poses`` within ``max_pose_jump_m`` /
    ``_deg``; '' if it is. ``fixed``: :func:`pose_jump`. ``ptz``: the centre only. ``crane``: the distance
    from the slewing circle through ``poses`` (their median height and, with ``mast_xy``, their median
    radius from the mast axis; the height alone without it)."""
    if mount != "crane":
        return pose_jump(centre, rotation, poses, reg, mount)
    c = np.asarray(centre, np.float64)
    height = float(np.median([p.centre[2] for p in poses]))
    if len(mast_xy) == 2:
        radius = float(np.median([np.linalg.norm(p.centre[:2] - np.asarray(mast_xy, np.float64)) for p in poses]))
        # Rotation does not count for a crane (pose_deviation ignores it).
        off = pose_deviation("crane", c, rotation, np.array([0.0, 0.0, height]), rotation, mast_xy, radius)
        shift, what = off.distance_m, (f"{off.distance_m:.2f} m off its slewing circle (radius {off.radial_m:+.2f} m, "
                                       f"height {off.height_m:+.2f} m)")
    else:
        shift = abs(float(c[2]) - height)
        what = f"height {float(c[2]) - height:+.2f} m from its recent poses"
    if shift > reg.max_pose_jump_m:
        return f"pose jump: camera centre {what} > registration.max_pose_jump_m = {reg.max_pose_jump_m} (crane mount)"
    return ""


class CameraHistory:
    """One camera's recent accepted frames (at most ``registration.history_frames``) and refused poses.

    ``mount``: the camera's ``cameras.mount`` (``fixed``, ``ptz``, ``crane``); ``mast_xy``: a crane
    mount's mast axis ``[x, y]`` (site frame, m; ``cameras.mast_xy``), () when not known. Thread-safe.
    """

    def __init__(self, mount: str, size: int, mast_xy: Sequence[float] = ()):
        self.mount = mount
        self.mast_xy = tuple(float(v) for v in mast_xy)
        self._accepted: deque[_Pose] = deque(maxlen=max(int(size), MIN_HISTORY))
        self._refused: deque[_Pose] = deque(maxlen=REBASE_FRAMES)
        self._lock = threading.Lock()

    def __len__(self) -> int:
        with self._lock:
            return len(self._accepted)

    def judge(self, focal_px: float, centre: np.ndarray, rotation: np.ndarray, reg: RegistrationConfig) -> str:
        """The reason this frame's focal (frame px) or pose disagrees with the camera's history; ''."""
        with self._lock:
            accepted = list(self._accepted)
            if len(accepted) < MIN_HISTORY:
                return ""
            if self.mount != "ptz":
                focals = [p.focal_px for p in accepted if p.focal_px is not None]
                if len(focals) >= MIN_HISTORY:
                    ref = float(np.median(focals))
                    change = abs(focal_px - ref) / ref
                    if change > reg.max_focal_change_rel:
                        return (f"focal length {focal_px:.0f} px is {100 * change:.1f} % from the camera's recent "
                                f"{ref:.0f} px > registration.max_focal_change_rel = {reg.max_focal_change_rel}")
            if self.mount != "fixed":
                return ""
            pose = _Pose(float(focal_px), np.asarray(centre, np.float64).copy(), np.asarray(rotation, np.float64).copy())
            return self._judged(pose, accepted, reg)

    def judge_pose(self, centre: np.ndarray, rotation: np.ndarray, reg: RegistrationConfig) -> str:
        """The reason a pose without a focal of its own (the Sim3 alone) is not one the camera's mount allows
        from its recent accepted poses (:func:`mount_jump`); '' when it is, or with fewer than
        :data:`MIN_HISTORY` of them. A refused pose joins the rebase of :meth:`judge`."""
        with self._lock:
            accepted = list(self._accepted)
            if len(accepted) < MIN_HISTORY:
                return ""
            pose = _Pose(None, np.asarray(centre, np.float64).copy(), np.asarray(rotation, np.float64).copy())
            return self._judged(pose, accepted, reg)

    def _judged(self, pose: _Pose, accepted: list[_Pose], reg: RegistrationConfig) -> str:
        """``pose`` against ``accepted`` by the mount (lock held): the reason, or '' (also when the refused poses
        now agree with each other: the camera was moved, the history restarts from them)."""
        reason = mount_jump(self.mount, pose.centre, pose.rotation, accepted, reg, self.mast_xy)
        if not reason:
            return ""
        refused = [*self._refused, pose]
        if len(refused) >= REBASE_FRAMES and all(
            not mount_jump(self.mount, p.centre, p.rotation, refused, reg, self.mast_xy) for p in refused
        ):
            self._accepted.clear()
            self._accepted.extend(refused[:-1])
            self._refused.clear()
            return ""
        self._refused.append(pose)
        return reason

    def accept(self, result: RegistrationResult) -> None:
        """Add an ok result (its pose, and its focal when it has one) as the newest accepted frame."""
        if not result.ok:
            return
        centre, rotation = result.camera_pose()
        if centre is None or rotation is None:
            return
        with self._lock:
            self._accepted.append(_Pose(focal_of(result), centre, rotation))
            self._refused.clear()
