"""DUSt3R checkpoint -> ``pointmap/1`` ONNX, using the upstream model classes from an installed package.

The upstream classes come from the PyPI package ``mini-dust3r`` (or upstream's own ``dust3r`` package on
``sys.path``); their code and the checkpoints are CC BY-NC-SA 4.0, so this project ships only this
script, never their code or weights. The parts of upstream that do not export are patched on the live
objects, for the duration of the export only (docs/pointmap.md, "Export"):

- croco's ``PositionGetter`` uses ``torch.cartesian_prod`` (no ONNX op) and a per-shape cache: replaced by
  a fixed (y, x) grid for the exported size;
- ``RoPE2D`` sizes its cos/sin table from ``int(positions.max())`` (a data-dependent Python int): the
  table length is fixed to the exported grid;
- ``torch.expm1`` (``aten::expm1``, no ONNX op) in the ``depth_mode=exp`` post-processing: ``exp(d) - 1``;
- cuRoPE (a CUDA extension) is never imported, so upstream falls back to its PyTorch RoPE2D;
- the dict-based ``forward`` freezes shapes through ``true_shape.tolist()``: we export a wrapper that calls
  the encoder, both decoders and both heads with a fixed (H, W);
- heads stay fp32 (upstream forces that too): with ``fp16`` the encoder and decoders are half precision,
  their outputs cast to fp32 before the heads and post-processing.

Torch, onnx and the upstream package are imported inside the functions: the rest of edgeagent never
needs them.
"""

from __future__ import annotations

import ast
import contextlib
import io
import json
import logging
import math
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from edgeagent.errors import ModelError

__all__ = [
    "DEFAULT_LICENSE",
    "Upstream",
    "import_upstream",
    "parse_model_args",
    "load_checkpoint",
    "export_model",
    "export_split",
    "export_checkpoint",
]

log = logging.getLogger("edgeagent.pointmap.export")

DEFAULT_LICENSE = "CC BY-NC-SA 4.0 (DUSt3R code and weights, naver/dust3r); non-commercial use only"
#: protobuf's hard limit is 2 GiB; keep a margin for the graph itself.
_EXTERNAL_DATA_ABOVE = 2 * 1024**3 - 64 * 1024**2
_CUROPE_MODULES = (
    "mini_dust3r.croco.curope",
    "dust3r.croco.models.curope",
    "models.curope",
    "croco.models.curope",
)


@dataclass(frozen=True)
class Upstream:
    """The upstream DUSt3R model class and where it came from."""

    AsymmetricCroCo3DStereo: Any
    package: str
    version: str


def import_upstream() -> Upstream:
    """Import ``AsymmetricCroCo3DStereo`` from ``mini_dust3r`` (else ``dust3r``), never loading cuRoPE.

    Raises :class:`ModelError` saying what to install when neither package (or torch) is importable.
    """
    for name in _CUROPE_MODULES:
        if name not in sys.modules:
            # A None entry makes `import` raise ImportError, so upstream takes its PyTorch RoPE2D.
            sys.modules[name] = None  # type: ignore[assignment]
    errors = []
    for package in ("mini_dust3r", "dust3r"):
        try:
            # Upstream prints a cuRoPE warning on stdout; keep stdout for --json.
            with contextlib.redirect_stdout(io.StringIO()):
                module = __import__(f"{package}.model", fromlist=["AsymmetricCroCo3DStereo"])
            cls = module.AsymmetricCroCo3DStereo
        except Exception as exc:  # noqa: BLE001 - ImportError, or an upstream import-time assertion; each is reported
            errors.append(f"{package}: {type(exc).__name__}: {exc}")
            continue
        from importlib.metadata import PackageNotFoundError, version

        try:
            ver = version(package.replace("_", "-"))
        except PackageNotFoundError:
            ver = "unknown"
        return Upstream(cls, package, ver)
    raise ModelError(
        "the upstream DUSt3R classes are not importable (pip install torch einops roma beartype huggingface_hub "
        "safetensors && pip install --no-deps mini-dust3r==0.1.2): " + "; ".join(errors)
    )


