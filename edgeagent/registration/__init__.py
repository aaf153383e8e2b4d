"""Registration stage (docs/architecture.md, docs/registration.md): a camera frame -> site frame pose,
metrics and cloud.

imports: pointmap, survey (and the foundation); used by: daemon (through its frame path, which
``edgeagent register`` shares), bench.

:func:`register_frame` is the one entry point for the daemon, ``edgeagent register`` and the benches; the method comes
from ``[registration] method``: ``2dfm-ransac`` (the paper's, needs a pointmap source) or ``pnp``
(weights-free). Both return a :class:`RegistrationResult`; bad data gives ``status="rejected"`` with the
reason (never a fallback pose), a failing pointmap source or an unreadable survey image
``status="failed"``. Only the errors a bad input or a failing model raise are turned into such results
(:data:`FRAME_ERRORS`); a programming error propagates, so the daemon logs it with its traceback instead
of recording a rejected frame.
"""

from __future__ import annotations

import dataclasses
import time
import weakref
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from edgeagent.errors import EdgeAgentError, PointmapUnavailable
from edgeagent.registration.result import RegistrationResult, Status

if TYPE_CHECKING:
    from edgeagent.config import Config
    from edgeagent.pointmap.base import PairPointmaps, PointmapSource
    from edgeagent.registration.camera_history import CameraHistory
    from edgeagent.registration.dfm_ransac import TiePointIndex
    from edgeagent.registration.keyframes import Keyframes
    from edgeagent.registration.pnp import Features, SurveyView
    from edgeagent.registration.self_calibration import CameraCalibration, Intrinsics, SelfCalibration
    from edgeagent.survey.bundle import ReferenceBundle

__all__ = ["RegistrationResult", "Status", "register_frame", "register_camera_frame", "register_pair", "refused_frame",
           "survey_view"]

#: Confident points per view that take part in the mutual nearest-neighbour matching. 20 000 (not the
#: matcher's 30 000 default) keeps ~90 % of the 3D-3D pairs on the sim at two thirds of the KD-tree work:
#: only matches that land on a tie point count, and those are limited by the survey's tie points.
MATCH_POINTS = 20_000

#: What a bad survey image, a failing model or degenerate data raise: such a frame is recorded as failed or
#: rejected with the reason. Anything else (TypeError, AttributeError, ...) is a bug and propagates.
FRAME_ERRORS: tuple[type[BaseException], ...] = (EdgeAgentError, OSError, ValueError, KeyError, IndexError,
                                                 RuntimeError, MemoryError)

_VIEW_CACHE: weakref.WeakKeyDictionary[ReferenceBundle, dict[str, SurveyView]] = weakref.WeakKeyDictionary()


def survey_view(bundle: ReferenceBundle, name: str) -> SurveyView:
    """The cached :class:`~edgeagent.registration.pnp.SurveyView` of survey image ``name``."""
    from edgeagent.registration.pnp import SurveyView

    try:
        per = _VIEW_CACHE.setdefault(bundle, {})
    except TypeError:
        per = {}
    if name not in per:
        per[name] = SurveyView.from_bundle(bundle, name)
    return per[name]


