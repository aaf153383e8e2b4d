"""The ``pointmap/1`` ONNX contract (docs/pointmap.md, "The contract pointmap/1") and its validation.

Validation reads only what ONNX Runtime exposes (input/output names, element types, shapes, custom
metadata), so ``model check`` and the daemon need no ``onnx`` package. Static dims are checked where the
file has them; symbolic dims (whatever the exporter named them) are accepted and H, W come from the
metadata, which must agree with every static dim.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from edgeagent.errors import ModelError

__all__ = [
    "CONTRACT",
    "REQUIRED_METADATA",
    "INPUTS",
    "REQUIRED_OUTPUTS",
    "OPTIONAL_OUTPUTS",
    "ModelInfo",
    "TensorSpec",
    "validate_session",
    "validate_signature",
    "validate_split",
]

CONTRACT = "pointmap/1"
#: metadata_props every pointmap/1 file carries.
REQUIRED_METADATA = (
    "edgeagent.contract",
    "family",
    "checkpoint",
    "patch_size",
    "height",
    "width",
    "normalization",
    "conf_mode",
    "license",
)
FAMILIES = ("dust3r", "mast3r")
INPUTS = ("img1", "img2")
REQUIRED_OUTPUTS = ("pts3d_1", "pts3d_2", "conf_1", "conf_2")
OPTIONAL_OUTPUTS = ("desc_1", "desc_2", "desc_conf_1", "desc_conf_2", "enc_feat_1", "enc_feat_2")
_FLOAT = "tensor(float)"


@dataclass(frozen=True)
class ModelInfo:
    """What a validated ``pointmap/1`` file declares (sizes in pixels)."""

    path: Path
    family: str
    height: int
    width: int
    patch_size: int
    outputs: tuple[str, ...]
    metadata: dict[str, str] = field(default_factory=dict)
    #: Descriptor length D of ``desc_*`` and encoder width C of ``enc_feat_*`` (0 when absent or symbolic).
    desc_dim: int = 0
    enc_dim: int = 0

    @property
    def size(self) -> int:
        """Model size in the upstream sense: the long side (512, 224)."""
        return max(self.height, self.width)


def _expected_shape(name: str, h: int, w: int, n_tokens: int) -> list[int | None]:
    """Expected dims for a tensor (None = any value, e.g. descriptor or channel width)."""
    if name in INPUTS:
        return [1, 3, h, w]
    if name.startswith("pts3d_"):
        return [1, h, w, 3]
    if name.startswith(("conf_", "desc_conf_")):
        return [1, h, w]
    if name.startswith("desc_"):
        return [1, h, w, None]
    if name.startswith("enc_feat_"):
        return [1, n_tokens, None]
    raise AssertionError(name)


def _check_arg(path: Path, kind: str, arg: Any, h: int, w: int, n_tokens: int) -> None:
    if arg.type != _FLOAT:
        raise ModelError(f"{path}: {kind} {arg.name!r} has element type {arg.type}, {CONTRACT} needs float32")
    want = _expected_shape(arg.name, h, w, n_tokens)
    got = list(arg.shape)
    if len(got) != len(want):
        raise ModelError(
            f"{path}: {kind} {arg.name!r} has rank {len(got)} (shape {got}), {CONTRACT} needs rank {len(want)}"
        )
    for axis, (g, e) in enumerate(zip(got, want, strict=True)):
        # Only static dims are compared; a symbolic dim's name means nothing.
        if isinstance(g, int) and e is not None and g != e:
            raise ModelError(
                f"{path}: {kind} {arg.name!r} has dim {axis} = {g}, {CONTRACT} needs {e} (shape {want})"
            )


def _int_meta(path: Path, meta: dict[str, str], key: str) -> int:
    try:
        value = int(meta[key])
    except ValueError:
        raise ModelError(f"{path}: metadata {key}={meta[key]!r} is not an integer") from None
    if value <= 0:
        raise ModelError(f"{path}: metadata {key}={value} must be positive")
    return value


def _check_metadata(path: Path, meta: dict[str, str]) -> tuple[int, int, int]:
    """Required ``metadata_props`` and their values; returns (height, width, patch_size)."""
    for key in REQUIRED_METADATA:
        if key not in meta:
            raise ModelError(
                f"{path}: metadata_props lacks {key!r} (a {CONTRACT} file carries {', '.join(REQUIRED_METADATA)})"
            )
    if meta["edgeagent.contract"] != CONTRACT:
        raise ModelError(
            f"{path}: metadata edgeagent.contract={meta['edgeagent.contract']!r}, expected {CONTRACT!r}"
        )
    if meta["family"] not in FAMILIES:
        raise ModelError(f"{path}: metadata family={meta['family']!r}, expected one of {', '.join(FAMILIES)}")
    if meta["normalization"] != "pm1":
        raise ModelError(
            f"{path}: metadata normalization={meta['normalization']!r}, expected 'pm1' ((x/255-0.5)/0.5)"
        )
    h, w, p = (_int_meta(path, meta, k) for k in ("height", "width", "patch_size"))
    if h % p or w % p:
        raise ModelError(f"{path}: metadata height={h}, width={w} are not multiples of patch_size={p}")
    return h, w, p


@dataclass(frozen=True)
class TensorSpec:
    """One input or output as a server declares it: name, ONNX-style element type (``tensor(float)``,
    ``tensor(float16)``, ...) and dims (ints; a dynamic or batch dim as a string). Duck-types ONNX
    Runtime's ``NodeArg`` so that a server model is checked by the same code as a file."""

    name: str
    type: str
    shape: tuple[int | str, ...]