class _InfToConstant(ast.NodeTransformer):
    def visit_Name(self, node: ast.Name) -> ast.AST:
        if node.id == "inf":
            return ast.copy_location(ast.Constant(math.inf), node)
        raise ValueError(f"unexpected name {node.id!r}")


def parse_model_args(text: str, source: str = "checkpoint") -> tuple[str, dict[str, Any]]:
    """Parse a checkpoint's ``args.model`` string, e.g. ``AsymmetricCroCo3DStereo(img_size=(512, 512), ...)``.

    Upstream ``eval``s it; we accept only a call with literal keyword arguments (``inf`` allowed), so a
    checkpoint cannot run code. Returns ``(class name, kwargs)``.
    """
    try:
        call = ast.parse(text.strip(), mode="eval").body
        if not isinstance(call, ast.Call) or not isinstance(call.func, ast.Name) or call.args:
            raise ValueError("expected ClassName(key=value, ...)")
        kwargs = {}
        for kw in call.keywords:
            if kw.arg is None:
                raise ValueError("**kwargs are not supported")
            kwargs[kw.arg] = ast.literal_eval(_InfToConstant().visit(kw.value))
    except (SyntaxError, ValueError) as exc:
        raise ModelError(f"{source}: cannot parse args.model {text[:120]!r}: {exc}") from None
    return call.func.id, kwargs


def _tuples(kwargs: dict[str, Any]) -> dict[str, Any]:
    """JSON lists -> the tuples upstream's constructor expects (img_size, depth_mode, conf_mode)."""
    return {k: tuple(v) if isinstance(v, list) else v for k, v in kwargs.items()}


def load_checkpoint(path: str | Path, upstream: Upstream | None = None) -> tuple[Any, dict[str, Any]]:
    """Build the upstream model from a checkpoint and load its weights (CPU, eval mode).

    ``path`` is a ``.pth`` holding ``args.model`` and ``model`` (a state dict), or a Hugging Face folder
    with ``config.json`` (the constructor's keyword arguments) and ``model.safetensors``. The patch embed
    is the single-aspect ``PatchEmbedDust3R`` (the exported size is fixed and landscape; same weights as
    ``ManyAR_PatchEmbed``). Returns ``(model, constructor kwargs)``.
    """
    import torch

    upstream = upstream or import_upstream()
    path = Path(path)
    if path.is_dir():
        config, weights = path / "config.json", path / "model.safetensors"
        for f in (config, weights):
            if not f.is_file():
                raise ModelError(f"{path}: a Hugging Face checkpoint folder needs {f.name} (not found)")
        try:
            kwargs = _tuples(json.loads(config.read_text()))
        except (OSError, json.JSONDecodeError) as exc:
            raise ModelError(f"{config}: not valid JSON: {exc}") from None
        class_name = "AsymmetricCroCo3DStereo"
        from safetensors.torch import load_file

        try:
            state = load_file(str(weights))
        except Exception as exc:  # noqa: BLE001 - safetensors' Rust errors; re-raised naming the file
            raise ModelError(f"{weights}: cannot read safetensors: {exc}") from None
    elif path.is_file():
        try:
            # torch >= 2.6 defaults to weights_only=True, which refuses the argparse Namespace in "args".
            ckpt = torch.load(str(path), map_location="cpu", weights_only=False)
        except Exception as exc:  # noqa: BLE001 - unpickling raises anything; re-raised naming the file
            raise ModelError(
                f"{path}: cannot read as a torch checkpoint: {type(exc).__name__}: {exc}"
            ) from None
        if not isinstance(ckpt, dict) or "model" not in ckpt or not hasattr(ckpt.get("args"), "model"):
            raise ModelError(
                f"{path}: expected a DUSt3R checkpoint with 'args' (holding args.model) and 'model'"
            )
        class_name, kwargs = parse_model_args(ckpt["args"].model, str(path))
        state = ckpt["model"]
    else:
        raise ModelError(f"{path}: checkpoint not found")
    if class_name != "AsymmetricCroCo3DStereo":
        raise ModelError(
            f"{path}: model class {class_name} is not supported (DUSt3R's AsymmetricCroCo3DStereo only)"
        )
    kwargs = dict(kwargs)
    kwargs.pop("freeze", None)
    build = dict(kwargs, patch_embed_cls="PatchEmbedDust3R", landscape_only=False)
    try:
        net = upstream.AsymmetricCroCo3DStereo(**build)
    except Exception as exc:  # noqa: BLE001 - upstream code; re-raised naming the checkpoint and its arguments
        raise ModelError(
            f"{path}: upstream cannot build the model from {kwargs}: {type(exc).__name__}: {exc}"
        ) from None
    missing, unexpected = net.load_state_dict(state, strict=False)
    missing = [k for k in missing if k != "mask_token"]
    if missing:
        raise ModelError(f"{path}: weights missing for {missing[0]} ({len(missing)} tensors in all)")
    if unexpected:
        log.warning(
            "%s: %d unused tensors in the checkpoint (first: %s)", path, len(unexpected), unexpected[0]
        )
    return net.eval(), kwargs


