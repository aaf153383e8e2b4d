"""Self-calibration of a camera from its own accepted registrations: focal length and radial distortion.

A camera's intrinsics are not configured: pnp estimates a focal length per frame (P4Pf, principal point at
the image centre, no distortion). That scatters from frame to frame and cannot model a wide-angle lens's
barrel distortion, whose image corners are tens of pixels off a pinhole's. :func:`calibrate` refines, over
the 2D-3D inlier pairs of a camera's first accepted frames, one set of intrinsics shared by all of them
(focal length ``f``, radial ``k1``, ``k2``; the principal point optionally) together with each frame's pose:
a bundle adjustment with the 3D points held fixed (they are the survey's), by SciPy's trust-region
least squares with a Huber loss. :class:`SelfCalibration` is the per-camera state: it collects frames, fits,
hands the fit to pnp from then on (which then registers on the calibrated camera), refits once from
frames registered with the first fit (whose inliers reach the image corners the pinhole fit could not),
and starts over when the image no longer fits (a PTZ zoom: see :meth:`SelfCalibration.observe`).

Model (COLMAP's ``RADIAL``, OpenCV's with ``p1 = p2 = k3 = 0``): a camera point ``(x, y, z)`` -> ``(a, b) =
(x, y) / z``, ``d = 1 + k1 r^2 + k2 r^4`` with ``r^2 = a^2 + b^2``, pixel ``(f a d + cx, f b d + cy)``. Pixels
here have (0, 0) at the centre of the top-left pixel (COLMAP's principal point is ``cx + 0.5``).

Pure: no I/O; the daemon stores :meth:`CameraCalibration.todict` in the database (``calibrations`` table).
Nothing of a simulator's ground truth reaches it: it sees only a camera's registrations.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

__all__ = ["Intrinsics", "Observation", "CameraCalibration", "SelfCalibration", "calibrate", "project",
           "normalise", "CalibrationError", "MISFIT_FACTOR", "MISFIT_FLOOR_PX", "PRIOR_FRAMES", "PROVISIONAL_K1",
           "provisional_reason"]

#: Points used per frame in the fit (an even stride over the inliers): 600 pairs of a frame constrain its
#: six pose parameters many times over, and keep one fit of 8 frames well under a second.
POINTS_PER_FRAME = 600
#: ``principal_point="auto"``: the fit keeps the principal point it estimates only where the frames pin it
#: down (its standard deviation on both axes, from the covariance at the solution, at most PP_MAX_SD_PX)
#: and its offset from the image centre stands out of that by PP_SIGNIFICANCE standard deviations on an
#: axis (a Wald test of the nested models); otherwise the fit is made again at the centre. A camera that
#: sees one view (a fixed or crane camera: its frames differ by a few degrees) cannot tell a principal
#: point offset from a turn of its pose, and a free one drags the focal and the pose along (the tiny
#: site's crane camera: cy 6.2 px off at a standard deviation of 3.7 px, focal -1.2 %, the camera 0.43 m
#: off against 0.03 m at the centre; there the covariance also called cx 0.6 px off at 0.13 px, so the
#: Wald test alone is too trusting). Photos from many viewpoints pin it to under half a pixel (fountain-P11:
#: a standard deviation of 0.4 px, 0.6 px off, the camera 0.023 m off against 0.035 m at the centre). A
#: pixel is as well as SIFT places a keypoint: a principal point known no better is no gain over the centre.
PP_MAX_SD_PX = 1.0
PP_SIGNIFICANCE = 3.0
#: Huber loss scale (px): residuals beyond it count linearly (pnp's inliers reach its 6 px threshold).
HUBER_PX = 1.0
#: The first pass's Huber scale (px): a start tens of pixels off is pulled in before the 1 px pass.
HUBER_START_PX = 20.0
#: After the first fit, pairs further than this from the fitted model are dropped and the fit repeated.
OUTLIER_PX = 3.0
#: A frame registered on the calibrated camera "misfits" when its reprojection RMSE exceeds
#: max(MISFIT_FACTOR x the fit's RMSE, the fit's RMSE + MISFIT_FLOOR_PX): the RMSE of a frame's hundreds of
#: inliers concentrates tightly around the fit's (same lens, same noise), so twice it is not sampling
#: scatter; the floor keeps a very clean fit (0.3 px) from calling 0.7 px a misfit.
MISFIT_FACTOR = 2.0
MISFIT_FLOOR_PX = 0.5
#: A fit must explain at least this fraction of its (remaining) frames' pairs within OUTLIER_PX.
MIN_PAIRS_FIT = 0.5
#: A frame stays in the fit while at least this fraction of its pairs lie within OUTLIER_PX of it.
MIN_FRAME_FIT = 0.5
#: After a fit, this many frames are registered both on it and with a per-frame focal: a fit that explains
#: clearly fewer pairs (inliers) than the per-frame model (below PROBATION_RATIO of its count) is wrong
#: (fitted to frames registered wrong, or extrapolating the lens past the pairs it saw) and is dropped.
PROBATION_FRAMES = 3
PROBATION_RATIO = 0.9
#: Before a camera's first fit, a frame registered with a per-frame focal whose per-frame k1 is beyond
#: this (a wide-angle lens) is provisional, never ok: over a nearly planar site seen obliquely the
#: per-frame focal and k1 trade off against depth (the small site's mast camera, k1 -0.33: 0.8-1.6 m and up
#: to 2.8 deg off before its fit, within 8 cm after). On a pinhole camera the per-frame k1 scatters by
#: about 0.001 (the tiny site's six frames: 0.000002-0.00076), where a per-frame pose is what pnp always
#: gave (centimetres): 0.02 is twenty times that scatter, and the accuracy the issue asks of a fitted k1.
PROVISIONAL_K1 = 0.02
#: Before a camera's first fit, this many collected frames that agree on a pinhole-like lens make a prior
#: (:meth:`SelfCalibration.provisional_intrinsics`): a frame whose own focal and k1 went astray (refused,
#: or a wide-angle k1) is registered again on the median focal and k1 of its camera's frames.
PRIOR_FRAMES = 3
#: Consecutive misfits after which the calibration is dropped and estimated again from new frames.
MISFITS_TO_REFIT = 3
#: The fit is refused when the lens mapping folds (stops growing with the radius) before this multiple of
#: the image's corner radius: such coefficients extrapolate nonsense to the corners.
FOLD_MARGIN = 1.05


class CalibrationError(ValueError):
    """A fit that cannot be trusted (too few frames or points, a folding lens, no convergence)."""


@dataclass(frozen=True)
class Intrinsics:
    """One camera's intrinsics: image size (px), focal ``focal_px``, principal point ``(cx, cy)`` (px, (0, 0)
    = centre of the top-left pixel), radial ``k1``, ``k2``; and what the fit that made them saw: reprojection
    RMSE ``rmse_px`` over ``points`` pairs of ``frames`` frames, the RMSE of the same pairs under the frames'
    registrations' focal lengths without distortion ``pinhole_rmse_px``, frames left out because the fit
    could not explain them ``dropped_frames``, and ``generation`` (1 = the first fit, 2 = the refit)."""

    width: int
    height: int
    focal_px: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    rmse_px: float = math.nan
    pinhole_rmse_px: float = math.nan
    frames: int = 0
    points: int = 0
    generation: int = 1
    dropped_frames: int = 0
    #: ``centre`` (held at the image centre) or ``fitted``; the fit's standard deviation of cx, cy (px) where
    #: the principal point was estimated (``fitted``, or tried and found not to stand out: ``centre``).
    principal_point: str = "centre"
    cx_sd_px: float = math.nan
    cy_sd_px: float = math.nan

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.focal_px, 0.0, self.cx], [0.0, self.focal_px, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist(self) -> np.ndarray:
        """OpenCV order (k1, k2, p1, p2)."""
        return np.array([self.k1, self.k2, 0.0, 0.0])

    def colmap_params(self) -> list[float]:
        """COLMAP ``RADIAL`` params ``[f, cx, cy, k1, k2]`` (COLMAP's pixel origin is the top-left corner)."""
        return [self.focal_px, self.cx + 0.5, self.cy + 0.5, self.k1, self.k2]

    def misfit_px(self) -> float:
        """The reprojection RMSE above which a frame does not fit these intrinsics."""
        rmse = self.rmse_px if math.isfinite(self.rmse_px) else 1.0
        return max(MISFIT_FACTOR * rmse, rmse + MISFIT_FLOOR_PX)

    def todict(self) -> dict[str, Any]:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in self.__dict__.items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Intrinsics:
        names = {f for f in cls.__dataclass_fields__}
        kw = {k: (math.nan if v is None else v) for k, v in d.items() if k in names}
        return cls(**kw)


@dataclass(frozen=True)
class Observation:
    """One accepted frame of a camera: its inlier pixels ``x2`` (N,2), their 3D points ``x3`` (N,3, site
    metres), its ``cam_from_world`` (3,4) and the focal length and k1 its registration used."""

    x2: np.ndarray
    x3: np.ndarray
    cam_from_world: np.ndarray
    focal_px: float
    #: The radial k1 the registration used (pnp refines one per frame), the fit's starting point.
    k1: float = 0.0


def _distort(ab: np.ndarray, k1: float, k2: float) -> np.ndarray:
    r2 = np.einsum("ni,ni->n", ab, ab)
    return ab * (1.0 + k1 * r2 + k2 * r2 * r2)[:, None]


def project(intr: Intrinsics, cam_from_world: np.ndarray, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N,2) of site points ``xyz`` (N,3) seen by a camera with ``intr`` at ``cam_from_world``
    (3,4 or 4,4), and their depths (N,)."""
    xc = np.asarray(xyz, np.float64) @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
    z = xc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        ab = xc[:, :2] / z[:, None]
    return _distort(ab, intr.k1, intr.k2) * intr.focal_px + [intr.cx, intr.cy], z


def normalise(intr: Intrinsics, xy: np.ndarray, iterations: int = 20) -> np.ndarray:
    """Pixels (N,2) -> undistorted normalised coordinates (N,2) (Newton on the radius; exact inverse of
    :func:`project`'s mapping inside its fold, which :func:`calibrate` keeps outside the image)."""
    d = (np.asarray(xy, np.float64) - [intr.cx, intr.cy]) / intr.focal_px
    if intr.k1 == 0.0 and intr.k2 == 0.0:
        return d
    rd = np.linalg.norm(d, axis=1)
    r = rd.copy()
    for _ in range(iterations):
        s = r * r
        g = r * (1.0 + intr.k1 * s + intr.k2 * s * s) - rd
        dg = 1.0 + 3.0 * intr.k1 * s + 5.0 * intr.k2 * s * s
        r = r - g / np.where(np.abs(dg) > 1e-9, dg, 1e-9)
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(rd > 1e-12, r / rd, 1.0)
    return d * f[:, None]


def fold_radius(k1: float, k2: float) -> float:
    """The normalised radius where ``r (1 + k1 r^2 + k2 r^4)`` stops growing (inf: never)."""
    # derivative 1 + 3 k1 s + 5 k2 s^2 (s = r^2): its smallest positive root
    if abs(k2) < 1e-15:
        return math.sqrt(-1.0 / (3.0 * k1)) if k1 < 0 else math.inf
    roots = np.roots([5.0 * k2, 3.0 * k1, 1.0])
    pos = [float(s.real) for s in roots if abs(s.imag) < 1e-12 and s.real > 0]
    return math.sqrt(min(pos)) if pos else math.inf


def _rotvec(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()


def _matrix(rv: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(rv).as_matrix()


def _subsample(n: int, limit: int) -> np.ndarray:
    return np.arange(n) if n <= limit else np.linspace(0, n - 1, limit).round().astype(np.int64)


def calibrate(observations: Sequence[Observation], width: int, height: int, *,
              principal_point: bool | Literal["auto"] = False, generation: int = 1) -> Intrinsics:
    """Shared intrinsics of a camera from its frames' inlier pairs (frames' poses refined with them).

    Starts from the frames' median focal, no distortion and the image centre; refines ``f``, ``k1``, ``k2``
    (and ``cx``, ``cy`` with ``principal_point``) and every frame's pose under a Huber loss; drops pairs
    more than :data:`OUTLIER_PX` off and refits. ``principal_point="auto"`` fits it free, and keeps that
    fit only where the frames pin it down (:data:`PP_MAX_SD_PX`) and its offset from the image centre
    stands out of its standard deviation (:data:`PP_SIGNIFICANCE`), else fits again at the centre. Raises
    :class:`CalibrationError` with the reason when it cannot be trusted.
    """
    if principal_point == "auto":
        try:
            free = _calibrate(observations, width, height, principal_point=True, generation=generation)
        except CalibrationError:  # a free principal point the frames cannot carry: the centre's fit decides
            return _calibrate(observations, width, height, principal_point=False, generation=generation)
        c0 = np.array([(width - 1) / 2.0, (height - 1) / 2.0])
        sd = np.array([free.cx_sd_px, free.cy_sd_px])
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.abs(np.array([free.cx, free.cy]) - c0) / sd
        if np.all(np.isfinite(z)) and sd.max() <= PP_MAX_SD_PX and z.max() > PP_SIGNIFICANCE:
            return free
        fixed = _calibrate(observations, width, height, principal_point=False, generation=generation)
        return replace(fixed, cx_sd_px=free.cx_sd_px, cy_sd_px=free.cy_sd_px)
    return _calibrate(observations, width, height, principal_point=bool(principal_point), generation=generation)


def _calibrate(observations: Sequence[Observation], width: int, height: int, *, principal_point: bool,
               generation: int) -> Intrinsics:
    from scipy.optimize import least_squares

    obs = [o for o in observations if len(o.x2) >= 6]
    if len(obs) < 2:
        raise CalibrationError(f"self-calibration needs at least 2 frames with 6 or more inliers, got {len(obs)}")
    picks = [_subsample(len(o.x2), POINTS_PER_FRAME) for o in obs]
    x2 = [np.asarray(o.x2, np.float64)[p] for o, p in zip(obs, picks, strict=True)]
    x3 = [np.asarray(o.x3, np.float64)[p] for o, p in zip(obs, picks, strict=True)]
    f0 = float(np.median([o.focal_px for o in obs]))
    c0 = np.array([(width - 1) / 2.0, (height - 1) / 2.0])
    pinhole = Intrinsics(width, height, f0, *c0)
    pin_err = np.concatenate([np.linalg.norm(project(replace(pinhole, focal_px=o.focal_px), o.cam_from_world, b)[0] - a, axis=1)
                              for o, a, b in zip(obs, x2, x3, strict=True)])
    n_intr = 5 if principal_point else 3
    poses0 = np.concatenate([np.r_[_rotvec(o.cam_from_world[:3, :3]), o.cam_from_world[:3, 3]] for o in obs])

    def unpack(p: np.ndarray) -> Intrinsics:
        cx, cy = (p[3], p[4]) if principal_point else c0
        return Intrinsics(width, height, float(p[0]), float(cx), float(cy), float(p[1]), float(p[2]))

    def frame_errors(p: np.ndarray, i: int, k: np.ndarray | slice = slice(None)) -> np.ndarray:
        q = p[n_intr + 6 * i: n_intr + 6 * i + 6]
        uv, _ = project(unpack(p), np.hstack([_matrix(q[:3]), q[3:, None]]), x3[i][k])
        return uv - x2[i][k]

    def residuals(p: np.ndarray, keep: list[np.ndarray]) -> np.ndarray:
        return np.concatenate([frame_errors(p, i, k).ravel() for i, k in enumerate(keep)])

    def jacobian(p: np.ndarray, keep: list[np.ndarray]) -> np.ndarray:
        # Forward differences, dense (exact trust-region steps), grouped: a frame's residuals depend on the
        # shared intrinsics and its own pose only, so each pose coordinate is perturbed in every frame at
        # once (n_intr + 6 evaluations per Jacobian instead of n_intr + 6 x frames).
        r0 = residuals(p, keep)
        rows = np.r_[0, np.cumsum([2 * int(k.sum()) for k in keep])]
        jac = np.zeros((len(r0), len(p)))
        for j in range(n_intr + 6):
            q = p.copy()
            cols = [j] if j < n_intr else [n_intr + 6 * i + j - n_intr for i in range(len(keep))]
            h = 1e-6 * np.maximum(1.0, np.abs(q[cols]))
            q[cols] += h
            d = residuals(q, keep) - r0
            if j < n_intr:
                jac[:, j] = d / h[0]
            else:
                for i, c in enumerate(cols):
                    jac[rows[i]: rows[i + 1], c] = d[rows[i]: rows[i + 1]] / h[i]
        return jac

    # From the frames' own focal and k1: from k1 = 0 under a wide lens the pairs start tens of pixels off,
    # where the Huber loss barely pulls, and the first pass's 3 px cut would leave almost none.
    k0 = float(np.median([o.k1 for o in obs]))
    start = np.r_[f0, k0, 0.0, c0 if principal_point else [], poses0]
    keep = [np.ones(len(a), bool) for a in x2]
    p = start
    dropped = 0
    for it in range(3):
        # Graduated: a wide Huber scale first (frames metres off start tens of pixels out), then 1 px.
        for scale in ((HUBER_START_PX, HUBER_PX) if it == 0 else (HUBER_PX,)):
            sol = least_squares(residuals, p, args=(keep,), jac=jacobian, loss="huber", f_scale=scale,
                                method="trf", x_scale="jac", max_nfev=200)
            p = sol.x
        errs = [np.linalg.norm(frame_errors(p, i), axis=1) for i in range(len(x2))]
        keep = [e <= OUTLIER_PX for e in errs]
        # A frame most of whose pairs the shared intrinsics cannot explain was registered wrong (a wrong
        # pose fits its own pairs with its own focal): it leaves the fit, which is made again without it.
        good = [i for i, k in enumerate(keep) if k.mean() >= MIN_FRAME_FIT]
        if it == 2 or len(good) == len(keep) or len(good) < 2:
            break
        dropped += len(keep) - len(good)
        x2, x3, keep = [x2[i] for i in good], [x3[i] for i in good], [keep[i] for i in good]
        p = np.r_[p[:n_intr], np.concatenate([p[n_intr + 6 * i: n_intr + 6 * i + 6] for i in good])]
    intr = unpack(p)
    kept = np.concatenate([e[k] for e, k in zip(errs, keep, strict=True)])
    total = sum(len(e) for e in errs)
    if len(kept) < MIN_PAIRS_FIT * total:
        raise CalibrationError(f"self-calibration explains only {len(kept)} of {total} pairs within {OUTLIER_PX} px "
                               f"(< {MIN_PAIRS_FIT:.0%}): its frames disagree")
    if len(kept) < 20 or sol.status <= 0:
        raise CalibrationError(f"self-calibration did not converge ({sol.message}; {len(kept)} pairs within {OUTLIER_PX} px)")
    if not (np.isfinite(p).all() and intr.focal_px > 0):
        raise CalibrationError("self-calibration gave non-finite intrinsics")
    corner = math.hypot(max(intr.cx, width - 1 - intr.cx), max(intr.cy, height - 1 - intr.cy)) / intr.focal_px
    fold = fold_radius(intr.k1, intr.k2)
    if fold < FOLD_MARGIN * corner:
        raise CalibrationError(f"self-calibration gave a lens that folds inside the image (k1={intr.k1:.4f}, "
                               f"k2={intr.k2:.4f}: fold at r={fold:.3f}, image corner at r={corner:.3f})")
    sd = (math.nan, math.nan)
    if principal_point:  # the covariance of cx, cy at the solution, from the pairs kept
        jac, r = jacobian(p, keep), residuals(p, keep)
        cov = np.linalg.pinv(jac.T @ jac) * float(r @ r) / max(1, len(r) - len(p))
        sd = (float(np.sqrt(max(cov[3, 3], 0.0))), float(np.sqrt(max(cov[4, 4], 0.0))))
    return replace(intr, rmse_px=float(np.sqrt(np.mean(kept**2))), pinhole_rmse_px=float(np.sqrt(np.mean(pin_err**2))),
                   frames=len(x2), points=len(kept), generation=generation, dropped_frames=dropped,
                   principal_point="fitted" if principal_point else "centre", cx_sd_px=sd[0], cy_sd_px=sd[1])


@dataclass
class CameraCalibration:
    """One camera's calibration state (``todict`` is what the database and ``status`` show).

    ``state``: ``collecting`` (no intrinsics yet: pnp estimates a focal per frame, ``collected`` of
    ``needed`` frames gathered), ``calibrated`` (``intrinsics`` in use), ``failed`` (the last fit was
    refused, ``reason`` says why; collecting again). ``recent_rmse_px``: the reprojection RMSE of the last
    frame registered on the calibrated camera; ``misfits``: consecutive frames that did not fit.
    """

    camera: str
    state: str = "collecting"
    intrinsics: Intrinsics | None = None
    needed: int = 0
    collected: int = 0
    recent_rmse_px: float | None = None
    misfits: int = 0
    refits: int = 0
    reason: str | None = None
    updated: float = 0.0
    #: Frames still to be registered both on the fit and with a per-frame focal (PROBATION_FRAMES).
    probation: int = 0
    _frames: list[Observation] = field(default_factory=list, repr=False)

    def todict(self) -> dict[str, Any]:
        return {"camera": self.camera, "state": self.state, "needed": self.needed, "collected": self.collected,
                "recent_rmse_px": self.recent_rmse_px, "misfits": self.misfits, "refits": self.refits,
                "reason": self.reason, "updated": self.updated, "probation": self.probation,
                "intrinsics": None if self.intrinsics is None else self.intrinsics.todict()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CameraCalibration:
        intr = d.get("intrinsics")
        return cls(camera=str(d["camera"]), state=str(d.get("state", "collecting")),
                   intrinsics=Intrinsics.from_dict(intr) if intr else None, needed=int(d.get("needed") or 0),
                   collected=0, recent_rmse_px=d.get("recent_rmse_px"), misfits=int(d.get("misfits") or 0),
                   refits=int(d.get("refits") or 0), reason=d.get("reason"), updated=float(d.get("updated") or 0.0),
                   probation=int(d.get("probation") or 0))


def provisional_reason(result: Any, state: CameraCalibration, prior: Intrinsics | None = None,
                       prior_refusal: str = "") -> str:
    """Why ``result``, registered with a per-frame focal and k1 while its camera had no fit, is only
    provisional: its per-frame ``|k1|`` > :data:`PROVISIONAL_K1`; '' when it is not (a pinhole-like lens, a
    frame not ok or registered on a fit). ``state``: the camera's calibration state, for the message;
    ``prior``: the pinhole-like lens the camera's frames agree on (:meth:`SelfCalibration.provisional_intrinsics`),
    when the frame was tried on it and ``prior_refusal`` says why that failed: then the lens is not wide-angle,
    the frame's own model went astray, and the reason says so."""
    intr = (result.extras or {}).get("intrinsics") or {}
    if not result.ok or intr.get("model") != "per-frame focal":
        return ""
    k1 = float(intr.get("k1") or 0.0)
    if abs(k1) <= PROVISIONAL_K1:
        return ""
    waits = (f"the pose waits for the camera's self-calibration ({state.collected or state.needed} of "
             f"{state.needed} frames collected)")
    if prior is not None:
        return (f"per-frame lens model astray (k1 {k1:.3f}, |k1| > {PROVISIONAL_K1}) where the camera's frames so "
                f"far agree on a pinhole-like lens (focal {prior.focal_px:.0f} px, k1 {prior.k1:.3f}), which "
                f"refused the frame ({prior_refusal or 'no reason given'}): {waits}")
    return f"uncalibrated wide-angle lens (per-frame k1 {k1:.3f}, |k1| > {PROVISIONAL_K1}): {waits}"


class SelfCalibration:
    """Every camera's :class:`CameraCalibration`, shared by the camera threads of one frame path.

    ``frames``: accepted frames per fit (0 = off: pnp keeps its per-frame focal). ``stored``: the states
    loaded from the database (``CameraCalibration.todict`` rows), so a restart keeps each camera's fit.
    ``principal_point``: held at the image centre (False), fitted (True) or fitted where it stands out of
    its uncertainty (``"auto"``, :data:`PP_MAX_SD_PX`, :data:`PP_SIGNIFICANCE`).
    """

    def __init__(self, frames: int, stored: Sequence[dict[str, Any]] = (), *,
                 principal_point: bool | Literal["auto"] = False):
        self.frames = int(frames)
        self.principal_point = principal_point
        self._lock = threading.Lock()
        self._cams: dict[str, CameraCalibration] = {}
        for d in stored:
            c = CameraCalibration.from_dict(d)
            c.needed = self.frames
            self._cams[c.camera] = c

    @classmethod
    def from_config(cls, reg: Any, stored: Sequence[dict[str, Any]] = ()) -> SelfCalibration:
        """From a :class:`~edgeagent.config.RegistrationConfig`: ``self_calibration_frames`` and
        ``self_calibration_principal_point`` (``centre``, ``fit`` or ``auto``)."""
        mode = {"centre": False, "fit": True, "auto": "auto"}[reg.self_calibration_principal_point]
        return cls(reg.self_calibration_frames, stored, principal_point=mode)

    @property
    def enabled(self) -> bool:
        return self.frames > 0

    def state(self, camera: str) -> CameraCalibration:
        with self._lock:
            return self._cams.setdefault(camera, CameraCalibration(camera, needed=self.frames))

    def states(self) -> dict[str, dict[str, Any]]:
        with self._lock:
            return {n: c.todict() for n, c in self._cams.items()}

    def intrinsics(self, camera: str, width: int, height: int) -> Intrinsics | None:
        """The camera's intrinsics for a ``width`` x ``height`` frame, or None (not calibrated, or calibrated
        at another image size: a changed stream resolution is a different image)."""
        if not self.enabled:
            return None
        intr = self.state(camera).intrinsics
        if intr is None or (intr.width, intr.height) != (width, height):
            return None
        return intr

    def lens_k1(self, camera: str) -> float | None:
        """The camera's radial k1 as far as it is known: its fit's, else the median of the per-frame k1 of
        the frames collected for its fit; None when neither."""
        with self._lock:
            c = self._cams.get(camera)
            if c is None:
                return None
            if c.intrinsics is not None:
                return float(c.intrinsics.k1)
            return float(np.median([o.k1 for o in c._frames])) if c._frames else None

    def provisional_intrinsics(self, camera: str, width: int, height: int) -> Intrinsics | None:
        """Before the camera's first fit, the lens its collected frames agree on, when that is a pinhole-like
        one: the median focal and median per-frame k1 of at least :data:`PRIOR_FRAMES` collected frames,
        when that median k1 is within +-:data:`PROVISIONAL_K1` (generation 0); None otherwise (fitted
        already, too few frames, a wide-angle lens: its per-frame models trade focal and k1 against depth,
        their median no better)."""
        with self._lock:
            c = self._cams.get(camera)
            if c is None or c.intrinsics is not None or len(c._frames) < PRIOR_FRAMES:
                return None
            focal = float(np.median([o.focal_px for o in c._frames]))
            k1 = float(np.median([o.k1 for o in c._frames]))
        if not (abs(k1) <= PROVISIONAL_K1 and focal > 0):
            return None
        return Intrinsics(width, height, focal, (width - 1) / 2.0, (height - 1) / 2.0, k1, 0.0, generation=0)

    def lineage(self, camera: str) -> int:
        """How many times the camera's calibration has been dropped (its ``refits``: a zoom, a fit found wrong on
        probation): what was learnt on the camera's fits since the last drop (its keyframes) holds while this
        stays the same, through the planned refit of generation 1 into 2."""
        return int(self.state(camera).refits)

    def on_probation(self, camera: str) -> bool:
        """Whether the camera's fit is new: its next frames are registered both ways (:meth:`judge`)."""
        c = self.state(camera)
        return c.intrinsics is not None and c.probation > 0

    def judge(self, camera: str, calibrated: Any, free: Any, *, now: float | None = None) -> CameraCalibration | None:
        """One probation frame: ``calibrated`` registered on the fit, ``free`` with a per-frame focal. A fit
        that explains fewer than PROBATION_RATIO of the per-frame model's inliers is dropped (state
        ``failed``, collecting again); returns the state when it was dropped, else None."""
        now = time.time() if now is None else now
        with self._lock:
            c = self._cams[camera]
            if c.intrinsics is None or c.probation <= 0 or not free.ok:
                return None
            n_cal = int(calibrated.n_inliers or 0) if calibrated.ok else 0
            n_free = int(free.n_inliers or 0)
            if n_cal >= PROBATION_RATIO * n_free:
                c.probation -= 1
                return None
            c.reason = (f"fit generation {c.intrinsics.generation} dropped: it explained {n_cal} inliers of a frame "
                        f"where a per-frame focal explains {n_free} (below {PROBATION_RATIO:g}x)")
            c.state, c.intrinsics, c.probation, c._frames, c.collected, c.misfits = "failed", None, 0, [], 0, 0
            c.refits += 1
            c.updated = now
            return c

    def misfit(self, camera: str, result: Any) -> bool:
        """Whether ``result`` (registered on the camera's intrinsics) does not fit them."""
        intr = self.state(camera).intrinsics
        if intr is None or not result.ok:
            return intr is not None
        rmse = result.extras.get("reproj_rmse_px")
        return rmse is None or not math.isfinite(rmse) or rmse > intr.misfit_px()

    def observe(self, camera: str, result: Any, width: int, height: int, *, calibrated: bool, misfit: bool = False,
                now: float | None = None) -> CameraCalibration | None:
        """Take one registration of ``camera`` (``calibrated``: it was made on the camera's intrinsics;
        ``misfit``: it did not fit them, see :meth:`misfit`). Returns the camera's state when the frame
        changed it (the caller stores it: a frame collected, a fit made or refused, the recent reprojection
        error, a calibration dropped), else None.

        Frames are collected (ok results with inlier pairs) until a fit: the first from frames registered
        with a per-frame focal, the second (generation 2) from frames registered on the first fit; then
        the fit is kept. :data:`MISFITS_TO_REFIT` consecutive misfits drop it and collecting starts over.
        """
        if not self.enabled:
            return None
        now = time.time() if now is None else now
        with self._lock:
            c = self._cams.setdefault(camera, CameraCalibration(camera, needed=self.frames))
            if c.intrinsics is not None and calibrated:
                if not result.ok and not misfit:
                    return None  # refused on the calibration and with a per-frame focal: says nothing
                rmse = result.extras.get("reproj_rmse_px") if result.ok else None
                c.recent_rmse_px = float(rmse) if rmse is not None else None
                c.misfits = c.misfits + 1 if misfit else 0
                c.updated = now
                if c.misfits >= MISFITS_TO_REFIT:
                    c.reason = (f"{c.misfits} frames in a row did not fit the calibration (reprojection above "
                                f"{c.intrinsics.misfit_px():.2f} px): estimating again")
                    c.state, c.intrinsics, c.misfits, c._frames, c.collected = "collecting", None, 0, [], 0
                    c.refits += 1
                    c.updated = now
                    return c
            elif c.intrinsics is not None and misfit:
                return None
            gen = 0 if c.intrinsics is None else c.intrinsics.generation
            if gen >= 2 or not result.ok or result.pose_pairs is None or (gen == 1 and not calibrated) or misfit:
                return c if calibrated else None
            x2, x3 = (np.asarray(a, np.float64) for a in result.pose_pairs)
            wfc = np.asarray(result.world_from_camera, np.float64)
            cfw = np.hstack([wfc[:3, :3].T, (-wfc[:3, :3].T @ wfc[:3, 3])[:, None]])
            k1 = (result.extras.get("intrinsics") or {}).get("k1") or 0.0
            c._frames.append(Observation(x2, x3, cfw, float(result.extras.get("focal_px") or 0.0), float(k1)))
            c.collected = len(c._frames)
            c.updated = now
            if c.collected < self.frames:
                return c
            frames, c._frames, c.collected = c._frames, [], 0
        try:
            intr = calibrate(frames, width, height, principal_point=self.principal_point, generation=gen + 1)
        except CalibrationError as exc:
            with self._lock:
                c.state, c.reason, c.updated = ("calibrated" if c.intrinsics is not None else "failed"), str(exc), now
            return c
        with self._lock:
            c.state, c.intrinsics, c.reason, c.updated, c.misfits = "calibrated", intr, None, now, 0
            c.probation = PROBATION_FRAMES
        return c
