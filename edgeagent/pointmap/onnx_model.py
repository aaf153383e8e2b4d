"""ONNX Runtime implementation of the pointmap-source protocol (the ``onnx`` entry of the source registry).

One ``InferenceSession`` per process, opened and validated against ``pointmap/1`` at start-up so that a
model that does not fit fails before any camera is read. External-data models load from beside the
``.onnx`` file (ONNX Runtime resolves the location); fp16 models need nothing special here because their
inputs and heads are float32 by contract.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from edgeagent.errors import ModelError
from edgeagent.geometry import apply_transform, umeyama
from edgeagent.pointmap.base import PairPointmaps
from edgeagent.pointmap.contract import ModelInfo, validate_session, validate_split
from edgeagent.pointmap.preprocess import preprocess_pair_images

if TYPE_CHECKING:
    from edgeagent.config import PointmapConfig

__all__ = [
    "DEFAULT_PROVIDERS",
    "OnnxPointmap",
    "SplitOnnxPointmap",
    "open_session",
    "open_pointmap_model",
    "source_from_config",
]

log = logging.getLogger("edgeagent.pointmap")

DEFAULT_PROVIDERS = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider")


def _provider_options(name: str, model_path: Path) -> dict[str, Any]:
    if name == "TensorrtExecutionProvider":
        # Building a TensorRT engine takes minutes; cache it beside the model for the next start.
        return {
            "trt_engine_cache_enable": True,
            "trt_engine_cache_path": str(model_path.parent / "trt_cache"),
        }
    return {}


def open_session(
    path: str | Path, providers: Sequence[str] = DEFAULT_PROVIDERS, intra_op_threads: int = 0
) -> Any:
    """Open ``path`` in ONNX Runtime with the first available of ``providers`` (in order of preference).

    Raises :class:`ModelError` naming the file when it is missing, unreadable, truncated or not ONNX, or
    when none of the providers is available.
    """
    import onnxruntime as ort

    path = Path(path)
    if not path.is_file():
        raise ModelError(f"{path}: model file not found")
    if path.stat().st_size == 0:
        raise ModelError(f"{path}: model file is empty")
    available = set(ort.get_available_providers())
    chosen = [p for p in providers if p in available]
    if not chosen:
        raise ModelError(
            f"{path}: none of the configured providers {list(providers)} is available "
            f"(this ONNX Runtime has {sorted(available)}); set pointmap.providers"
        )
    opts = ort.SessionOptions()
    # ORT's own warnings (unused initialisers, ...) are noise in journald; errors still surface.
    opts.log_severity_level = 3
    if intra_op_threads > 0:
        opts.intra_op_num_threads = int(intra_op_threads)
    try:
        session = ort.InferenceSession(
            str(path), sess_options=opts, providers=[(p, _provider_options(p, path)) for p in chosen]
        )
    except Exception as exc:  # noqa: BLE001 - ORT raises its own exception types (InvalidProtobuf, Fail, ...); re-raised
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ModelError(
            f"{path}: cannot load as an ONNX model (missing, truncated or not ONNX?): {first}"
        ) from None
    return session



def ort_run(session: Any, outputs: list[str], feeds: dict[str, np.ndarray], name: str) -> list[np.ndarray]:
    """``session.run`` with ONNX Runtime's own exception types (Fail, InvalidArgument, ..., which derive
    from ``Exception`` only) turned into :class:`ModelError` naming the model, so callers can tell a model
    failure from a bug."""
    try:
        return session.run(outputs, feeds)
    except (MemoryError, KeyboardInterrupt):
        raise
    except Exception as exc:  # noqa: BLE001 - ORT's exception classes have no common base of their own
        raise ModelError(f"{name}: inference failed: {type(exc).__name__}: {exc}") from exc

class OnnxPointmap:
    """A ``pointmap/1`` ONNX model behind the :class:`~edgeagent.pointmap.base.PointmapSource` protocol."""

    def __init__(
        self,
        path: str | Path,
        providers: Sequence[str] = DEFAULT_PROVIDERS,
        intra_op_threads: int = 0,
        symmetric: bool = False,
        session: Any = None,
    ):
        self.path = Path(path)
        self.session = (
            session if session is not None else open_session(self.path, providers, intra_op_threads)
        )
        self.info: ModelInfo = validate_session(self.path, self.session)
        self.providers: list[str] = list(self.session.get_providers())
        self.symmetric = bool(symmetric)
        self.name = f"onnx:{self.path.name}"
        self._outputs = list(self.info.outputs)
        log.info(
            "pointmap model %s: %s %dx%d, provider %s, outputs %s",
            self.path.name,
            self.info.family,
            self.info.width,
            self.info.height,
            self.providers[0],
            ",".join(self._outputs),
        )

    @property
    def resize_size(self) -> int:
        """Upstream's size argument: 224 models crop a centre square, the others resize the long side."""
        h, w = self.info.height, self.info.width
        return 224 if h == w == 224 else max(h, w)

    def run_tensors(self, x1: np.ndarray, x2: np.ndarray) -> dict[str, np.ndarray]:
        """One forward pass on two ``(1, 3, H, W)`` float32 tensors in [-1, 1]: output name -> array."""
        values = ort_run(self.session, self._outputs, {"img1": x1, "img2": x2}, self.name)
        return dict(zip(self._outputs, values, strict=True))

    def _forward(self, x1: np.ndarray, x2: np.ndarray, survey_name: str | None) -> dict[str, np.ndarray]:
        out = self.run_tensors(x1, x2)
        if self.symmetric:
            out = _keep_more_confident(out, self.run_tensors(x2, x1))
        return out

    def infer(
        self, frame_rgb: np.ndarray, survey_rgb: np.ndarray, *, survey_name: str | None = None
    ) -> PairPointmaps:
        """Pointmaps of (frame, survey image), both in the frame camera's coordinates (arbitrary scale).

        Images are ``(h, w, 3)`` uint8 RGB at their original sizes; ``survey_name`` is ignored here (the
        split model caches survey encodings under it).
        """
        x1, x2, m1, m2, net1 = preprocess_pair_images(
            frame_rgb, survey_rgb, self.resize_size, net_hw=(self.info.height, self.info.width)
        )
        out = self._forward(x1, x2, survey_name)

        def first(name: str) -> np.ndarray | None:
            return out[name][0] if name in out else None

        return PairPointmaps(
            pts_frame=out["pts3d_1"][0],
            pts_survey=out["pts3d_2"][0],
            conf_frame=out["conf_1"][0],
            conf_survey=out["conf_2"][0],
            frame_map=m1,
            survey_map=m2,
            source=self.name,
            desc_frame=first("desc_1"),
            desc_survey=first("desc_2"),
            enc_frame=first("enc_feat_1"),
            enc_survey=first("enc_feat_2"),
            frame_net_rgb=net1,
        )