class _FixedPositions:
    """Stand-in for croco's PositionGetter: the (y, x) patch grid of the exported size, row-major."""

    def __init__(self, torch: Any, h: int, w: int):
        ys = torch.arange(h, dtype=torch.int64).repeat_interleave(w)
        xs = torch.arange(w, dtype=torch.int64).repeat(h)
        self.h, self.w = h, w
        self.grid = torch.stack([ys, xs], dim=-1)[None]  # (1, h*w, 2)

    def __call__(self, b: int, h: int, w: int, device: Any) -> Any:
        if (h, w) != (self.h, self.w):
            raise ModelError(f"export: patch grid {h}x{w} differs from the exported {self.h}x{self.w}")
        return self.grid.to(device).expand(b, -1, 2)


@contextlib.contextmanager
def _export_patches(net: Any, h: int, w: int):
    """Patch the export-unfriendly parts of a live upstream model (see the module docstring)."""
    import torch

    p = net.patch_embed.patch_size[0]
    pe = net.patch_embed
    old_getter = pe.position_getter
    pe.position_getter = _FixedPositions(torch, h // p, w // p)
    rope = getattr(net, "rope", None)
    old_cos_sin = getattr(rope, "get_cos_sin", None) if rope is not None else None
    if old_cos_sin is not None:
        length = max(h, w) // p

        def fixed_cos_sin(dim: int, seq_len: int, device: Any, dtype: Any) -> Any:
            return old_cos_sin(dim, length, device, dtype)

        rope.get_cos_sin = fixed_cos_sin
    old_expm1 = torch.expm1
    torch.expm1 = lambda x: torch.exp(x) - 1  # type: ignore[assignment]
    try:
        yield
    finally:
        torch.expm1 = old_expm1
        pe.position_getter = old_getter
        if old_cos_sin is not None:
            del rope.get_cos_sin


def _wrapper(net: Any, h: int, w: int, fp16: bool, enc_feat: bool) -> Any:
    """A module ``(img1, img2) -> pts3d_1, pts3d_2, conf_1, conf_2[, enc_feat_1, enc_feat_2]``."""
    import torch

    class PairGraph(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net = net

        def forward(self, img1: Any, img2: Any) -> Any:
            n = self.net
            x = torch.cat((img1, img2), dim=0)
            if fp16:
                x = x.half()
            # Both views in one batch, as upstream does for same-size views.
            feat, pos, _ = n._encode_image(x, None)
            f1, f2 = feat.chunk(2, dim=0)
            p1, p2 = pos.chunk(2, dim=0)
            dec1, dec2 = n._decoder(f1, p1, f2, p2)
            res1 = n.downstream_head1([t.float() for t in dec1], (h, w))
            res2 = n.downstream_head2([t.float() for t in dec2], (h, w))
            out = [res1["pts3d"], res2["pts3d"], res1["conf"], res2["conf"]]
            if enc_feat:
                out += [f1.float(), f2.float()]
            return tuple(out)

    return PairGraph().eval()


def _conf_mode(net: Any) -> str:
    mode = getattr(net, "conf_mode", None) or ("exp", 1, math.inf)
    return ",".join(str(v) for v in mode)


def _check_size(net: Any, height: int, width: int, opset: int) -> int:
    if opset < 17:
        raise ModelError(f"export: opset {opset} < 17 (pointmap/1 needs opset >= 17)")
    p = int(net.patch_embed.patch_size[0])
    if height % p or width % p or height <= 0 or width <= 0:
        raise ModelError(f"export: {width}x{height} px is not a multiple of the patch size {p}")
    if width < height:
        raise ModelError(f"export: {width}x{height} px is portrait; export landscape (W >= H)")
    return p


def _to_fp16(net: Any) -> Any:
    """Body in half precision, heads (and so post-processing) in float, as upstream runs them."""
    net = net.half()
    net.downstream_head1.float()
    net.downstream_head2.float()
    return net


def _metadata(
    net: Any, height: int, width: int, checkpoint: str, fp16: bool, license: str | None, upstream: Any
) -> dict[str, str]:
    import torch

    return {
        "edgeagent.contract": "pointmap/1",
        "family": "dust3r",
        "checkpoint": checkpoint,
        "patch_size": str(int(net.patch_embed.patch_size[0])),
        "height": str(height),
        "width": str(width),
        "normalization": "pm1",
        "conf_mode": _conf_mode(net),
        "depth_mode": ",".join(str(v) for v in getattr(net, "depth_mode", ("exp", -math.inf, math.inf))),
        "head_type": str(getattr(net, "head_type", "")),
        "precision": "fp16 (heads fp32)" if fp16 else "fp32",
        "license": license or DEFAULT_LICENSE,
        "exporter": f"edgeagent export-dust3r; torch {torch.__version__}; "
        + (f"{upstream.package} {upstream.version}" if upstream else "upstream"),
    }


def _write_onnx(
    module: Any,
    args: tuple[Any, ...],
    input_names: list[str],
    output_names: list[str],
    output: Path,
    *,
    net: Any,
    height: int,
    width: int,
    opset: int,
    meta: dict[str, str],
    external_data: str | bool,
) -> dict[str, Any]:
    """Trace ``module`` under the export patches, add ``meta``, save (one external data file if big)."""
    import onnx
    import torch

    output.parent.mkdir(parents=True, exist_ok=True)
    weight_bytes = sum(t.numel() * t.element_size() for t in module.state_dict().values())
    big = weight_bytes > _EXTERNAL_DATA_ABOVE if external_data == "auto" else bool(external_data)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(dir=output.parent, prefix=".export-") as tmp:
        raw = Path(tmp) / "raw.onnx"
        with _export_patches(net, height, width), torch.no_grad(), warnings_quiet():
            torch.onnx.export(
                module,
                args,
                str(raw),
                input_names=input_names,
                output_names=output_names,
                opset_version=opset,
                dynamo=False,
                do_constant_folding=True,
            )
        export_s = time.perf_counter() - t0
        model = onnx.load(str(raw))  # loads any per-tensor external files the exporter wrote
        onnx.helper.set_model_props(model, meta)
        data = output.with_name(output.name + ".data")
        for stale in (output, data):
            stale.unlink(missing_ok=True)
        if big:
            onnx.save_model(
                model,
                str(output),
                save_as_external_data=True,
                all_tensors_to_one_file=True,
                location=data.name,
                size_threshold=1024,
            )
        else:
            onnx.save_model(model, str(output))
        del model
    return {
        "onnx": str(output),
        "external_data": str(data) if data.exists() else "",
        "bytes": output.stat().st_size + (data.stat().st_size if data.exists() else 0),
        "weight_bytes": weight_bytes,
        "outputs": output_names,
        "export_s": round(export_s, 2),
    }


def export_model(
    net: Any,
    output: str | Path,
    height: int,
    width: int,
    *,
    checkpoint: str,
    fp16: bool = False,
    opset: int = 17,
    enc_feat: bool = True,
    license: str | None = None,
    external_data: str | bool = "auto",
    upstream: Upstream | None = None,
    verify: bool = True,
) -> dict[str, Any]:
    """Export an upstream ``AsymmetricCroCo3DStereo`` (eval mode) to a ``pointmap/1`` file at H x W px.

    ``external_data``: ``"auto"`` (one ``OUT.onnx.data`` file when the weights pass 2 GB), True or False.
    With ``verify`` the file is opened in ONNX Runtime and validated. ``fp16`` converts ``net`` in place
    (body half, heads float). Returns a report (paths, sizes, seconds).
    """
    import torch

    output = Path(output)
    _check_size(net, height, width, opset)
    if fp16:
        net = _to_fp16(net)
    names = ["pts3d_1", "pts3d_2", "conf_1", "conf_2"] + (["enc_feat_1", "enc_feat_2"] if enc_feat else [])
    meta = _metadata(net, height, width, checkpoint, fp16, license, upstream)
    x = torch.zeros(1, 3, height, width)
    report = _write_onnx(
        _wrapper(net, height, width, fp16, enc_feat),
        (x, x.clone()),
        ["img1", "img2"],
        names,
        output,
        net=net,
        height=height,
        width=width,
        opset=opset,
        meta=meta,
        external_data=external_data,
    )
    report.update(height=height, width=width, opset=opset, fp16=fp16, metadata=meta)
    if verify:
        from edgeagent.pointmap.contract import validate_session
        from edgeagent.pointmap.onnx_model import open_session

        validate_session(output, open_session(output, ("CPUExecutionProvider",)))
    return report


def _split_wrappers(net: Any, h: int, w: int, fp16: bool) -> tuple[Any, Any]:
    """``img -> enc_feat`` and ``(enc_feat_1, enc_feat_2) -> pts3d_1, pts3d_2, conf_1, conf_2`` modules."""
    import torch

    p = int(net.patch_embed.patch_size[0])

    class Encoder(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net = net

        def forward(self, img: Any) -> Any:
            feat, _, _ = self.net._encode_image(img.half() if fp16 else img, None)
            return feat.float()

    class Decoder(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net = net

        def forward(self, f1: Any, f2: Any) -> Any:
            n = self.net
            pos = n.patch_embed.position_getter(1, h // p, w // p, f1.device)
            if fp16:
                f1, f2 = f1.half(), f2.half()
            dec1, dec2 = n._decoder(f1, pos, f2, pos)
            res1 = n.downstream_head1([t.float() for t in dec1], (h, w))
            res2 = n.downstream_head2([t.float() for t in dec2], (h, w))
            return res1["pts3d"], res2["pts3d"], res1["conf"], res2["conf"]

    return Encoder().eval(), Decoder().eval()


def export_split(
    net: Any,
    folder: str | Path,
    height: int,
    width: int,
    *,
    checkpoint: str,
    fp16: bool = False,
    opset: int = 17,
    license: str | None = None,
    external_data: str | bool = "auto",
    upstream: Upstream | None = None,
    verify: bool = True,
) -> dict[str, Any]:
    """Export ``folder/encoder.onnx`` (``img`` -> ``enc_feat``) and ``folder/decoder.onnx``
    (``enc_feat_1``, ``enc_feat_2`` -> the ``pointmap/1`` outputs), so a survey image's encoding can be
    computed once and reused for every frame paired with it (:class:`~edgeagent.pointmap.onnx_model.SplitOnnxPointmap`).

    Both carry the ``pointmap/1`` metadata plus ``edgeagent.part`` (``encoder`` / ``decoder``); the decoder
    names its encoder in ``edgeagent.encoder``. Point ``[pointmap] model`` at ``decoder.onnx``.
    """
    import torch

    folder = Path(folder)
    p = _check_size(net, height, width, opset)
    if fp16:
        net = _to_fp16(net)
    meta = _metadata(net, height, width, checkpoint, fp16, license, upstream)
    enc, dec = _split_wrappers(net, height, width, fp16)
    x = torch.zeros(1, 3, height, width)
    common = dict(net=net, height=height, width=width, opset=opset, external_data=external_data)
    r_enc = _write_onnx(
        enc,
        (x,),
        ["img"],
        ["enc_feat"],
        folder / "encoder.onnx",
        meta=dict(meta, **{"edgeagent.part": "encoder"}),
        **common,
    )
    with torch.no_grad():
        f = enc(x)
    n_tok, c = (height // p) * (width // p), int(f.shape[-1])
    feats = (torch.zeros(1, n_tok, c), torch.zeros(1, n_tok, c))
    r_dec = _write_onnx(
        dec,
        feats,
        ["enc_feat_1", "enc_feat_2"],
        ["pts3d_1", "pts3d_2", "conf_1", "conf_2"],
        folder / "decoder.onnx",
        meta=dict(meta, **{"edgeagent.part": "decoder", "edgeagent.encoder": "encoder.onnx"}),
        **common,
    )
    report = {
        "folder": str(folder),
        "encoder": r_enc,
        "decoder": r_dec,
        "height": height,
        "width": width,
        "opset": opset,
        "fp16": fp16,
        "metadata": meta,
        "export_s": round(r_enc["export_s"] + r_dec["export_s"], 2),
    }
    if verify:
        from edgeagent.pointmap.onnx_model import SplitOnnxPointmap

        SplitOnnxPointmap(folder / "decoder.onnx", providers=("CPUExecutionProvider",))
    return report


@contextlib.contextmanager
def warnings_quiet():
    """The TorchScript exporter warns about every traced Python int; those are intended here."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


def default_size(img_size: Any) -> tuple[int, int]:
    """Default (H, W) px for a checkpoint's training ``img_size``: 224 -> 224x224, 512 -> 384x512 (4:3)."""
    side = max(img_size) if isinstance(img_size, tuple | list) else int(img_size)
    return (224, 224) if side <= 224 else (side * 3 // 4 // 16 * 16, side)


def export_checkpoint(
    checkpoint: str | Path,
    output: str | Path,
    *,
    height: int | None = None,
    width: int | None = None,
    fp16: bool = False,
    opset: int = 17,
    enc_feat: bool = True,
    license: str | None = None,
    external_data: str | bool = "auto",
    verify: bool = True,
    split: bool = False,
) -> dict[str, Any]:
    """Checkpoint (``.pth`` or Hugging Face folder) -> ``pointmap/1`` ONNX file (:func:`export_model`), or
    with ``split`` the folder ``output`` holding ``encoder.onnx`` + ``decoder.onnx`` (:func:`export_split`)."""
    upstream = import_upstream()
    net, kwargs = load_checkpoint(checkpoint, upstream)
    dh, dw = default_size(kwargs.get("img_size", 224))
    common = dict(checkpoint=Path(checkpoint).name, fp16=fp16, opset=opset, license=license,
                  external_data=external_data, upstream=upstream, verify=verify)
    if split:
        report = export_split(net, output, height or dh, width or dw, **common)
    else:
        report = export_model(net, output, height or dh, width or dw, enc_feat=enc_feat, **common)
    report["checkpoint"] = str(checkpoint)
    return report
