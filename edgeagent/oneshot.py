"""Register one image file end to end (the library behind ``edgeagent register``).

The one-shot orchestration at the top level beside the daemon: load the reference bundle, open the
pointmap source (the registry in :mod:`edgeagent.pointmap.base`), run the frame through the daemon's own
frame path (:class:`edgeagent.daemon.frame_path.FramePath`: retrieval, registration, densify) and write
the site-frame cloud (:mod:`edgeagent.export`).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from edgeagent.errors import BadInputError
from edgeagent.registration.result import RegistrationResult

if TYPE_CHECKING:
    from edgeagent.config import Config
    from edgeagent.pointmap.base import PointmapSource

__all__ = ["OneShot", "register_image", "result_to_dict", "read_rgb", "ONESHOT_CAMERA"]

#: The camera name ``edgeagent register`` registers its image as (in logs and the densifier's sources).
ONESHOT_CAMERA = "register"


@dataclass(frozen=True)
class OneShot:
    """What ``register_image`` did: the result, the survey images tried and where the cloud went."""

    result: RegistrationResult
    candidates: list[str]
    out: Path | None


def _num(v: Any) -> Any:
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def result_to_dict(res: RegistrationResult) -> dict[str, Any]:
    """A JSON-ready view of a :class:`RegistrationResult` (no cloud arrays; metres, site frame)."""
    return {
        "status": res.status,
        "reason": res.reason,
        "method": res.method,
        "survey_image": res.survey_image,
        "simulated": res.simulated,
        "camera_centre": None if res.camera_centre is None else [float(v) for v in res.camera_centre],
        "camera_rotation": None if res.camera_rotation is None else np.asarray(res.camera_rotation).tolist(),
        "world_from_camera": None if res.world_from_camera is None else np.asarray(res.world_from_camera).tolist(),
        "metrics": {
            "n_matches": res.n_matches,
            "n_pairs": res.n_pairs,
            "n_inliers": res.n_inliers,
            "inlier_ratio": _num(res.inlier_ratio),
            "inlier_rmse_m": _num(res.inlier_rmse_m),
            "scale": _num(res.scale),
            "scale_spread": _num(res.scale_spread),
            "cloud_points": len(res.cloud_xyz),
        },
        "timings_ms": {k: round(float(v), 3) for k, v in res.timings_ms.items()},
        "extras": res.extras,
    }


def read_rgb(path: str | os.PathLike) -> np.ndarray:
    """An image file as (h, w, 3) uint8 RGB; :class:`BadInputError` naming the path if unreadable."""
    import cv2

    p = Path(path)
    if not p.is_file():
        raise BadInputError(f"{p}: image not found")
    bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
    if bgr is None:
        raise BadInputError(f"{p}: not a readable image")
    return np.ascontiguousarray(bgr[:, :, ::-1])


def _source(method: str, model: str | None, sim: str | None, cfg: Config) -> PointmapSource | None:
    from edgeagent.pointmap.base import load_pointmap_source

    if method != "2dfm-ransac" and not cfg.registration.cross_check:
        return None
    if model and sim:
        raise BadInputError("give either --model or --sim, not both")
    if model:
        return load_pointmap_source(replace(cfg.pointmap, model=model))
    if sim:
        return load_pointmap_source(replace(cfg.pointmap, model="simulated", sim_dir=str(sim)))
    if method == "2dfm-ransac":
        raise BadInputError("--method 2dfm-ransac needs a pointmap source: --model M.onnx or --sim DIR")
    return None


def register_image(
    reference: str | os.PathLike,
    image: str | os.PathLike,
    *,
    method: str | None = None,
    model: str | None = None,
    sim: str | None = None,
    survey_image: str | None = None,
    out: str | os.PathLike | None = None,
    config: str | os.PathLike | None = None,
    camera: str | None = None,
) -> OneShot:
    """Register ``image`` against the bundle at ``reference``; write the cloud to ``out`` (PLY) when ok.

    The frame goes the daemon's own way (:class:`~edgeagent.daemon.frame_path.FramePath`: retrieval as a
    camera's first frame, the registration method with pnp's view ranking, densify when the config asks
    for it, the same area-of-interest rule), so what one image gives here is what the daemon would store.
    Without ``survey_image`` the retrieval stage picks the survey images (``[retrieval] top_k``). Settings
    come from ``config`` (a site TOML) or the defaults; ``method`` overrides ``registration.method``.
    ``camera``: register the image as that camera of the site, on its self-calibration as the config's
    database holds it (docs/registration.md "Self-calibration"; read-only); without it the image is a
    camera of its own (a per-frame focal). Raises :class:`BadInputError` for bad arguments or files; a
    frame that cannot be registered is a result with ``status != "ok"``.
    """
    from edgeagent.config import Config, load_config
    from edgeagent.daemon.frame_path import FramePath, make_densifier, stored_calibration, with_site_aoi
    from edgeagent.errors import RetrievalError
    from edgeagent.retrieval.camera_views import CameraViews
    from edgeagent.retrieval.retriever import Retriever
    from edgeagent.survey.bundle import ReferenceBundle

    cfg = load_config(config) if config else Config()
    method = method or cfg.registration.method
    cfg = replace(cfg, registration=replace(cfg.registration, method=method))
    bundle = ReferenceBundle.load(reference)
    cfg = with_site_aoi(cfg, bundle)
    frame = read_rgb(image)
    source = _source(method, model, sim, cfg)
    names: list[str] | None = None
    if survey_image:
        if survey_image not in bundle.image_names:
            raise BadInputError(f"--survey-image {survey_image!r}: not an image of {bundle.root}")
        names = [survey_image]
    r = cfg.retrieval
    try:
        retriever = Retriever(bundle, top_k=r.top_k, rerank=r.rerank)
    except RetrievalError as exc:
        if names is None:
            raise BadInputError(f"{exc} (or name the survey image with --survey-image)") from None
        retriever = None
    views = CameraViews(retriever, reretrieve_below=r.reretrieve_below, view_change_below=r.view_change_below) \
        if retriever is not None else None
    calibration = None
    if camera is not None:
        calibration = stored_calibration(cfg)
        if calibration.intrinsics(camera, frame.shape[1], frame.shape[0]) is None:
            state = calibration.states().get(camera)
            raise BadInputError(f"--camera {camera!r}: no self-calibration for a {frame.shape[1]}x{frame.shape[0]} image "
                                f"in {cfg.database_path} ({state['state'] if state else 'camera not calibrated yet'})")
    path = FramePath(cfg, bundle, views, source, make_densifier(cfg, bundle), calibration)
    outcome = path.register(camera or ONESHOT_CAMERA, frame, time.time(), survey_names=names)
    if outcome.retrieval_error is not None:
        raise BadInputError(f"{outcome.retrieval_error} (or name the survey image with --survey-image)")
    if not outcome.survey_names:
        raise BadInputError(f"{bundle.root}: retrieval found no survey image (name one with --survey-image)")
    res = outcome.result
    written = None
    if out and res.ok:
        from edgeagent.export import SiteOrigin, write_ply

        origin = SiteOrigin(origin=tuple(float(v) for v in bundle.origin), crs=str(bundle.crs))
        write_ply(out, res.cloud_xyz, res.cloud_rgb, origin)
        written = Path(out)
    return OneShot(res, outcome.survey_names, written)
