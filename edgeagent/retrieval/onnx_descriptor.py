"""ONNX global-descriptor models (e.g. a NetVLAD, EigenPlaces or MegaLoc export the user made).

Contract ``descriptor/1`` (checked when the model is opened, errors name the file):

- one float32 input, NCHW ``[1, 3, H, W]``, RGB channel order;
- if H and W are static the image is resized to exactly W x H (aspect ratio not kept, as most
  place-recognition models were trained); if they are dynamic the long side is resized to
  ``edgeagent.long_side`` (metadata, default 640) and each side rounded down to a multiple of 16;
- pixel normalisation from metadata ``normalization``: ``imagenet`` (default:
  ``(x/255 - mean) / std`` with mean (0.485, 0.456, 0.406), std (0.229, 0.224, 0.225)), ``pm1``
  (``(x/255 - 0.5)/0.5``) or ``unit`` (``x/255``);
- the first output is float32 ``[1, D]`` (or ``[D]``); it is L2-normalised here, NaN is rejected.

Weights are never downloaded: the user points ``[retrieval] method`` at the file.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from edgeagent.errors import ModelError, RetrievalError
from edgeagent.retrieval.base import check_descriptor, check_image

__all__ = ["OnnxDescriptor", "preprocess_for_descriptor", "NORMALIZATIONS"]

_IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
_IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)
NORMALIZATIONS = ("imagenet", "pm1", "unit")


def preprocess_for_descriptor(
    image_rgb: np.ndarray, hw: tuple[int | None, int | None], normalization: str = "imagenet", long_side: int = 640
) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> (1, 3, h, w) float32 tensor per the ``descriptor/1`` contract above."""
    import cv2

    img = check_image(image_rgb, "image")
    h, w = hw
    if not (isinstance(h, int) and isinstance(w, int) and h > 0 and w > 0):
        s = long_side / max(img.shape[:2])
        w = max(16, int(img.shape[1] * s) // 16 * 16)
        h = max(16, int(img.shape[0] * s) // 16 * 16)
    interp = cv2.INTER_AREA if w * h < img.shape[0] * img.shape[1] else cv2.INTER_LINEAR
    x = cv2.resize(img, (w, h), interpolation=interp).astype(np.float32) / np.float32(255.0)
    if normalization == "imagenet":
        x = (x - _IMAGENET_MEAN) / _IMAGENET_STD
    elif normalization == "pm1":
        x = (x - np.float32(0.5)) / np.float32(0.5)
    elif normalization != "unit":
        raise ModelError(f"normalization {normalization!r}: expected one of {', '.join(NORMALIZATIONS)}")
    return np.ascontiguousarray(x.transpose(2, 0, 1)[None], dtype=np.float32)


class OnnxDescriptor:
    """A descriptor computed by an ONNX model file (fixed weights: :meth:`train` does nothing)."""

    def __init__(self, path: Path, providers: Sequence[str] = ("CPUExecutionProvider",), threads: int = 0):
        import onnxruntime as ort

        self.path = Path(path)
        self.method = str(path)
        if not self.path.is_file():
            raise ModelError(f"{self.path}: ONNX descriptor model not found")
        opts = ort.SessionOptions()
        if threads:
            opts.intra_op_num_threads = int(threads)
        avail = set(ort.get_available_providers())
        try:
            self.session = ort.InferenceSession(
                str(self.path), opts, providers=[p for p in providers if p in avail] or ["CPUExecutionProvider"]
            )
        except Exception as e:  # noqa: BLE001 - onnxruntime raises its own untyped errors; re-raised naming the model
            raise ModelError(f"{self.path}: cannot open ONNX model ({e})") from None
        ins = self.session.get_inputs()
        if len(ins) != 1 or len(ins[0].shape) != 4 or ins[0].type != "tensor(float)":
            got = [(i.name, i.type, i.shape) for i in ins]
            raise ModelError(f"{self.path}: descriptor/1 expects one float32 input [1,3,H,W], got {got}")
        shape = ins[0].shape
        if isinstance(shape[1], int) and shape[1] != 3:
            raise ModelError(f"{self.path}: input {ins[0].name} must have 3 channels, got shape {shape}")
        self.input_name = ins[0].name
        self.hw = (shape[2] if isinstance(shape[2], int) else None, shape[3] if isinstance(shape[3], int) else None)
        meta = self.session.get_modelmeta().custom_metadata_map
        self.normalization = meta.get("normalization", "imagenet")
        if self.normalization not in NORMALIZATIONS:
            raise ModelError(
                f"{self.path}: metadata normalization={self.normalization!r}, expected one of {', '.join(NORMALIZATIONS)}"
            )
        try:
            self.long_side = int(meta.get("edgeagent.long_side", 640))
        except ValueError:
            raise ModelError(f"{self.path}: metadata edgeagent.long_side must be an integer") from None
        out = self.session.get_outputs()[0]
        self.output_name = out.name
        d = out.shape[-1] if out.shape else None
        self._dim = d if isinstance(d, int) else None

    @property
    def dim(self) -> int:
        if self._dim is None:
            raise RetrievalError(f"{self.path}: output dimension is dynamic; describe an image first")
        return int(self._dim)

    def train(self, images: Sequence[np.ndarray]) -> None:
        if len(images) == 0:
            raise RetrievalError(f"{self.path}: cannot describe an empty survey (no images)")

    def describe(self, image_rgb: np.ndarray) -> np.ndarray:
        x = preprocess_for_descriptor(image_rgb, self.hw, self.normalization, self.long_side)
        try:
            (y,) = self.session.run([self.output_name], {self.input_name: x})
        except Exception as e:  # noqa: BLE001 - onnxruntime's own error types; re-raised naming the model
            raise RetrievalError(f"{self.path}: inference failed ({e})") from None
        y = np.asarray(y)
        if y.ndim not in (1, 2) or (y.ndim == 2 and y.shape[0] != 1):
            raise ModelError(f"{self.path}: output {self.output_name} must be [1, D], got shape {y.shape}")
        v = check_descriptor(y.reshape(-1), f"{self.path} output")
        self._dim = v.size
        return v

    def save(self, state_dir: Path) -> dict:
        return {"model": str(self.path), "normalization": self.normalization, "input_hw": list(self.hw)}