def register_frame(
    frame_rgb: np.ndarray,
    bundle: ReferenceBundle,
    survey_name: str | Sequence[str],
    cfg: Config,
    source: PointmapSource | None = None,
    *,
    method: str | None = None,
    features: Features | None = None,
    rank_views: bool = False,
    intrinsics: Intrinsics | None = None,
    history: CameraHistory | None = None,
    pnp_result: RegistrationResult | None = None,
    keyframes: Sequence[SurveyView] = (),
) -> RegistrationResult:
    """Register one frame (h,w,3 uint8 RGB, original size) against survey image(s) of a reference bundle.

    ``survey_name`` is one name or the retrieval's top-k list (best first): ``2dfm-ransac`` uses the first,
    ``pnp`` pools the 2D-3D pairs of all. ``cfg`` is a :class:`~edgeagent.config.Config` (``registration``
    and ``site.aoi`` are read); ``source`` a :class:`~edgeagent.pointmap.base.PointmapSource` (needed by
    ``2dfm-ransac``); ``method`` overrides ``cfg.registration.method``. With
    ``registration.cross_check`` and a 2dfm-ransac run, pnp runs too and ``extras["cross_check"]`` holds
    ``{"centre_m", "angle_deg"}`` between the two poses (or pnp's rejection reason).

    ``features``: the frame's :func:`~edgeagent.registration.pnp.sift_features`, when the caller computed
    them already (the daemon does, once per frame). ``rank_views``: pnp orders the views by its own 2D-3D
    pairs and records the best as ``survey_image`` (the re-ranking retrieval would otherwise do; the
    daemon passes cosine-ranked views). ``intrinsics``: the camera's self-calibration
    (:mod:`edgeagent.registration.self_calibration`), used by pnp (both as the method and as 2dfm-ransac's
    pose refinement); None = pnp estimates the focal length per frame. ``history``: the camera's recent
    accepted frames, for pnp's focal and pose checks (:mod:`edgeagent.registration.camera_history`; the
    daemon's frame path keeps one per camera and adds the frames it accepts). ``pnp_result``: 2dfm-ransac
    only, pnp's result for this frame already made (:func:`register_camera_frame` makes it on the camera's
    calibration); it stands in for the pnp run of the pose refinement and the cross-check, and the
    frame-quality gate it passed is not run again. ``keyframes``: the camera's keyframes
    (:mod:`edgeagent.registration.keyframes`) whose 2D-3D pairs pnp pools with the survey images'.
    """
    names = [survey_name] if isinstance(survey_name, str) else list(survey_name)
    method = method or cfg.registration.method
    from edgeagent.registration.frame_quality import assess  # a dark, blank or fogged-out frame is refused

    quality = (assess(frame_rgb, cfg.registration.min_inliers, cfg.registration.contrast)
               if pnp_result is None else None)
    if quality is not None and quality.reason is not None:
        return RegistrationResult(status="rejected", method=str(method), reason=quality.reason,
                                  survey_image=names[0] if names else None, extras={"frame_quality": quality.todict()})
    if method == "pnp":
        return _run_pnp(frame_rgb, bundle, names, cfg, features=features, rank_views=rank_views, intrinsics=intrinsics,
                        history=history, keyframes=keyframes)
    if method != "2dfm-ransac":
        return RegistrationResult(status="failed", method=str(method), reason=f"unknown registration.method {method!r}")
    reg = cfg.registration
    pnp = pnp_result
    if pnp is None and (reg.pose_refine == "pnp" or reg.cross_check):
        t0 = time.perf_counter()
        pnp = _run_pnp(frame_rgb, bundle, names, cfg, features=features, intrinsics=intrinsics, history=history)
        pnp = dataclasses.replace(pnp, timings_ms={**pnp.timings_ms, "total": 1e3 * (time.perf_counter() - t0)})
    res = _run_dfm(frame_rgb, bundle, names, cfg, source, pose_prior=pnp)
    if res.ok and res.gate != "pnp" and reg.pose_refine == "pnp" and history is not None:
        # pnp's pose was not adopted (pnp refused the frame, or the Sim3 declined it): the Sim3 stands
        # alone, the weaker estimator, so it is held against the camera's recent poses by its mount.
        centre, rotation = res.camera_pose()
        jump = history.judge_pose(centre, rotation, reg) if centre is not None and rotation is not None else ""
        if jump:
            why = (pnp.reason if pnp is not None and not pnp.ok else
                   (res.extras.get("pose_refine") or {}).get("declined", "pnp's pose not adopted"))
            res = refuse_sim3_alone(res, f"Sim3 alone ({why}): {jump}")
    if pnp is not None and "pnp" not in res.timings_ms:
        res = dataclasses.replace(res, timings_ms={**res.timings_ms, "pnp": pnp.timings_ms.get("total", 0.0)})
    if reg.cross_check and pnp is not None:
        res = _cross_check(res, pnp)
    return res