class SplitOnnxPointmap(OnnxPointmap):
    """``encoder.onnx`` + ``decoder.onnx`` (``export-dust3r --split``) with survey encodings cached.

    ``path`` is the decoder; its metadata ``edgeagent.encoder`` names the encoder beside it. A survey
    image's encoding is kept under its ``survey_name`` (the last ``cache_size`` names), so a camera that
    stays on one survey image pays one encoder pass per frame instead of two. The symmetric run reuses
    both encodings (only the decoder runs twice).
    """

    def __init__(
        self,
        path: str | Path,
        providers: Sequence[str] = DEFAULT_PROVIDERS,
        intra_op_threads: int = 0,
        symmetric: bool = False,
        session: Any = None,
        cache_size: int = 32,
    ):
        self.path = Path(path)
        self.session = (
            session if session is not None else open_session(self.path, providers, intra_op_threads)
        )
        meta = dict(self.session.get_modelmeta().custom_metadata_map)
        enc_path = self.path.parent / meta.get("edgeagent.encoder", "encoder.onnx")
        self.encoder = open_session(enc_path, providers, intra_op_threads)
        self.info = validate_split(enc_path, self.encoder, self.path, self.session)
        self.providers = list(self.session.get_providers())
        self.symmetric = bool(symmetric)
        self.name = f"onnx:{self.path.parent.name}/{self.path.name}"
        self._outputs = ["pts3d_1", "pts3d_2", "conf_1", "conf_2"]
        self.cache_size = int(cache_size)
        self._cache: dict[str, np.ndarray] = {}
        #: Encoder passes so far (the cache's effect is visible in tests and the bench).
        self.encoder_runs = 0
        log.info(
            "pointmap model %s (split, survey encodings cached): %s %dx%d, provider %s",
            self.name,
            self.info.family,
            self.info.width,
            self.info.height,
            self.providers[0],
        )

    def encode(self, x: np.ndarray) -> np.ndarray:
        """``(1, 3, H, W)`` float32 in [-1, 1] -> encoder tokens ``(1, N, C)`` float32."""
        self.encoder_runs += 1
        return ort_run(self.encoder, ["enc_feat"], {"img": x}, self.name)[0]

    def _survey_encoding(self, x2: np.ndarray, survey_name: str | None) -> np.ndarray:
        if survey_name is None:
            return self.encode(x2)
        hit = self._cache.pop(survey_name, None)
        if hit is None:
            hit = self.encode(x2)
        self._cache[survey_name] = hit  # most recently used last
        while len(self._cache) > self.cache_size:
            self._cache.pop(next(iter(self._cache)))
        return hit

    def decode(self, e1: np.ndarray, e2: np.ndarray) -> dict[str, np.ndarray]:
        """Encoder tokens of the frame and the survey image -> the four ``pointmap/1`` outputs."""
        values = ort_run(self.session, self._outputs, {"enc_feat_1": e1, "enc_feat_2": e2}, self.name)
        return dict(zip(self._outputs, values, strict=True))

    def run_tensors(self, x1: np.ndarray, x2: np.ndarray) -> dict[str, np.ndarray]:
        e1, e2 = self.encode(x1), self.encode(x2)
        return dict(self.decode(e1, e2), enc_feat_1=e1, enc_feat_2=e2)

    def _forward(self, x1: np.ndarray, x2: np.ndarray, survey_name: str | None) -> dict[str, np.ndarray]:
        e1 = self.encode(x1)
        e2 = self._survey_encoding(x2, survey_name)
        out = self.decode(e1, e2)
        if self.symmetric:
            out = _keep_more_confident(out, self.decode(e2, e1))
        return dict(out, enc_feat_1=e1, enc_feat_2=e2)


