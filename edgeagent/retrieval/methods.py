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

__all__ = ["make_descriptor", "load_descriptor", "check_method", "canonical_method", "recorded_method", "STATE_DIR", "POINTMAP_ENCODER"]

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


def canonical_method(method: str) -> str:
    """``method`` as it compares: stripped, and a model path (``X.onnx``, ``pointmap-encoder:X.onnx``)
    made absolute (relative to the working folder), so ``models/a.onnx`` and ``./models/a.onnx`` agree."""
    m = (method or "").strip()
    if m.startswith(POINTMAP_ENCODER):
        path = m[len(POINTMAP_ENCODER):].lstrip(":")
        return f"{POINTMAP_ENCODER}:{Path(path).resolve()}" if path else m
    if m.endswith(".onnx"):
        return str(Path(m).resolve())
    return m


def check_method(ref_dir: Path, configured: str, recorded: str) -> None:
    """Refuse a bundle described with another method than ``retrieval.method``: the survey's stored
    descriptors and the frame's must come from one method, and the bundle's cannot be swapped at run
    time. Raises :class:`RetrievalError` naming the key, both values and the fix."""
    if canonical_method(configured) != canonical_method(recorded):
        raise RetrievalError(
            f"retrieval.method = {configured!r} but {Path(ref_dir) / 'reference.json'} was described with "
            f"{recorded!r}: set retrieval.method = {recorded!r}, or describe the bundle again with "
            f"`edgeagent survey describe {ref_dir} --method {configured}`"
        )


def _descriptor_entry(ref_dir: Path) -> dict:
    mpath = ref_dir / "reference.json"
    try:
        info = json.loads(mpath.read_text()).get("descriptor")
    except (OSError, ValueError, AttributeError) as e:
        raise RetrievalError(f"{mpath}: unreadable manifest ({e})") from None
    if not isinstance(info, dict) or not info.get("method"):
        raise RetrievalError(f"{mpath}: no 'descriptor' entry; run `edgeagent survey describe {ref_dir}`")
    return info


def recorded_method(ref_dir: Path) -> str:
    """The method ``REF/reference.json["descriptor"]`` says the survey's descriptors were made with;
    :class:`RetrievalError` naming the file when the bundle has not been described."""
    return str(_descriptor_entry(Path(ref_dir))["method"])


def load_descriptor(ref_dir: Path, method: str | None = None) -> GlobalDescriptor:
    """The descriptor a bundle's ``descriptors.npy`` was made with, state loaded from ``REF/retrieval/``.

    ``method`` (the config's ``retrieval.method``) must name that same method (:func:`check_method`);
    None skips the check (the benches and ``survey`` commands, which read whatever the bundle holds).
    """
    ref_dir = Path(ref_dir)
    info = _descriptor_entry(ref_dir)
    recorded = str(info["method"])
    if method is not None:
        check_method(ref_dir, method, recorded)
    if recorded == "vlad":
        from edgeagent.retrieval.vlad import VladDescriptor

        return VladDescriptor.load(ref_dir / STATE_DIR)
    return make_descriptor(str(info.get("source") or recorded))