def _withdrawn(res: RegistrationResult, reason: str, extras: dict[str, Any] | None = None) -> RegistrationResult:
    """``res``, ok by its own checks, refused with ``reason``: no pose, no cloud (nor its weights and sight
    points); its figures stay as measured, its ``extras`` replaced by ``extras`` when given."""
    return dataclasses.replace(res, status="rejected", reason=reason, world_from_camera=None, camera_centre=None,
                               camera_rotation=None, cloud_xyz=np.zeros((0, 3), np.float32),
                               cloud_rgb=np.zeros((0, 3), np.uint8), cloud_weight=None, sight_xyz=None,
                               extras=res.extras if extras is None else extras)


def refuse_sim3_alone(res: RegistrationResult, reason: str) -> RegistrationResult:
    """``res`` (2dfm-ransac's Sim3 standing alone, ok by its own checks) refused with ``reason``: no pose, no
    cloud; its figures stay as the Sim3 measured them."""
    return _withdrawn(res, reason)


def refused_frame(frame_rgb: np.ndarray, cfg: Config, failure: str) -> RegistrationResult:
    """The result of a frame no survey image could be chosen for (``failure``: why): the frame-quality gate's
    rejection when the frame is dark, blank or fogged out (its reason says so: the health alarms see "too
    dark", not a retrieval failure), else ``failed`` with ``failure``."""
    from edgeagent.registration.frame_quality import assess

    method = str(cfg.registration.method)
    quality = assess(frame_rgb, cfg.registration.min_inliers, cfg.registration.contrast)
    if quality.reason is not None:
        return RegistrationResult(status="rejected", method=method, reason=quality.reason,
                                  extras={"frame_quality": quality.todict()})
    return RegistrationResult(status="failed", method=method, reason=failure)


