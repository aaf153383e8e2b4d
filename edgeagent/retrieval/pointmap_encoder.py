"""Global descriptor from a pointmap model's encoder tokens (``enc_feat_1``, docs/pointmap.md "The contract pointmap/1").

A ``pointmap/1`` ONNX model that exposes ``enc_feat_1`` ([1, N, C], N = H/16 * W/16) gives a descriptor
for free when the pair is run anyway; standalone (``pointmap-encoder:MODEL.onnx``) the image is fed as
both views and only ``enc_feat_1`` is fetched. Pooling: mean over tokens, then signed square root and L2
(the mean of ViT tokens is dominated by a few large channels; the power step evens them out).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from edgeagent.errors import ModelError, RetrievalError
from edgeagent.retrieval.base import check_descriptor, check_image

__all__ = ["pool_tokens", "PointmapEncoderDescriptor"]


def pool_tokens(tokens: np.ndarray, what: str = "enc_feat tokens") -> np.ndarray:
    """Encoder tokens [1, N, C] or [N, C] -> (C,) float32 unit descriptor (mean, signed sqrt, L2)."""
    t = np.asarray(tokens, dtype=np.float32)
    if t.ndim == 3 and t.shape[0] == 1:
        t = t[0]
    if t.ndim != 2 or t.shape[0] == 0:
        raise RetrievalError(f"{what}: expected tokens [1, N, C], got shape {np.shape(tokens)}")
    m = t.mean(axis=0)
    return check_descriptor(np.sign(m) * np.sqrt(np.abs(m)), what)


class PointmapEncoderDescriptor:
    """Pooled ``enc_feat_1`` of a ``pointmap/1`` ONNX model (fixed weights; :meth:`train` does nothing)."""

    def __init__(self, path: Path, providers: Sequence[str] = ("CPUExecutionProvider",)):
        import onnxruntime as ort

        self.path = Path(path)
        self.method = f"pointmap-encoder:{self.path}"
        if not self.path.is_file():
            raise ModelError(f"{self.path}: pointmap model not found")
        avail = set(ort.get_available_providers())
        try:
            self.session = ort.InferenceSession(
                str(self.path), providers=[p for p in providers if p in avail] or ["CPUExecutionProvider"]
            )
        except Exception as e:  # noqa: BLE001 - onnxruntime's own error types; re-raised naming the model
            raise ModelError(f"{self.path}: cannot open ONNX model ({e})") from None
        outs = {o.name: o for o in self.session.get_outputs()}
        if "enc_feat_1" not in outs:
            raise ModelError(f"{self.path}: model has no enc_feat_1 output (outputs: {sorted(outs)})")
        ins = {i.name: i for i in self.session.get_inputs()}
        if "img1" not in ins:
            raise ModelError(f"{self.path}: model has no img1 input (inputs: {sorted(ins)})")
        shape = ins["img1"].shape
        if len(shape) != 4 or not all(isinstance(s, int) for s in shape[2:]):
            raise ModelError(f"{self.path}: img1 must be [1,3,H,W] with static H, W, got {shape}")
        self.net_hw = (int(shape[2]), int(shape[3]))
        self.inputs = sorted(ins)
        c = outs["enc_feat_1"].shape[-1]
        self._dim = c if isinstance(c, int) else None

    @property
    def dim(self) -> int:
        if self._dim is None:
            raise RetrievalError(f"{self.path}: enc_feat_1 channel count is dynamic; describe an image first")
        return int(self._dim)

    def train(self, images: Sequence[np.ndarray]) -> None:
        if len(images) == 0:
            raise RetrievalError(f"{self.path}: cannot describe an empty survey (no images)")

    def describe(self, image_rgb: np.ndarray) -> np.ndarray:
        from edgeagent.pointmap.preprocess import preprocess_image

        img = check_image(image_rgb, "image")
        x, _ = preprocess_image(img, max(self.net_hw), self.net_hw)
        feeds = {name: x for name in self.inputs}
        try:
            (tok,) = self.session.run(["enc_feat_1"], feeds)
        except Exception as e:  # noqa: BLE001 - onnxruntime's own error types; re-raised naming the model
            raise RetrievalError(f"{self.path}: inference failed ({e})") from None
        v = pool_tokens(tok, f"{self.path} enc_feat_1")
        self._dim = v.size
        return v

    def save(self, state_dir: Path) -> dict:
        return {"model": str(self.path), "pooling": "mean+sqrt+l2"}
