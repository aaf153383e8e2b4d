"""One path for a frame: retrieval -> registration -> densify, the same for the daemon and ``edgeagent register``.

:class:`FramePath` chains the stages' own entry points for one camera frame:
:meth:`CameraViews.pick <edgeagent.retrieval.camera_views.CameraViews.pick>` (the survey images, cached per
camera while the view holds), :func:`edgeagent.registration.register_frame` (with the frame's SIFT computed
once for pnp, and the retrieved views ranked by pnp's own matches) and, for an ok pnp frame,
:meth:`Densifier.densify <edgeagent.densify.live.Densifier.densify>`. The daemon's camera tick
(:mod:`edgeagent.daemon.camera`) stores and observes what it returns; ``edgeagent register``
(:mod:`edgeagent.oneshot`) writes it to a file. :func:`with_site_aoi` is the one area-of-interest rule and
:func:`make_densifier` the one way a densifier is made from the config.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from edgeagent.errors import PointmapUnavailable, RetrievalError
from edgeagent.redact import redact
from edgeagent.registration.result import RegistrationResult

if TYPE_CHECKING:
    from edgeagent.config import Config
    from edgeagent.densify.live import Densifier
    from edgeagent.pointmap.base import PairPointmaps, PointmapSource
    from edgeagent.registration.camera_history import CameraHistory
    from edgeagent.registration.self_calibration import SelfCalibration
    from edgeagent.retrieval.camera_views import CameraViews
    from edgeagent.survey.bundle import ReferenceBundle

__all__ = ["FramePath", "FrameOutcome", "LockedSource", "make_densifier", "stored_calibration", "with_site_aoi"]

log = logging.getLogger("edgeagent.daemon")

#: Inference wait samples kept.
WAIT_SAMPLES = 2000


def with_site_aoi(cfg: Config, bundle: ReferenceBundle) -> Config:
    """``cfg`` with ``site.aoi`` set to the bundle's area of interest when the config names none (site
    frame, metres, ``[xmin, ymin, xmax, ymax]``): the one AOI rule of the daemon and ``edgeagent register``."""
    if cfg.site.aoi or not getattr(bundle, "aoi", ()):
        return cfg
    return dataclasses.replace(cfg, site=dataclasses.replace(cfg.site, aoi=tuple(float(v) for v in bundle.aoi)))


def make_densifier(cfg: Config, bundle: ReferenceBundle) -> Densifier | None:
    """The multi-view-stereo densifier of pnp's sparse clouds (``registration.densify = "mvs"`` with
    ``method = "pnp"``), else None."""
    reg = cfg.registration
    if reg.densify != "mvs" or reg.method != "pnp":
        return None
    from edgeagent.densify.cloud import DenseParams
    from edgeagent.densify.live import Densifier

    return Densifier(bundle, DenseParams.from_config(reg), keep_per_camera=reg.densify_keep_per_camera,
                     max_age_s=reg.densify_max_age_s, voxel_m=reg.voxel_m, max_points=reg.max_points,
                     aoi=tuple(cfg.site.aoi), sight_max_points=reg.sight_max_points)


def stored_calibration(cfg: Config) -> SelfCalibration:
    """Every camera's self-calibration as the config's database holds it (read-only; the daemon writes it),
    or none yet when there is no database: what ``edgeagent register --camera`` registers on."""
    from edgeagent.registration.self_calibration import SelfCalibration
    from edgeagent.store.reader import StoreReader

    if not cfg.database_path.exists():
        return SelfCalibration.from_config(cfg.registration)
    with StoreReader(cfg.database_path) as reader:
        return SelfCalibration.from_config(cfg.registration, list(reader.calibrations().values()))


class LockedSource:
    """A pointmap source whose ``infer`` runs under one lock: one inference at a time, whichever camera."""

    def __init__(self, source: PointmapSource, lock: threading.Lock | None = None):
        self.source = source
        self.lock = lock or threading.Lock()
        self.name = getattr(source, "name", type(source).__name__)
        self.wait_ms: deque[float] = deque(maxlen=WAIT_SAMPLES)

    def infer(self, frame_rgb: np.ndarray, survey_rgb: np.ndarray, *, survey_name: str | None = None) -> PairPointmaps:
        t0 = time.perf_counter()
        with self.lock:
            self.wait_ms.append(1e3 * (time.perf_counter() - t0))
            return self.source.infer(frame_rgb, survey_rgb, survey_name=survey_name)

    def __getattr__(self, item: str) -> Any:
        return getattr(self.source, item)


@dataclass
class FrameOutcome:
    """What :meth:`FramePath.register` made of one frame: the result (``None`` when ``stop`` was set before
    it was done) and the stage timings in milliseconds (``features``, ``retrieval``, ``registration``,
    ``densify``)."""

    result: RegistrationResult | None
    timings_ms: dict[str, float] = field(default_factory=dict)
    #: The survey images the frame was registered against (best first) and why retrieval failed, if it did.
    survey_names: list[str] = field(default_factory=list)
    retrieval_error: str | None = None
    #: The camera's self-calibration state when this frame changed it (``CameraCalibration.todict``: the
    #: daemon stores it), else None.
    calibration: dict[str, Any] | None = None


class FramePath:
    """The stages one frame goes through, shared by every camera of a daemon (or one ``register`` run).

    ``views``: the per-camera survey-image choice; ``source``: the pointmap source (None for pnp);
    ``densifier``: from :func:`make_densifier` (None: keep pnp's sparse cloud); ``calibration``: every camera's
    self-calibration (default: a fresh one with ``registration.self_calibration_frames``; the daemon passes
    the states its database holds). ``histories``: cameras' :class:`~edgeagent.registration.camera_history.CameraHistory`
    made by the caller (a bench gives its simulated cameras' mounts this way); the others are made from
    ``cfg.cameras`` on first use. ``cfg`` should have passed through :func:`with_site_aoi`.
    """

    def __init__(self, cfg: Config, bundle: ReferenceBundle, views: CameraViews | None, source: PointmapSource | None = None,
                 densifier: Densifier | None = None, calibration: SelfCalibration | None = None,
                 histories: dict[str, CameraHistory] | None = None):
        from edgeagent.registration.self_calibration import SelfCalibration

        self.cfg = cfg
        self.bundle = bundle
        self.views = views
        self.source = source
        self.densifier = densifier
        self.calibration = calibration if calibration is not None else SelfCalibration.from_config(cfg.registration)
        from edgeagent.registration.keyframes import Keyframes

        #: Every camera's keyframes (``registration.keyframes`` lent per frame; off at 0).
        self.keyframes = Keyframes(cfg.registration.keyframes)
        #: Per camera: its recent accepted frames, for pnp's focal and pose checks.
        self._histories: dict[str, CameraHistory] = dict(histories or {})
        self._histories_lock = threading.Lock()

    def history(self, camera: str) -> CameraHistory:
        """``camera``'s :class:`~edgeagent.registration.camera_history.CameraHistory` (made on first use, with
        the camera's ``mount`` and ``mast_xy`` from the config; ``fixed`` for a camera the config does not list)."""
        from edgeagent.registration.camera_history import CameraHistory

        with self._histories_lock:
            hist = self._histories.get(camera)
            if hist is None:
                cam = next((c for c in self.cfg.cameras if c.name == camera), None)
                mount, mast = ("fixed", ()) if cam is None else (cam.mount, cam.mast_xy)
                hist = self._histories[camera] = CameraHistory(mount, self.cfg.registration.history_frames, mast)
            return hist

    def register(self, camera: str, frame_rgb: np.ndarray, captured_at: float, *,
                 survey_names: Sequence[str] | None = None, stop: Callable[[], bool] | None = None,
                 densify: bool = True) -> FrameOutcome:
        """Register ``camera``'s frame (h,w,3 uint8 RGB, taken at UNIX time ``captured_at``).

        ``survey_names``: register against these survey images instead of retrieving (``register
        --survey-image``). ``stop``: checked between stages; when it returns True the frame is dropped
        (``result`` None) and the reason logged. ``densify=False``: leave the densify step to the caller
        (the daemon runs :meth:`densify` later, on its dense queue). A retrieval failure is a ``failed``
        result with the reason.
        """
        from edgeagent.registration import register_camera_frame

        stop = stop or (lambda: False)
        reg = self.cfg.registration
        timings: dict[str, float] = {}
        t_all = time.perf_counter()
        # pnp: the frame's SIFT once, for the pose and for ranking the retrieved views (by pnp's own
        # matches) instead of a second SIFT and matching inside retrieval's re-ranking.
        one_sift = reg.method == "pnp"
        feats = None
        if one_sift:
            from edgeagent.registration.pnp import sift_features

            feats = sift_features(frame_rgb, contrast=reg.contrast)
            timings["features"] = 1e3 * (time.perf_counter() - t_all)
        t0 = time.perf_counter()
        pick = None
        retrieval_error: str | None = None
        if survey_names is not None:
            names = list(survey_names)
        else:
            try:
                pick = self.views.pick(camera, frame_rgb, rerank=not one_sift)
                names = pick.names
            except RetrievalError as exc:
                names, retrieval_error = [], str(exc)
        timings["retrieval"] = 1e3 * (time.perf_counter() - t0)
        if stop():
            log.info("camera %s: frame dropped at stop (after retrieval)", camera)
            return FrameOutcome(None, timings, names, retrieval_error)
        t0 = time.perf_counter()
        calibration = None
        if retrieval_error is not None or not names:
            # Stored like any failed frame, so that the dashboard shows why and registration_failing can rise; a
            # dark or blank frame (nothing for retrieval either) is the frame-quality gate's rejection instead.
            from edgeagent.registration import refused_frame

            result = refused_frame(frame_rgb, self.cfg, f"retrieval failed: {retrieval_error or 'no survey image'}")
        else:
            history = self.history(camera)
            try:
                result, changed = register_camera_frame(camera, frame_rgb, self.bundle, names, self.cfg, self.calibration,
                                                        self.source, features=feats, rank_views=one_sift, now=captured_at,
                                                        history=history, keyframes=self.keyframes)
            except PointmapUnavailable as exc:
                result, changed = self._fallback(camera, frame_rgb, names, captured_at, history, exc)
            if result.method == "2dfm-ransac" and self.source is not None:
                result = dataclasses.replace(result, extras={**result.extras, "pointmap_model": self.source.name})
            history.accept(result)
            calibration = None if changed is None else changed.todict()
            if pick is not None:
                self.views.confirm(camera, pick, result.survey_image)
        timings["registration"] = 1e3 * (time.perf_counter() - t0)
        if densify and self.densifier is not None and result.ok:
            if stop():
                log.info("camera %s: registration %s dropped at stop (before densify)", camera, result.status)
                return FrameOutcome(None, timings, names, calibration=calibration)
            t0 = time.perf_counter()
            result = self.densify(camera, frame_rgb, result, captured_at)
            timings["densify"] = 1e3 * (time.perf_counter() - t0)
        if not result.ok and survey_names is None:
            # A failure with the cached survey image may mean the view moved: choose again next time.
            self.views.forget(camera)
        return FrameOutcome(result, timings, names, retrieval_error, calibration)

    def _fallback(self, camera: str, frame_rgb: np.ndarray, names: list[str], captured_at: float,
                  history: CameraHistory, exc: PointmapUnavailable) -> tuple[RegistrationResult, Any]:
        """The frame when its pointmap server is away: ``registration.fallback = "pnp"`` registers it with pnp
        (stored as pnp; ``extras["fallback"]`` says from what and why), ``"skip"`` stores it failed with the reason."""
        from edgeagent.registration import register_camera_frame

        reg = self.cfg.registration
        why = redact(f"pointmap server away ({exc.kind}): {exc}")
        if reg.fallback == "skip":
            return RegistrationResult(status="failed", method=reg.method, reason=why, survey_image=names[0]), None
        cfg = dataclasses.replace(self.cfg, registration=dataclasses.replace(reg, method="pnp"))
        res, changed = register_camera_frame(camera, frame_rgb, self.bundle, names, cfg, self.calibration, None,
                                             now=captured_at, history=history, keyframes=self.keyframes)
        return dataclasses.replace(res, extras={**res.extras, "fallback": {"from": reg.method, "reason": why}}), changed

    def densify(self, camera: str, frame_rgb: np.ndarray, result: RegistrationResult, captured_at: float) -> RegistrationResult:
        """``result`` (an ok pnp registration of ``camera``'s frame) with the densifier's dense cloud, or with
        its sparse cloud and the reason in ``extras["densify"]`` (a densify failure never costs the
        registration). ``captured_at``: the frame's UNIX time (the densifier's source ages)."""
        from edgeagent.errors import EdgeAgentError

        if self.densifier is None or not result.ok:
            return result

        try:
            return self.densifier.densify(camera, frame_rgb, result, now=captured_at)
        except (EdgeAgentError, ValueError, RuntimeError, MemoryError, OSError) as exc:
            # A densify failure must not cost the registration: keep the sparse cloud, say why.
            log.error("camera %s: densify failed, keeping the sparse cloud: %s", camera, redact(f"{type(exc).__name__}: {exc}"),
                      exc_info=True)
            return dataclasses.replace(result, extras={**result.extras, "densify": {
                "points": 0, "sources": [], "time_s": 0.0, "reason": f"failed: {type(exc).__name__}: {exc}"}})