def register_camera_frame(
    camera: str,
    frame_rgb: np.ndarray,
    bundle: ReferenceBundle,
    survey_name: str | Sequence[str],
    cfg: Config,
    calibration: SelfCalibration,
    source: PointmapSource | None = None,
    *,
    features: Features | None = None,
    rank_views: bool = False,
    now: float | None = None,
    history: CameraHistory | None = None,
    keyframes: Keyframes | None = None,
) -> tuple[RegistrationResult, CameraCalibration | None]:
    """:func:`register_frame` for a frame of ``camera``, on the camera's self-calibration (docs/registration.md
    "Self-calibration"): the one way the daemon, ``edgeagent register`` and the benches register a camera's
    frames. Returns the result and the camera's calibration state when it changed (a fit made or refused,
    a calibration dropped: the caller stores it), else None.

    Wherever pnp runs (``registration.method = "pnp"``, and 2dfm-ransac's pose refinement
    ``pose_refine = "pnp"`` or its ``cross_check``) and the camera is calibrated, pnp registers on the
    camera's intrinsics; a frame that does not fit them (rejected, or reprojecting worse than the fit
    allows) is registered again with a per-frame focal and that result kept when ok
    (``extras["intrinsics"]["misfit"]``): consecutive misfits (a PTZ zoom) drop the calibration, which is
    then estimated again. Every ok pnp result feeds the calibration (:meth:`SelfCalibration.observe`).
    2dfm-ransac then adopts (or declines) that pnp result as it would its own pnp run; on a wide-angle
    camera (its k1, fitted or per frame, beyond ``PROVISIONAL_K1``) the Sim3 alone is refused.

    Before a camera's first fit, a frame whose per-frame k1 says the lens is wide-angle (``|k1| >``
    :data:`~edgeagent.registration.self_calibration.PROVISIONAL_K1`) is provisional: its pairs go into the
    self-calibration and the result is ``rejected`` ("uncalibrated wide-angle lens ..."), never ok. Such a
    frame, or one the per-frame model refused, on a camera whose collected frames agree on a pinhole-like
    lens (:meth:`~edgeagent.registration.self_calibration.SelfCalibration.provisional_intrinsics`) is
    registered again on that lens (their median focal and k1) and kept when ok
    (``extras["intrinsics"]["model"] = "provisional"``, the per-frame attempt under ``"per_frame"``).

    ``keyframes``: the cameras' keyframes (:mod:`edgeagent.registration.keyframes`): a calibrated camera's
    frame is registered with its keyframes' pairs too, and kept as a keyframe when it passes every check.
    """
    from edgeagent.registration.self_calibration import PROVISIONAL_K1

    reg = cfg.registration
    method = reg.method
    if method == "pnp":
        return _calibrated_pnp(camera, frame_rgb, bundle, survey_name, cfg, calibration, features=features,
                               rank_views=rank_views, now=now, history=history, keyframes=keyframes)
    if method != "2dfm-ransac" or not (reg.pose_refine == "pnp" or reg.cross_check):
        return register_frame(frame_rgb, bundle, survey_name, cfg, source, features=features, rank_views=rank_views,
                              history=history), None
    # 2dfm-ransac's pnp on the camera's calibration, exactly as the pnp method registers (undistorted
    # pairs, calibrated K; the per-frame retry on a misfit; the probation of a new fit), then the Sim3.
    pnp, changed = _calibrated_pnp(camera, frame_rgb, bundle, survey_name, cfg, calibration, features=features,
                                   now=now, history=history, keyframes=keyframes)
    if "frame_quality" in pnp.extras:  # refused before any method: the same refusal, as 2dfm-ransac's
        from edgeagent.registration.dfm_ransac import METHOD

        return dataclasses.replace(pnp, method=METHOD), None
    if pnp.extras.get("provisional") is not None:
        # The camera's lens is not known yet: nothing on it is trusted, the Sim3 alone neither.
        from edgeagent.registration.dfm_ransac import METHOD

        return dataclasses.replace(pnp, method=METHOD), changed
    res = register_frame(frame_rgb, bundle, survey_name, cfg, source, features=features, history=history,
                         pnp_result=pnp)
    k1 = calibration.lens_k1(camera)
    if k1 is None:
        k1 = (pnp.extras.get("intrinsics") or {}).get("k1")
    if res.ok and res.gate != "pnp" and k1 is not None and abs(k1) > PROVISIONAL_K1:
        # The Sim3 alone cannot use the lens model (the pointmap's rays are the network's): on a wide-angle
        # camera it is refused; measured on the small conditions site, its 6 poses were all 0.25-1.7 m off.
        res = refuse_sim3_alone(res, (f"Sim3 alone on a wide-angle lens (k1 {k1:.3f}, |k1| > {PROVISIONAL_K1}): "
                                      f"pnp on the camera's lens model refused the frame ({pnp.reason})"))
    if pnp.extras.get("intrinsics") is not None:
        res = dataclasses.replace(res, extras={**res.extras, "intrinsics": pnp.extras["intrinsics"]})
    return res, changed


