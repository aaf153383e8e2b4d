"""The pointmap-source protocol shared by ONNX models and the simulated model, and the registry that
picks a source by its ``[pointmap] model`` name.

A pointmap source takes a (camera frame, survey image) pair of RGB images and returns, at the network's
resolution, both pointmaps in the *frame camera's* coordinates (x right, y down, z forward; arbitrary
scale), their confidences, and the mapping from network pixels back to each original image.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from collections.abc import Callable

    from edgeagent.config import PointmapConfig

__all__ = ["ImageMapping", "PairPointmaps", "PointmapSource", "SOURCES", "load_pointmap_source"]


@dataclass(frozen=True)
class ImageMapping:
    """Resize-then-crop from an original image to the network input.

    An original pixel centre ``(x, y)`` maps to the network pixel ``(u, v)`` by
    ``u = (x + 0.5) * scale - 0.5 - crop_x`` (same for v with ``crop_y``), i.e. the image is resized by
    ``scale`` (``round(orig_w * scale)`` x ``round(orig_h * scale)``) and then the window
    ``[crop_x, crop_x + net_w) x [crop_y, crop_y + net_h)`` is kept. Pixel coordinates are in pixels with
    (0, 0) at the centre of the top-left pixel.
    """

    orig_w: int
    orig_h: int
    net_w: int
    net_h: int
    scale: float
    crop_x: int = 0
    crop_y: int = 0

    def to_original(self, uv: np.ndarray) -> np.ndarray:
        """Network pixels ``(N, 2)`` -> original-image pixels ``(N, 2)`` (float64)."""
        uv = np.asarray(uv, dtype=np.float64)
        offset = np.array([self.crop_x, self.crop_y], dtype=np.float64)
        return (uv + offset + 0.5) / self.scale - 0.5

    def to_network(self, xy: np.ndarray) -> np.ndarray:
        """Original-image pixels ``(N, 2)`` -> network pixels ``(N, 2)`` (float64)."""
        xy = np.asarray(xy, dtype=np.float64)
        offset = np.array([self.crop_x, self.crop_y], dtype=np.float64)
        return (xy + 0.5) * self.scale - 0.5 - offset


@dataclass(frozen=True)
class PairPointmaps:
    """Output of one pointmap inference on (frame, survey image).

    ``pts_frame`` and ``pts_survey`` are ``(H, W, 3)`` float32 in the frame camera's coordinates (unknown
    global scale); ``conf_*`` are ``(H, W)`` float32 (>= 1 for DUSt3R-style confidence). Optional MASt3R
    descriptors ``(H, W, D)`` and encoder tokens ``(N, C)``. ``frame_net_rgb`` is the frame as the network
    saw it, ``(H, W, 3)`` uint8 (resized and cropped as ``frame_map`` says), when the source kept it: the
    registered cloud takes its colours from it instead of resizing the frame again.
    """

    pts_frame: np.ndarray
    pts_survey: np.ndarray
    conf_frame: np.ndarray
    conf_survey: np.ndarray
    frame_map: ImageMapping
    survey_map: ImageMapping
    #: Where this came from: ``onnx:<file name>``, ``triton:<server URL>`` or ``simulated`` (never presented
    #: as a network).
    source: str
    desc_frame: np.ndarray | None = None
    desc_survey: np.ndarray | None = None
    enc_frame: np.ndarray | None = None
    enc_survey: np.ndarray | None = None
    frame_net_rgb: np.ndarray | None = None

    @property
    def simulated(self) -> bool:
        return self.source == "simulated"

    def finite(self) -> bool:
        """True when every pointmap and confidence value is finite (NaN/inf outputs reject the frame)."""
        return all(
            bool(np.isfinite(a).all()) for a in (self.pts_frame, self.pts_survey, self.conf_frame, self.conf_survey)
        )


@runtime_checkable
class PointmapSource(Protocol):
    """Anything that turns a (frame, survey image) pair into :class:`PairPointmaps`."""

    #: Short name for logs and the database (``onnx:<file>`` or ``simulated``).
    name: str

    def infer(self, frame_rgb: np.ndarray, survey_rgb: np.ndarray, *, survey_name: str | None = None) -> PairPointmaps:
        """Run on an ``(h, w, 3)`` uint8 RGB frame and survey image (original sizes).

        ``survey_name`` is the survey image's name in the reference bundle; ONNX models ignore it, the
        simulated model needs it to know the survey camera's ground truth.
        """
        ...


#: Pointmap sources by name, as ``"module:factory"``; a factory takes the :class:`PointmapConfig` and returns
#: a :class:`PointmapSource`. The module is imported only when its source is picked (a plug-in, not an
#: import), so this stage names the simulator without depending on it. ``[pointmap] model`` is one of
#: these names, ``none`` (or empty: no source), a server URL (``grpc://``, ``http://``: the ``remote`` source) or
#: else the path of an ONNX model (the ``onnx`` source).
SOURCES: dict[str, str] = {
    "onnx": "edgeagent.pointmap.onnx_model:source_from_config",
    "simulated": "edgeagent.sim:simulated_source",
    "remote": "edgeagent.pointmap.remote:source_from_config",
}


def _factory(spec: str) -> Callable[[PointmapConfig], PointmapSource]:
    module, _, attr = spec.partition(":")
    return getattr(importlib.import_module(module), attr)


def load_pointmap_source(cfg: PointmapConfig) -> PointmapSource | None:
    """The pointmap source named by ``[pointmap] model``: None for ``none``, the simulated model for
    ``simulated`` (synthetic site only, from ``sim_dir``), else the ONNX model at that path (validated
    against ``pointmap/1``; :class:`~edgeagent.errors.ModelError` naming the file if it does not fit)."""
    model = cfg.model.strip()
    if model == "none" or not model:
        return None
    if "://" in model:
        return _factory(SOURCES["remote"])(cfg)
    return _factory(SOURCES.get(model, SOURCES["onnx"]))(cfg)