def open_pointmap_model(
    path: str | Path,
    providers: Sequence[str] = DEFAULT_PROVIDERS,
    intra_op_threads: int = 0,
    symmetric: bool = False,
) -> OnnxPointmap:
    """An :class:`OnnxPointmap`, or a :class:`SplitOnnxPointmap` when ``path`` is a split model's decoder."""
    path = Path(path)
    session = open_session(path, providers, intra_op_threads)
    part = dict(session.get_modelmeta().custom_metadata_map).get("edgeagent.part")
    if part == "decoder":
        return SplitOnnxPointmap(path, providers, intra_op_threads, symmetric, session=session)
    if part == "encoder":
        raise ModelError(f"{path}: this is a split model's encoder; point pointmap.model at its decoder.onnx")
    return OnnxPointmap(path, providers, intra_op_threads, symmetric, session=session)


def _swap(out: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Rename a (survey, frame) run's outputs so that ``_1`` is the frame again."""
    swapped = {}
    for name, value in out.items():
        if name.endswith("_1"):
            swapped[name[:-2] + "_2"] = value
        elif name.endswith("_2"):
            swapped[name[:-2] + "_1"] = value
    return swapped


def _keep_more_confident(
    fwd: dict[str, np.ndarray], bwd: dict[str, np.ndarray], max_points: int = 5000
) -> dict[str, np.ndarray]:
    """Symmetric run: keep the order whose confidences score higher, as upstream's PairViewer does.

    The score is mean(conf view 1) * mean(conf view 2) per order. When the reversed (survey, frame) run
    wins, its pointmaps are in the survey camera's coordinates; they are brought into the frame camera's
    coordinates by the similarity that maps its frame pointmap onto the forward run's (the same pixels,
    confident ones only). Upstream uses PnP for this step; a pixel-aligned Umeyama fit is equivalent for
    our use (registration needs the frame camera's coordinates only up to scale).
    """
    score_f = float(fwd["conf_1"].mean() * fwd["conf_2"].mean())
    score_b = float(bwd["conf_1"].mean() * bwd["conf_2"].mean())
    if not (score_b > score_f):
        return fwd
    b = _swap(bwd)
    src = b["pts3d_1"][0].reshape(-1, 3)
    dst = fwd["pts3d_1"][0].reshape(-1, 3)
    conf = np.minimum(b["conf_1"][0], fwd["conf_1"][0]).reshape(-1)
    ok = np.isfinite(src).all(axis=1) & np.isfinite(dst).all(axis=1) & np.isfinite(conf)
    if not ok.any():
        return fwd
    idx = np.flatnonzero(ok & (conf >= np.median(conf[ok])))
    if idx.size > max_points:
        idx = idx[np.linspace(0, idx.size - 1, max_points).astype(np.int64)]
    try:
        t = umeyama(src[idx], dst[idx], with_scale=True)
    except ValueError:
        return fwd
    merged = dict(b)
    for name in ("pts3d_1", "pts3d_2"):
        pts = b[name][0]
        merged[name] = (
            apply_transform(t, pts.reshape(-1, 3).astype(np.float64))
            .astype(np.float32)
            .reshape(pts.shape)[None]
        )
    return merged


def source_from_config(cfg: PointmapConfig) -> OnnxPointmap:
    """The ``onnx`` entry of :data:`~edgeagent.pointmap.base.SOURCES`: :func:`open_pointmap_model` on the
    path ``[pointmap] model`` (``~`` expanded) with its providers, threads and symmetric setting."""
    return open_pointmap_model(
        Path(cfg.model.strip()).expanduser(),
        providers=tuple(cfg.providers) or DEFAULT_PROVIDERS,
        intra_op_threads=cfg.intra_op_threads,
        symmetric=cfg.symmetric,
    )