def _calibrated_pnp(
    camera: str,
    frame_rgb: np.ndarray,
    bundle: ReferenceBundle,
    survey_name: str | Sequence[str],
    cfg: Config,
    calibration: SelfCalibration,
    *,
    features: Features | None = None,
    rank_views: bool = False,
    now: float | None = None,
    history: CameraHistory | None = None,
    keyframes: Keyframes | None = None,
) -> tuple[RegistrationResult, CameraCalibration | None]:
    """pnp on ``camera``'s self-calibration (see :func:`register_camera_frame`); the result and the changed
    calibration state, or None."""
    from edgeagent.registration.self_calibration import PROVISIONAL_K1, provisional_reason

    h, w = frame_rgb.shape[:2]
    intr = calibration.intrinsics(camera, w, h)
    lend = keyframes is not None and keyframes.enabled and intr is not None
    lineage = calibration.lineage(camera)
    kf_views = keyframes.views(camera, lineage, now) if lend else []
    if lend and features is None:  # a keyframe keeps the frame's SIFT: computed once here
        from edgeagent.registration.pnp import sift_features

        features = sift_features(frame_rgb, contrast=cfg.registration.contrast)
    kw = {"method": "pnp", "features": features, "rank_views": rank_views}
    # ``history`` (pnp's focal and pose checks against the camera's recent frames) judges the frame as the
    # camera is calibrated; the per-frame retry below, which asks whether the lens changed (a zoom), is
    # judged on its own checks.
    res = register_frame(frame_rgb, bundle, survey_name, cfg, intrinsics=intr, history=history, keyframes=kf_views, **kw)
    if not calibration.enabled or "frame_quality" in res.extras:
        return res, None  # a refused frame says nothing about the lens
    prior, prior_refusal = None, ""  # the pinhole-like lens a frame was tried on before the first fit, and why it failed
    if intr is None and (not res.ok or provisional_reason(res, calibration.state(camera))):
        # Before the first fit: a frame whose own focal and k1 went astray (refused, or a wide-angle k1 on a
        # camera whose frames so far agree on a pinhole-like lens) is registered again on that lens.
        prior = calibration.provisional_intrinsics(camera, w, h)
        if prior is not None:
            again = register_frame(frame_rgb, bundle, survey_name, cfg, intrinsics=prior, history=history, **kw)
            prior_refusal = again.reason
            if again.ok:
                own = res.extras.get("intrinsics") or {}
                note = {"model": "provisional", "focal_px": prior.focal_px, "k1": prior.k1,
                        "per_frame": {"status": res.status, "reason": res.reason, "focal_px": res.extras.get("focal_px"),
                                      "k1": own.get("k1")}}
                res = dataclasses.replace(again, extras={**again.extras, "intrinsics": note})
    # A frame that does not fit the calibration is tried with a per-frame focal: when that registers, the
    # image has changed (a zoom); when neither does, the frame says nothing about the lens (fog, a wall).
    # A new fit is on probation: its first frames are registered both ways, and a fit that explains
    # clearly fewer pairs than the per-frame model is dropped there and then.
    free = None
    probation = intr is not None and calibration.on_probation(camera)
    if intr is not None and (probation or calibration.misfit(camera, res)):
        # On probation the fit is judged against the per-frame model on the same pairs: the keyframes' too.
        free = register_frame(frame_rgb, bundle, survey_name, cfg, keyframes=kf_views if probation else (), **kw)
    if probation:
        dropped = calibration.judge(camera, res, free, now=now)
        if dropped is not None:
            note = {**free.extras["intrinsics"], "misfit": dropped.reason}
            return _provisional(dataclasses.replace(free, extras={**free.extras, "intrinsics": note}), calibration,
                                camera), dropped
    misfit = free is not None and calibration.misfit(camera, res) and (res.ok or free.ok)
    changed = calibration.observe(camera, res, w, h, calibrated=intr is not None, misfit=misfit, now=now)
    if misfit and free.ok:
        note = {**free.extras["intrinsics"], "misfit": (f"on the calibration: {res.status}, reprojection "
                                                        f"{res.extras.get('reproj_rmse_px')} px")}
        if abs(intr.k1) > PROVISIONAL_K1:
            # On a wide-angle lens the per-frame focal and k1 trade off against depth (as before the first
            # fit): the misfit counts toward a refit, but its pose is never stored ok; the calibrated attempt
            # stands when it passed its checks.
            if not res.ok:
                res = _misfit_on_wide_lens(free, intr, res, note)
        else:
            res = dataclasses.replace(free, extras={**free.extras, "intrinsics": note})
    if intr is None and provisional_reason(res, calibration.state(camera)):
        return _provisional(res, calibration, camera, prior, prior_refusal), changed
    if lend and res.ok:
        keyframes.seen(camera, res)
        if not probation and not misfit:  # passed every check on the calibrated camera
            names = [survey_name] if isinstance(survey_name, str) else list(survey_name)
            keyframes.offer(camera, res, features, intr, [survey_view(bundle, n) for n in names],
                            cfg.registration.min_inliers, now, lineage=lineage)
    return res, changed