def validate_signature(
    path: Path | str, meta: dict[str, str], inputs: list[Any], outputs: list[Any], *, hw: tuple[int, int] | None = None
) -> ModelInfo:
    """Check inputs/outputs (``NodeArg`` or :class:`TensorSpec`) against ``pointmap/1``.

    ``meta`` must carry the ``pointmap/1`` metadata unless ``hw`` gives (H, W): a server whose config has
    no ``parameters`` (the dust3r family and patch 16 are then assumed). Raises :class:`ModelError` naming
    ``path`` and the first mismatch.
    """
    if hw is None:
        h, w, p = _check_metadata(path, meta)
    else:
        (h, w), p = hw, 16
        meta = {"family": "dust3r", "patch_size": str(p), "height": str(h), "width": str(w), **meta}
    n_tokens = (h // p) * (w // p)

    inputs_by = {a.name: a for a in inputs}
    for name in INPUTS:
        if name not in inputs_by:
            raise ModelError(f"{path}: input {name!r} is missing (inputs: {', '.join(inputs_by) or 'none'})")
        _check_arg(path, "input", inputs_by[name], h, w, n_tokens)
    extra = sorted(set(inputs_by) - set(INPUTS))
    if extra:
        raise ModelError(f"{path}: unexpected input {extra[0]!r} ({CONTRACT} inputs are img1, img2)")

    outputs_by = {a.name: a for a in outputs}
    for name in REQUIRED_OUTPUTS:
        if name not in outputs_by:
            raise ModelError(f"{path}: output {name!r} is missing (outputs: {', '.join(outputs_by) or 'none'})")
    for name, arg in outputs_by.items():
        if name in REQUIRED_OUTPUTS or name in OPTIONAL_OUTPUTS:
            _check_arg(path, "output", arg, h, w, n_tokens)
    for a, b in (("desc_1", "desc_2"), ("desc_conf_1", "desc_conf_2"), ("enc_feat_1", "enc_feat_2")):
        if (a in outputs_by) != (b in outputs_by):
            present, absent = (a, b) if a in outputs_by else (b, a)
            raise ModelError(f"{path}: output {absent!r} is missing while {present!r} is present")

    def last_dim(name: str) -> int:
        d = outputs_by[name].shape[-1] if name in outputs_by else 0
        return d if isinstance(d, int) else 0

    known = tuple(n for n in (*REQUIRED_OUTPUTS, *OPTIONAL_OUTPUTS) if n in outputs_by)
    return ModelInfo(
        path=Path(path),
        family=meta["family"],
        height=h,
        width=w,
        patch_size=p,
        outputs=known,
        metadata=meta,
        desc_dim=last_dim("desc_1"),
        enc_dim=last_dim("enc_feat_1"),
    )


def validate_session(path: Path, session: Any) -> ModelInfo:
    """Check an ``onnxruntime.InferenceSession`` of ``path`` against ``pointmap/1``.

    Raises :class:`ModelError` naming the file and the first mismatch (metadata key, input or output
    name, dtype, rank or dim).
    """
    meta = dict(session.get_modelmeta().custom_metadata_map)
    return validate_signature(path, meta, list(session.get_inputs()), list(session.get_outputs()))


def _check_part(
    path: Path, session: Any, part: str, ins: dict[str, list[int | None]], outs: dict[str, list[int | None]]
) -> dict[str, str]:
    meta = dict(session.get_modelmeta().custom_metadata_map)
    if meta.get("edgeagent.part") != part:
        raise ModelError(f"{path}: metadata edgeagent.part={meta.get('edgeagent.part')!r}, expected {part!r}")
    for kind, want, got in (("input", ins, session.get_inputs()), ("output", outs, session.get_outputs())):
        have = {a.name: a for a in got}
        for name, shape in want.items():
            if name not in have:
                raise ModelError(f"{path}: {kind} {name!r} is missing ({kind}s: {', '.join(have) or 'none'})")
            arg = have[name]
            if arg.type != _FLOAT:
                raise ModelError(
                    f"{path}: {kind} {name!r} has element type {arg.type}, {CONTRACT} needs float32"
                )
            if len(arg.shape) != len(shape):
                raise ModelError(
                    f"{path}: {kind} {name!r} has rank {len(arg.shape)}, {CONTRACT} needs rank {len(shape)}"
                )
            for axis, (g, e) in enumerate(zip(arg.shape, shape, strict=True)):
                if isinstance(g, int) and e is not None and g != e:
                    raise ModelError(
                        f"{path}: {kind} {name!r} has dim {axis} = {g}, {CONTRACT} needs {e} (shape {shape})"
                    )
    return meta


def validate_split(enc_path: Path, enc_session: Any, dec_path: Path, dec_session: Any) -> ModelInfo:
    """Check an ``encoder.onnx`` + ``decoder.onnx`` pair (``export-dust3r --split``) against ``pointmap/1``.

    Encoder: ``img`` [1,3,H,W] -> ``enc_feat`` [1,N,C]; decoder: ``enc_feat_1``, ``enc_feat_2`` [1,N,C] ->
    ``pts3d_1``, ``pts3d_2`` [1,H,W,3], ``conf_1``, ``conf_2`` [1,H,W]; both with the ``pointmap/1``
    metadata (same H, W) plus ``edgeagent.part``. Raises :class:`ModelError` at the first mismatch.
    """
    dec_meta = dict(dec_session.get_modelmeta().custom_metadata_map)
    h, w, p = _check_metadata(dec_path, dec_meta)
    n = (h // p) * (w // p)
    enc_meta = _check_part(
        enc_path, enc_session, "encoder", {"img": [1, 3, h, w]}, {"enc_feat": [1, n, None]}
    )
    eh, ew, ep = _check_metadata(enc_path, enc_meta)
    if (eh, ew, ep) != (h, w, p):
        raise ModelError(
            f"{enc_path}: encoder is {ew}x{eh} (patch {ep}), its decoder {dec_path.name} is {w}x{h} (patch {p})"
        )
    c = enc_session.get_outputs()[0].shape[-1]
    feat: list[int | None] = [1, n, c if isinstance(c, int) else None]
    _check_part(
        dec_path,
        dec_session,
        "decoder",
        {"enc_feat_1": feat, "enc_feat_2": feat},
        {"pts3d_1": [1, h, w, 3], "pts3d_2": [1, h, w, 3], "conf_1": [1, h, w], "conf_2": [1, h, w]},
    )
    return ModelInfo(
        path=dec_path,
        family=dec_meta["family"],
        height=h,
        width=w,
        patch_size=p,
        outputs=(*REQUIRED_OUTPUTS, "enc_feat_1", "enc_feat_2"),
        metadata=dec_meta,
        enc_dim=feat[2] or 0,
    )
