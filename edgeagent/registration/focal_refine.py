"""2DFM-RANSAC's pose refinement: its pairs as 2D-3D correspondences, pose and focal length by P4Pf.

A pointmap network's implied focal length is off by a few percent (DUSt3R recovers it from its own
pointmap, per pair); a Sim3 of the pointmap cannot absorb that error, because the lateral coordinates
scale against the depth, and the camera centre moves by about the focal error times the scene depth.
But the frame pixel of every 3D-3D pair is exact and its site point ``P`` is the survey's, so the pairs
are also 2D-3D correspondences: the pose *and* the focal length follow from them (pycolmap's P4Pf
LO-RANSAC and refinement, as in :mod:`edgeagent.registration.pnp`), whatever the network's focal and
depth errors. The pointmap then lends only its depth: each pixel's point is its depth along the refined
camera's ray (:func:`ray_pointmap`), at the median ratio of the inliers' depths.

The Sim3 stays the gate: a refined pose that moves the camera by more than ``refine_max_shift_rel`` of
the median range, or turns it by more than ``REFINE_MAX_TURN_DEG``, is declined (a consensus of wrong
matches), and so is one with too few inliers; the Sim3's pose is kept then, with the reason in
``extras``. Pure numpy plus pycolmap; uses nothing but the pairs, the pixel grid and the config.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from edgeagent.geometry import rotation_angle_deg, sim3_parts
from edgeagent.pointmap.base import ImageMapping

if TYPE_CHECKING:
    from edgeagent.config import RegistrationConfig

__all__ = ["FocalPose", "refine_focal_pose", "ray_pointmap", "network_focal", "REFINE_MAX_TURN_DEG", "RMSE_BAND"]

#: A refined pose turned by more than this from the Sim3's is declined (degrees).
REFINE_MAX_TURN_DEG = 5.0
#: The acceptance RMSE is over the pairs within this multiple of the refinement's pixel distance (as for
#: the Sim3: an RMSE of the inliers alone is bounded by the threshold and could never fail).
RMSE_BAND = 3.0


@dataclass(frozen=True)
class FocalPose:
    """A refined frame pose (site frame) with its focal length, and how the pairs agree with it.

    ``world_from_camera`` (4x4) maps :func:`ray_pointmap` coordinates (network units) into the site:
    ``depth_scale`` x rotation, translation = the camera centre. ``focal_px`` is in original frame pixels,
    ``focal_net_px`` and ``principal_net`` in network pixels. ``reproj_rmse_px`` (network pixels) is over
    the pairs within ``RMSE_BAND`` x the refinement distance (``rmse_pairs`` of them); ``rmse_m`` is the
    same residual in object space (pixel error x depth / focal), for the quality alarms.
    """

    world_from_camera: np.ndarray
    focal_px: float
    focal_net_px: float
    principal_net: tuple[float, float]
    inliers: np.ndarray
    depth_scale: float
    depth_spread: float
    reproj_rmse_px: float
    rmse_pairs: int
    rmse_m: float
    network_focal_px: float
    shift_m: float
    turn_deg: float

    def extras(self) -> dict[str, Any]:
        return {
            "focal_px": self.focal_px, "focal_net_px": self.focal_net_px,
            "principal_net": list(self.principal_net), "network_focal_px": self.network_focal_px,
            "focal_ratio": self.network_focal_px / self.focal_px if self.focal_px > 0 else float("nan"),
            "n_inliers": int(self.inliers.sum()), "reproj_rmse_px": self.reproj_rmse_px,
            "rmse_pairs": self.rmse_pairs, "depth_scale": self.depth_scale, "depth_spread": self.depth_spread,
            "shift_m": self.shift_m, "turn_deg": self.turn_deg,
        }


def _principal_original(frame_map: ImageMapping) -> np.ndarray:
    # The image centre in pixel-centre coordinates ((0, 0) = the centre of the top-left pixel).
    return np.array([frame_map.orig_w / 2.0 - 0.5, frame_map.orig_h / 2.0 - 0.5])


def network_focal(uv_net: np.ndarray, q_local: np.ndarray, frame_map: ImageMapping) -> float:
    """The focal length (original frame pixels) that the pointmap implies at its pixels (a robust median).

    For each pixel away from the image centre: its distance from the centre over the tangent of its
    point's angle off the axis. NaN when no pixel qualifies.
    """
    xy = frame_map.to_original(np.asarray(uv_net, np.float64)) - _principal_original(frame_map)
    q = np.asarray(q_local, np.float64)
    ok = q[:, 2] > 0
    r_px = np.linalg.norm(xy, axis=1)
    tan = np.linalg.norm(q[:, :2], axis=1) / np.where(ok, q[:, 2], 1.0)
    ok &= (r_px > 0.1 * max(frame_map.orig_w, frame_map.orig_h)) & (tan > 1e-6)
    if not ok.any():
        return float("nan")
    return float(np.median(r_px[ok] / tan[ok]))


def ray_pointmap(pts: np.ndarray, focal_net_px: float, principal_net: tuple[float, float]) -> np.ndarray:
    """The pointmap's depths along a pinhole camera's rays: (H, W, 3) float32, network units.

    Pixel ``(u, v)`` of depth ``z`` becomes ``z ((u - cx) / f, (v - cy) / f, 1)``: the network's own lateral
    coordinates (and its focal error) are replaced by the refined camera's rays.
    """
    h, w = pts.shape[:2]
    z = pts[..., 2].astype(np.float32)
    u = (np.arange(w, dtype=np.float32) - np.float32(principal_net[0])) / np.float32(focal_net_px)
    v = (np.arange(h, dtype=np.float32) - np.float32(principal_net[1])) / np.float32(focal_net_px)
    out = np.empty((h, w, 3), np.float32)
    np.multiply(z, u[None, :], out=out[..., 0])
    np.multiply(z, v[:, None], out=out[..., 1])
    out[..., 2] = z
    return out


def refine_focal_pose(
    uv_net: np.ndarray,
    q_local: np.ndarray,
    p_site: np.ndarray,
    frame_map: ImageMapping,
    sim3: np.ndarray,
    reg: RegistrationConfig,
) -> FocalPose | str:
    """Refine the Sim3 ``sim3`` of 2DFM-RANSAC from its pairs as 2D-3D correspondences.

    ``uv_net`` (N, 2) are the pairs' frame network pixels, ``q_local`` their pointmap points, ``p_site``
    their tie points. Returns the :class:`FocalPose`, or a string saying why the refinement declined (the
    caller keeps the Sim3 then). Deterministic for ``reg.seed``.
    """
    import pycolmap

    uv_net = np.asarray(uv_net, np.float64).reshape(-1, 2)
    q = np.asarray(q_local, np.float64).reshape(-1, 3)
    p = np.asarray(p_site, np.float64).reshape(-1, 3)
    n = len(uv_net)
    if n < max(6, reg.min_inliers):
        return f"too few pairs for a 2D-3D pose: {n}"
    xy = frame_map.to_original(uv_net)
    w, h = frame_map.orig_w, frame_map.orig_h
    c = _principal_original(frame_map)
    f_net = network_focal(uv_net, q, frame_map)
    f0 = f_net if np.isfinite(f_net) and f_net > 0 else 1.2 * max(w, h)
    thr_px = reg.refine_threshold_px / frame_map.scale  # network pixels -> original pixels
    cam = pycolmap.Camera(model="SIMPLE_PINHOLE", width=w, height=h, params=[f0, c[0] + 0.5, c[1] + 0.5])
    eo = pycolmap.AbsolutePoseEstimationOptions()
    eo.estimate_focal_length = True
    eo.ransac.max_error = float(thr_px)
    eo.ransac.confidence = reg.ransac_confidence
    eo.ransac.max_num_trials = max(1000, reg.ransac_max_iters)
    eo.ransac.random_seed = reg.seed
    ro = pycolmap.AbsolutePoseRefinementOptions()
    ro.refine_focal_length = True
    ro.refine_extra_params = False
    # COLMAP puts (0, 0) at the top-left corner of the image, we at the centre of the top-left pixel.
    out = pycolmap.estimate_and_refine_absolute_pose(xy + 0.5, p, cam, eo, ro)
    if out is None:
        return f"no consistent 2D-3D pose among {n} pairs"
    cfw = np.asarray(out["cam_from_world"].matrix(), np.float64)
    focal = float(cam.params[0])
    inl = np.asarray(out["inlier_mask"], bool).ravel()
    if not np.isfinite(focal) or focal <= 0:
        return f"2D-3D pose gave focal length {focal!r}"
    r_wc = cfw[:3, :3].T
    centre = -r_wc @ cfw[:3, 3]
    xc = p @ cfw[:3, :3].T + cfw[:3, 3]
    z_p = xc[:, 2]
    in_front = z_p > 0
    proj = c + focal * xc[:, :2] / np.where(in_front, z_p, 1.0)[:, None]
    err_px = np.linalg.norm(proj - xy, axis=1)
    err_px[~in_front] = np.inf
    inl &= in_front & (q[:, 2] > 0)
    n_inl = int(inl.sum())
    if n_inl < reg.min_inliers:
        return f"2D-3D pose has {n_inl} inliers < registration.min_inliers = {reg.min_inliers}"
    s_sim, r_sim, t_sim = sim3_parts(sim3)
    rng = float(np.median(np.linalg.norm(p[inl] - centre, axis=1)))
    shift = float(np.linalg.norm(centre - t_sim))
    turn = float(rotation_angle_deg(r_wc, r_sim))
    if shift > reg.refine_max_shift_rel * rng or turn > REFINE_MAX_TURN_DEG:
        return (f"2D-3D pose {shift:.2f} m / {turn:.1f} deg from the Sim3's (limits "
                f"registration.refine_max_shift_rel = {reg.refine_max_shift_rel} x {rng:.1f} m, {REFINE_MAX_TURN_DEG} deg)")
    ratios = z_p[inl] / q[inl, 2]
    s = float(np.median(ratios))
    q25, q75 = np.percentile(ratios, [25, 75])
    spread = float((q75 - q25) / s) if s > 0 else float("inf")
    err_net = err_px * frame_map.scale
    band = err_net <= RMSE_BAND * reg.refine_threshold_px
    reproj = float(np.sqrt(np.mean(err_net[band] ** 2))) if band.any() else float("inf")
    obj = err_px[band] * z_p[band] / focal
    rmse_m = float(np.sqrt(np.mean(obj**2))) if band.any() else float("inf")
    wfc = np.eye(4)
    wfc[:3, :3] = s * r_wc
    wfc[:3, 3] = centre
    pn = frame_map.to_network(c[None])[0]
    return FocalPose(
        world_from_camera=wfc, focal_px=focal, focal_net_px=focal * frame_map.scale,
        principal_net=(float(pn[0]), float(pn[1])), inliers=inl, depth_scale=s, depth_spread=spread,
        reproj_rmse_px=reproj, rmse_pairs=int(band.sum()), rmse_m=rmse_m,
        network_focal_px=float(f_net), shift_m=shift, turn_deg=turn,
    )