def _misfit_on_wide_lens(free: RegistrationResult, intr: Intrinsics, calibrated: RegistrationResult,
                         note: dict[str, Any]) -> RegistrationResult:
    """``free`` (a per-frame focal and k1, ok) refused: its camera's fitted lens is wide-angle, which such a
    pose cannot model, and the calibrated attempt was refused (``calibrated.reason``)."""
    from edgeagent.registration.self_calibration import PROVISIONAL_K1

    why = (f"frame does not fit the camera's wide-angle calibration (k1 {intr.k1:.3f}, |k1| > {PROVISIONAL_K1}; on "
           f"it: {calibrated.reason}); a per-frame focal and k1 trade off against depth on such a lens, so the "
           f"pose waits for a frame that fits or the camera's refit")
    return _withdrawn(free, why, {**free.extras, "intrinsics": note,
                                  "misfit_pose": {"centre": [float(v) for v in free.camera_centre]}})


def _provisional(res: RegistrationResult, calibration: SelfCalibration, camera: str, prior: Intrinsics | None = None,
                 prior_refusal: str = "") -> RegistrationResult:
    """``res`` (registered with a per-frame focal and k1) refused as provisional when its k1 says the lens is
    wide-angle: a per-frame focal and k1 trade off against depth (measured: metres off on the small site's
    mast camera), so such a pose waits for the camera's fit. Its pairs have gone into the calibration."""
    from edgeagent.registration.self_calibration import provisional_reason

    why = provisional_reason(res, calibration.state(camera), prior, prior_refusal)
    if not why:
        return res
    return _withdrawn(res, why, {**res.extras, "provisional": {"centre": [float(v) for v in res.camera_centre]}})


def _run_pnp(frame_rgb: np.ndarray, bundle: ReferenceBundle, names: list[str], cfg: Config, *,
             features: Features | None = None, rank_views: bool = False,
             intrinsics: Intrinsics | None = None, history: CameraHistory | None = None,
             keyframes: Sequence[SurveyView] = ()) -> RegistrationResult:
    from edgeagent.registration.pnp import METHOD, register_pnp

    try:
        views = [survey_view(bundle, n) for n in names]
    except FRAME_ERRORS as exc:  # a bundle problem is this frame's failure, not the daemon's
        return RegistrationResult(status="failed", method=METHOD, reason=f"survey image unusable: {exc}",
                                  survey_image=names[0] if names else None)
    return register_pnp(frame_rgb, views, cfg.registration, aoi=cfg.site.aoi, frame_features=features,
                        rank_views=rank_views, intrinsics=intrinsics, history=history, extra_views=keyframes)


