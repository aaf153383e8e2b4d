"""The registration result record (a foundation module): what 2dfm-ransac and pnp return and what the
store, the monitor, the site model and the dashboard read.

It lives below the stages so that ``store``, ``monitor`` and ``sitemodel`` can name the type without
importing ``registration``; ``edgeagent.registration.result`` re-exports it, so
``from edgeagent.registration import RegistrationResult`` keeps working.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from edgeagent.geometry import sim3_parts

__all__ = ["RegistrationResult", "Status"]

Status = Literal["ok", "rejected", "failed"]


@dataclass(frozen=True)
class RegistrationResult:
    """One registered (or rejected) frame.

    Frames: ``world_from_camera`` maps the frame camera's coordinates (for 2dfm-ransac: the pointmap's
    coordinates, including its scale) into the site frame (metres, z up); it is ``None`` unless
    ``status == "ok"`` — there is never a fallback pose. ``cloud_xyz`` is float32 ``(N, 3)`` in the site
    frame, ``cloud_rgb`` uint8 ``(N, 3)``; both empty when not ok.
    """

    status: Status
    method: str
    reason: str = ""
    survey_image: str | None = None
    world_from_camera: np.ndarray | None = None
    n_matches: int = 0
    n_pairs: int = 0
    n_inliers: int = 0
    inlier_ratio: float | None = None
    inlier_rmse_m: float | None = None
    scale: float | None = None
    scale_spread: float | None = None
    #: Camera centre (m) and rotation camera -> site (3x3), site frame.
    camera_centre: np.ndarray | None = None
    camera_rotation: np.ndarray | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)
    cloud_xyz: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    cloud_rgb: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.uint8))
    #: Per-point confidence (N,) float32 in [0, 1], the site model's fusion weight; None: every point 1 (a
    #: dense cloud's edge-band points get less: ``registration.densify_edge_weight``).
    cloud_weight: np.ndarray | None = None
    #: The frame's points beyond ``site.aoi`` (float32 (M,3), site frame m; :func:`edgeagent.cloudops.sight_points`),
    #: depth for the site model's free-space test only, never geometry; None or empty: none kept
    #: (``registration.sight_max_points = 0``, or nothing of the frame lies outside the AOI).
    sight_xyz: np.ndarray | None = None
    #: True when the pointmaps came from the simulated model (benchmarks and demo only).
    simulated: bool = False
    #: Method-specific figures: focal_px, reproj_rmse_px, cross_check {centre_m, angle_deg}, ...
    extras: dict[str, Any] = field(default_factory=dict)
    #: The acceptance that decided ``status``, ``reason`` and ``inlier_rmse_m``: ``"pnp"`` (pnp's checks; also
    #: 2dfm-ransac on pnp's adopted pose) or ``"sim3"`` (2dfm-ransac's own); None when no fit was judged.
    gate: str | None = None
    #: 2dfm-ransac: the Sim3's own verdict, ``"ok"`` or the reason it would reject (stored beside the row's
    #: status even when pnp's pose was adopted); None when no Sim3 was fitted (pnp, or rejected before).
    sim3_verdict: str | None = None
    #: pnp only: its inlier 2D-3D pairs ``(frame px (N, 2) original image, site m (N, 3))``, held in memory
    #: for :mod:`~edgeagent.registration.pose_fusion` and never stored.
    pose_pairs: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False, compare=False)

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def camera_pose(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Camera centre (3,) float64 in metres and rotation camera -> site (3, 3) float64, site frame:
        from ``camera_centre`` / ``camera_rotation``, else from ``world_from_camera``; each None when
        neither holds it. The store and the alarm monitor read the pose through this one function."""
        centre, rotation = self.camera_centre, self.camera_rotation
        m = self.world_from_camera
        if m is not None and (centre is None or rotation is None):
            _, r, t = sim3_parts(np.asarray(m, dtype=np.float64))
            centre = t if centre is None else centre
            rotation = r if rotation is None else rotation
        centre = None if centre is None else np.asarray(centre, dtype=np.float64).reshape(3)
        rotation = None if rotation is None else np.asarray(rotation, dtype=np.float64).reshape(3, 3)
        return centre, rotation
