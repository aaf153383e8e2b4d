"""Descriptor methods by name (config ``[retrieval] method`` and ``survey describe --method``).

- ``vlad``: VLAD over RootSIFT, trained on the survey (weights-free default).
- a path ending in ``.onnx``: an ONNX descriptor model, image -> [1, D] (see :mod:`.onnx_descriptor`).
- ``pointmap-encoder:PATH``: mean-pooled ``enc_feat_1`` tokens of a ``pointmap/1`` ONNX model that
  exposes them (see :mod:`.pointmap_encoder`).
"""

from __future__ import annotations

import json
from pathlib import Path

from edgeagent.errors import RetrievalError
from edgeagent.retrieval.base import GlobalDescriptor

__all__ = ["make_descriptor", "load_descriptor", "STATE_DIR", "POINTMAP_ENCODER"]

#: Folder under REF/ holding descriptor state.
STATE_DIR = "retrieval"
POINTMAP_ENCODER = "pointmap-encoder"


def make_descriptor(method: str) -> GlobalDescriptor:
    """A fresh (untrained) descriptor for ``method``; RetrievalError naming the method if unknown."""
    m = (method or "").strip()
    if m == "vlad":
        from edgeagent.retrieval.vlad import VladDescriptor

        return VladDescriptor()
    if m.startswith(POINTMAP_ENCODER):
        from edgeagent.retrieval.pointmap_encoder import PointmapEncoderDescriptor

        path = m[len(POINTMAP_ENCODER) :].lstrip(":")
        if not path:
            raise RetrievalError(
                f"retrieval method {m!r}: name the pointmap model, e.g. 'pointmap-encoder:models/dust3r_512.onnx'"
            )
        return PointmapEncoderDescriptor(Path(path))
    if m.endswith(".onnx"):
        from edgeagent.retrieval.onnx_descriptor import OnnxDescriptor

        return OnnxDescriptor(Path(m))
    raise RetrievalError(
        f"retrieval method {m!r}: unknown (expected 'vlad', an ONNX descriptor path ending in .onnx, "
        "or 'pointmap-encoder:MODEL.onnx')"
    )


def load_descriptor(ref_dir: Path) -> GlobalDescriptor:
    """The descriptor a bundle's ``descriptors.npy`` was made with, state loaded from ``REF/retrieval/``."""
    ref_dir = Path(ref_dir)
    mpath = ref_dir / "reference.json"
    try:
        info = json.loads(mpath.read_text()).get("descriptor")
    except (OSError, ValueError) as e:
        raise RetrievalError(f"{mpath}: unreadable manifest ({e})") from None
    if not isinstance(info, dict) or not info.get("method"):
        raise RetrievalError(f"{mpath}: no 'descriptor' entry; run `edgeagent survey describe {ref_dir}`")
    method = str(info["method"])
    if method == "vlad":
        from edgeagent.retrieval.vlad import VladDescriptor

        return VladDescriptor.load(ref_dir / STATE_DIR)
    return make_descriptor(str(info.get("source") or method))