def _run_dfm(
    frame_rgb: np.ndarray, bundle: ReferenceBundle, names: list[str], cfg: Config, source: PointmapSource | None,
    *, pose_prior: RegistrationResult | None = None,
) -> RegistrationResult:
    from edgeagent.registration.dfm_ransac import METHOD, tie_point_index

    name = names[0] if names else None
    if source is None:
        return RegistrationResult(status="failed", method=METHOD, survey_image=name,
                                  reason="2dfm-ransac needs a pointmap source (pointmap.model is 'none')")
    if name is None:
        return RegistrationResult(status="rejected", method=METHOD, reason="no survey image to match against")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    try:
        index = tie_point_index(bundle, name)
        survey_rgb = bundle.network_image(name)
    except FRAME_ERRORS as exc:
        return RegistrationResult(status="failed", method=METHOD, survey_image=name, reason=f"survey image unusable: {exc}")
    timings["survey_load"] = 1e3 * (time.perf_counter() - t0)
    t0 = time.perf_counter()
    try:
        pair = source.infer(frame_rgb, survey_rgb, survey_name=name)
    except PointmapUnavailable:
        raise  # a server that is away is not this frame's model failure: the frame path falls back
    except FRAME_ERRORS as exc:  # a model failure is recorded as this frame's failure
        return RegistrationResult(status="failed", method=METHOD, survey_image=name,
                                  reason=f"pointmap source {getattr(source, 'name', '?')} failed: {exc}")
    timings["inference"] = 1e3 * (time.perf_counter() - t0)
    return register_pair(pair, frame_rgb, bundle, name, cfg, timings_ms=timings, index=index, pose_prior=pose_prior)


def register_pair(
    pair: PairPointmaps,
    frame_rgb: np.ndarray | None,
    bundle: ReferenceBundle,
    survey_name: str,
    cfg: Config,
    *,
    timings_ms: dict[str, float] | None = None,
    index: TiePointIndex | None = None,
    pose_prior: RegistrationResult | None = None,
) -> RegistrationResult:
    """2DFM-RANSAC from an already inferred pointmap pair: mutual-NN matching, tie points, Sim3, cloud.

    ``pair`` is the :class:`~edgeagent.pointmap.base.PairPointmaps` of (frame, the bundle's network image
    of ``survey_name``); ``frame_rgb`` the original frame (for colours; None = grey). This is the part the
    0.10 s target covers (matching + registration + cloud transform). ``pose_prior``: pnp's result for
    the frame, adopted under ``registration.pose_refine = "pnp"`` when it agrees with the Sim3.
    """
    from edgeagent.pointmap.matching import mutual_nn_matches
    from edgeagent.registration.dfm_ransac import METHOD, register_matches, tie_point_index

    reg = cfg.registration
    timings = dict(timings_ms or {})
    if not pair.finite():
        return RegistrationResult(status="rejected", method=METHOD, survey_image=survey_name, simulated=pair.simulated,
                                  reason="pointmap holds NaN/inf values", timings_ms=timings)
    t0 = time.perf_counter()
    try:
        index = index if index is not None else tie_point_index(bundle, survey_name)
        net_map = bundle.network_mapping(survey_name)
    except FRAME_ERRORS as exc:
        return RegistrationResult(status="failed", method=METHOD, survey_image=survey_name,
                                  reason=f"survey image unusable: {exc}", timings_ms=timings)
    try:
        uv_f, uv_s = mutual_nn_matches(pair, reg.conf_threshold, max_points=MATCH_POINTS, seed=reg.seed)
    except FRAME_ERRORS as exc:
        return RegistrationResult(status="rejected", method=METHOD, survey_image=survey_name, simulated=pair.simulated,
                                  reason=f"matching failed: {exc}", timings_ms=timings)
    timings["matching"] = 1e3 * (time.perf_counter() - t0)
    return register_matches(
        pair, uv_f, uv_s, index, reg,
        survey_mappings=(pair.survey_map, net_map),
        frame_rgb=frame_rgb, aoi=cfg.site.aoi, survey_name=survey_name, timings_ms=timings, pose_prior=pose_prior,
    )


def _cross_check(res: RegistrationResult, pnp: RegistrationResult) -> RegistrationResult:
    from edgeagent.registration.pnp import pose_disagreement

    extras = dict(res.extras)
    if res.ok and pnp.ok:
        extras["cross_check"] = pose_disagreement(res.world_from_camera, pnp.world_from_camera)
        extras["cross_check"]["pnp_focal_px"] = pnp.extras.get("focal_px")
    else:
        extras["cross_check"] = {"pnp_status": pnp.status, "pnp_reason": pnp.reason}
    return dataclasses.replace(res, extras=extras)
