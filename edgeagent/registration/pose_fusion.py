"""2DFM-RANSAC's cloud on pnp's pose: the network lends its depth, the survey's features the pose.

What limits 2DFM-RANSAC's camera pose is not the RANSAC but its pairs: a frame pixel is matched to the
survey pixel whose *network* 3D point lies nearest, so every pair carries the survey view's pointmap
error (its relative pose, its implied focal length, its warp) as a systematic offset; on the simulated
``site`` profile the pairs' reprojection errors under the true pose have a median of 3-10 network
pixels, under ``zero-shot`` 15-40 (docs/registration.md). A Sim3 fitted to them, or a P4Pf on them (tried:
worse than the Sim3), inherits that. The weights-free pnp path matches SIFT features of the frame to the
survey images' own keypoints and lands within centimetres. So, with ``registration.pose_refine = "pnp"``,
pnp's pose and focal length are adopted when they agree with the Sim3 (the Sim3 is the gate: two
independent estimators, 3D-3D on the network's geometry and 2D-3D on the images' features), and the
pointmap is placed on that pose: each pixel's point is its network depth along pnp's camera ray
(:func:`ray_pointmap`, which also removes the network's focal error from the cloud), scaled by the median
ratio, over the Sim3's inlier pairs, of the tie point's depth in pnp's camera to the network's depth.

When the Sim3 finds no consensus at all (fewer inliers than ``registration.min_inliers``: on the
``zero-shot`` profile the pairs' systematic offsets leave 15-25 of 100 pairs within the RANSAC distance
on the paper preset), it can neither confirm nor contradict pnp, and the frame used to be lost although
pnp's own acceptance had passed. Then pnp's pose is adopted on pnp's evidence alone (``gate = "pnp"``)
and the depth scale comes from pnp's own inlier pairs instead: the median ratio of each inlier 3D
point's depth in pnp's camera to the network's confident depth at its SIFT keypoint. Those pairs are
exact image features, not the network's matches, so the ratio is what checks the network against the
pose: ``registration.max_scale_spread`` refuses a pointmap whose depths do not follow pnp's geometry. A
Sim3 *with* a consensus that disagrees with pnp still declines pnp's pose.

Pure numpy; uses nothing but the pairs, the two results and the config.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from edgeagent.geometry import rotation_angle_deg, sim3_parts
from edgeagent.pointmap.base import ImageMapping
from edgeagent.registration.self_calibration import Intrinsics, fold_radius, normalise

if TYPE_CHECKING:
    from edgeagent.config import RegistrationConfig
    from edgeagent.registration.result import RegistrationResult

__all__ = ["PlacedPose", "place_on_pose", "place_on_pnp_pairs", "pose_camera", "ray_pointmap", "network_focal", "MAX_TURN_DEG"]

#: pnp's pose is declined when turned by more than this from the Sim3's (degrees).
MAX_TURN_DEG = 5.0


@dataclass(frozen=True)
class PlacedPose:
    """The pointmap placed on an adopted pose.

    ``world_from_camera`` (4x4) maps :func:`ray_pointmap` coordinates (network units) into the site:
    ``depth_scale`` x pnp's rotation, translation = pnp's camera centre. ``focal_px`` is pnp's (original
    frame pixels); ``focal_net_px`` and ``principal_net`` the same camera in network pixels;
    ``network_focal_px`` the focal the pointmap itself implies. ``shift_m`` / ``turn_deg``: pnp's pose
    against the Sim3's. ``depth_spread`` is the IQR / median of the depth ratios over ``depth_pairs``.
    ``gate``: what confirmed pnp's pose, ``"sim3"`` (the Sim3 agreed; depth ratios over its inliers) or
    ``"pnp"`` (the Sim3 had no consensus; depth ratios over pnp's inlier pairs). ``camera``: pnp's
    intrinsics, principal point and radial distortion included (the extras' ``principal_px``, ``k1``, ``k2``).
    """

    world_from_camera: np.ndarray
    focal_px: float
    focal_net_px: float
    principal_net: tuple[float, float]
    network_focal_px: float
    depth_scale: float
    depth_spread: float
    depth_pairs: int
    shift_m: float
    turn_deg: float
    gate: str = "sim3"
    #: pnp's camera (:func:`pose_camera`): the rays the pointmap's depths are placed along.
    camera: Intrinsics | None = None

    def extras(self) -> dict[str, Any]:
        cam = self.camera
        lens = {} if cam is None else {"principal_px": [cam.cx, cam.cy], "k1": cam.k1, "k2": cam.k2}
        return {
            "source": "pnp", "gate": self.gate, "focal_px": self.focal_px, "focal_net_px": self.focal_net_px,
            "principal_net": list(self.principal_net), **lens, "network_focal_px": self.network_focal_px,
            "depth_scale": self.depth_scale, "depth_spread": self.depth_spread, "depth_pairs": self.depth_pairs,
            "shift_m": self.shift_m, "turn_deg": self.turn_deg,
        }


def _principal_original(frame_map: ImageMapping) -> np.ndarray:
    # The image centre in pixel-centre coordinates ((0, 0) = the centre of the top-left pixel), as pnp's.
    return np.array([frame_map.orig_w / 2.0 - 0.5, frame_map.orig_h / 2.0 - 0.5])


def network_focal(uv_net: np.ndarray, q_local: np.ndarray, frame_map: ImageMapping) -> float:
    """The focal length (original frame pixels) that the pointmap implies at its pixels (a robust median).

    For each pixel away from the image centre: its distance from the centre over the tangent of its
    point's angle off the axis. NaN when no pixel qualifies.
    """
    xy = frame_map.to_original(np.asarray(uv_net, np.float64)) - _principal_original(frame_map)
    q = np.asarray(q_local, np.float64).reshape(-1, 3)
    ok = q[:, 2] > 0
    r_px = np.linalg.norm(xy, axis=1)
    tan = np.linalg.norm(q[:, :2], axis=1) / np.where(ok, q[:, 2], 1.0)
    ok &= (r_px > 0.1 * max(frame_map.orig_w, frame_map.orig_h)) & (tan > 1e-6)
    if not ok.any():
        return float("nan")
    return float(np.median(r_px[ok] / tan[ok]))


def pose_camera(pose: RegistrationResult, frame_map: ImageMapping) -> Intrinsics:
    """The camera pnp estimated ``pose`` on (original frame pixels): its focal length, and the principal
    point and radial distortion its ``extras["intrinsics"]`` name (a per-frame fit: the image centre and its
    own k1; a self-calibrated camera: the fit's principal point, k1 and k2)."""
    intr = pose.extras.get("intrinsics") or {}
    centre = _principal_original(frame_map)
    cx, cy = intr.get("cx", centre[0]), intr.get("cy", centre[1])
    return Intrinsics(frame_map.orig_w, frame_map.orig_h, float(pose.extras["focal_px"]), float(cx), float(cy),
                      float(intr.get("k1", 0.0)), float(intr.get("k2", 0.0)))


def ray_pointmap(pts: np.ndarray, camera: Intrinsics, frame_map: ImageMapping) -> np.ndarray:
    """The pointmap's depths along the camera's rays: (H, W, 3) float32, network units.

    Network pixel ``(u, v)`` of depth ``z`` becomes ``z (x, y, 1)``, where ``(x, y)`` is the undistorted
    normalised ray of its original pixel under ``camera`` (focal, principal point, radial k1 / k2): the
    network's own lateral coordinates (and its focal error) are replaced by the camera's rays. Pixels past
    the lens model's fold (where its radius stops growing) are NaN: no ray of that camera reaches them.
    """
    h, w = pts.shape[:2]
    z = pts[..., 2].astype(np.float32)
    out = np.empty((h, w, 3), np.float32)
    if camera.k1 == 0.0 and camera.k2 == 0.0:  # separable: one row and one column of rays
        f = np.float32(camera.focal_px * frame_map.scale)
        pn = frame_map.to_network(np.array([[camera.cx, camera.cy]]))[0]
        u = (np.arange(w, dtype=np.float32) - np.float32(pn[0])) / f
        v = (np.arange(h, dtype=np.float32) - np.float32(pn[1])) / f
        np.multiply(z, u[None, :], out=out[..., 0])
        np.multiply(z, v[:, None], out=out[..., 1])
    else:
        rays = _distorted_rays(frame_map, h, w, camera.focal_px, camera.cx, camera.cy, camera.k1, camera.k2)
        np.multiply(z, rays[..., 0], out=out[..., 0])
        np.multiply(z, rays[..., 1], out=out[..., 1])
    out[..., 2] = z
    return out


@functools.lru_cache(maxsize=32)
def _distorted_rays(frame_map: ImageMapping, h: int, w: int, focal: float, cx: float, cy: float, k1: float,
                    k2: float) -> np.ndarray:
    # Every network pixel's undistorted normalised ray (H, W, 2) float32, NaN past the fold; a camera's
    # rays are the same frame after frame, so they are computed once per (mapping, intrinsics).
    camera = Intrinsics(frame_map.orig_w, frame_map.orig_h, focal, cx, cy, k1, k2)
    vv, uu = np.mgrid[0:h, 0:w]
    xy = frame_map.to_original(np.stack([uu.ravel(), vv.ravel()], 1).astype(np.float64))
    ab = normalise(camera, xy)
    r_fold = fold_radius(k1, k2)
    if np.isfinite(r_fold):
        s = r_fold * r_fold
        rd_fold = r_fold * (1.0 + k1 * s + k2 * s * s)
        rd = np.linalg.norm((xy - [cx, cy]) / focal, axis=1)
        ab[rd >= rd_fold] = np.nan
    rays = ab.reshape(h, w, 2).astype(np.float32)
    rays.setflags(write=False)
    return rays


def place_on_pose(
    uv_net: np.ndarray,
    q_local: np.ndarray,
    p_site: np.ndarray,
    inliers: np.ndarray,
    sim3: np.ndarray,
    pose: RegistrationResult,
    frame_map: ImageMapping,
    reg: RegistrationConfig,
) -> PlacedPose | str:
    """Place the pointmap on ``pose`` (an ok pnp result) if it agrees with 2DFM-RANSAC's ``sim3``.

    ``uv_net`` / ``q_local`` / ``p_site`` are the 3D-3D pairs (frame network pixels, pointmap points, tie
    points), ``inliers`` the Sim3's inlier mask. Returns the :class:`PlacedPose`, or a string saying why the
    pose was declined (the caller keeps the Sim3 then). For a Sim3 without a consensus (fewer than
    ``reg.min_inliers`` inliers) the caller uses :func:`place_on_pnp_pairs` instead.
    """
    problem = _pose_problem(pose)
    if problem:
        return problem
    q = np.asarray(q_local, np.float64).reshape(-1, 3)
    p = np.asarray(p_site, np.float64).reshape(-1, 3)
    inl = np.asarray(inliers, bool).ravel()
    if len(p) != len(q) or len(inl) != len(p):
        raise ValueError(f"place_on_pose: {len(q)} points, {len(p)} tie points, {len(inl)} inlier flags")
    r_wc = np.asarray(pose.camera_rotation, np.float64)
    centre = np.asarray(pose.camera_centre, np.float64)
    xc = (p - centre) @ r_wc  # site -> pnp's camera (rows: R_cw (P - C))
    use = inl & (xc[:, 2] > 0) & (q[:, 2] > 0)
    n_use = int(use.sum())
    if n_use < max(3, reg.min_inliers):
        return f"{n_use} Sim3 inlier pairs in front of pnp's camera < registration.min_inliers = {reg.min_inliers}"
    rng = float(np.median(np.linalg.norm(p[use] - centre, axis=1)))
    shift, turn = _offset(centre, r_wc, sim3)
    if shift > reg.refine_max_shift_rel * rng or turn > MAX_TURN_DEG:
        return (f"pnp's pose is {shift:.2f} m / {turn:.1f} deg from the Sim3's (limits "
                f"registration.refine_max_shift_rel = {reg.refine_max_shift_rel} x {rng:.1f} m, {MAX_TURN_DEG:g} deg)")
    return _placed(xc[use, 2] / q[use, 2], pose, frame_map, network_focal(uv_net, q, frame_map), shift, turn, "sim3")


def place_on_pnp_pairs(
    pts_frame: np.ndarray,
    conf_frame: np.ndarray,
    pose: RegistrationResult,
    frame_map: ImageMapping,
    reg: RegistrationConfig,
    *,
    sim3: np.ndarray | None = None,
) -> PlacedPose | str:
    """Place the pointmap on ``pose`` (an ok pnp result) scaled by pnp's own inlier pairs (``gate = "pnp"``).

    ``pts_frame`` (H, W, 3) / ``conf_frame`` (H, W) are the frame's pointmap and confidence (network
    pixels). Each of pnp's inlier pairs ``pose.pose_pairs`` (SIFT keypoint, 3D point) whose keypoint falls
    on a pixel with confidence above ``reg.conf_threshold`` gives one ratio: the 3D point's depth in pnp's
    camera over the network's depth there; the scale is their median, the spread their IQR / median (the
    caller holds it to ``reg.max_scale_spread``). Declined (a string saying why) when pnp failed, carries no
    pairs, or fewer than ``reg.min_inliers`` of them fall on confident pixels in front of both cameras.
    ``sim3``: the (no-consensus) Sim3, only to record how far pnp's pose is from it.
    """
    problem = _pose_problem(pose)
    if problem:
        return problem
    if pose.pose_pairs is None:
        return "pnp's inlier pairs are not available"
    xy, xyz = (np.asarray(a, np.float64) for a in pose.pose_pairs)
    pts = np.asarray(pts_frame)
    conf = np.asarray(conf_frame)
    h, w = pts.shape[:2]
    if conf.shape != (h, w) or len(xy) != len(xyz):
        raise ValueError(f"place_on_pnp_pairs: pointmap {pts.shape}, confidence {conf.shape}, "
                         f"{len(xy)} pixels for {len(xyz)} points")
    px = np.rint(frame_map.to_network(xy.reshape(-1, 2))).astype(np.int64)
    inside = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
    u, v = np.clip(px[:, 0], 0, w - 1), np.clip(px[:, 1], 0, h - 1)
    q = pts[v, u].astype(np.float64)
    r_wc = np.asarray(pose.camera_rotation, np.float64)
    centre = np.asarray(pose.camera_centre, np.float64)
    xc = (xyz.reshape(-1, 3) - centre) @ r_wc
    with np.errstate(invalid="ignore"):
        use = inside & (conf[v, u] > reg.conf_threshold) & (q[:, 2] > 0) & (xc[:, 2] > 0) & np.isfinite(q).all(1)
    n_use = int(use.sum())
    if n_use < max(3, reg.min_inliers):
        return (f"{n_use} of pnp's {len(xy)} inlier pairs fall on confident pixels in front of the camera "
                f"< registration.min_inliers = {reg.min_inliers} (the Sim3 had no consensus either)")
    shift, turn = _offset(centre, r_wc, sim3) if sim3 is not None else (float("nan"), float("nan"))
    uv_net = np.stack([u[use], v[use]], 1).astype(np.float64)
    return _placed(xc[use, 2] / q[use, 2], pose, frame_map, network_focal(uv_net, q[use], frame_map), shift, turn,
                   "pnp")


def _offset(centre: np.ndarray, r_wc: np.ndarray, sim3: np.ndarray) -> tuple[float, float]:
    # pnp's camera against the Sim3's: centre distance (m) and rotation angle (degrees).
    _, r_sim, t_sim = sim3_parts(sim3)
    return float(np.linalg.norm(centre - t_sim)), float(rotation_angle_deg(r_wc, r_sim))


def _pose_problem(pose: RegistrationResult) -> str:
    if not pose.ok or pose.camera_centre is None or pose.camera_rotation is None:
        return f"pnp {pose.status}: {pose.reason}" if pose.reason else f"pnp {pose.status}"
    focal = float(pose.extras.get("focal_px", float("nan")))
    if not np.isfinite(focal) or focal <= 0:
        return f"pnp gave no usable focal length ({focal!r})"
    return ""


def _placed(ratios: np.ndarray, pose: RegistrationResult, frame_map: ImageMapping, net_focal: float,
            shift: float, turn: float, gate: str) -> PlacedPose:
    s = float(np.median(ratios))
    q25, q75 = np.percentile(ratios, [25, 75])
    spread = float((q75 - q25) / s) if s > 0 else float("inf")
    camera = pose_camera(pose, frame_map)
    wfc = np.eye(4)
    wfc[:3, :3] = s * np.asarray(pose.camera_rotation, np.float64)
    wfc[:3, 3] = np.asarray(pose.camera_centre, np.float64)
    pn = frame_map.to_network(np.array([[camera.cx, camera.cy]]))[0]
    return PlacedPose(
        world_from_camera=wfc, focal_px=camera.focal_px, focal_net_px=camera.focal_px * frame_map.scale,
        principal_net=(float(pn[0]), float(pn[1])), network_focal_px=net_focal,
        depth_scale=s, depth_spread=spread, depth_pairs=len(ratios), shift_m=shift, turn_deg=turn, gate=gate,
        camera=camera,
    )
