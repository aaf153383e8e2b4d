"""``edgeagent model triton-repo``: a Triton model repository for a ``pointmap/1`` file (onnxruntime backend).

Layout (Triton's): ``REPO/NAME/config.pbtxt`` and ``REPO/NAME/1/model.onnx`` (with its external data file,
if any). The config names the contract's tensors with their dims, carries the file's ``pointmap/1``
metadata as ``parameters`` (so the daemon's start-up check reads the same values from the server as from
the file), turns on dynamic batching across cameras and sites (``max_batch > 0``), and optionally the
TensorRT execution accelerator (``tensorrt``, fp16 with ``fp16``) for a GPU. docs/pointmap.md
"A pointmap server" shows how to start Triton on it.

Batching needs a variable first dim: the exported file has batch 1, so the copy in the repository gets a
symbolic ``batch`` dim, and a batch of two is run through ONNX Runtime to prove that the graph really
batches (an export with batch 1 baked into a reshape does not: then use ``max_batch = 0``).
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np

from edgeagent.errors import ModelError
from edgeagent.pointmap.contract import INPUTS, REQUIRED_METADATA
from edgeagent.pointmap.onnx_model import OnnxPointmap, open_session

__all__ = ["write_triton_repo", "config_text"]


def _dims(shape: list[Any]) -> list[int]:
    return [int(d) if isinstance(d, int) else -1 for d in shape]


def config_text(name: str, inputs: list[tuple[str, list[int]]], outputs: list[tuple[str, list[int]]],
                metadata: dict[str, str], *, max_batch: int, instances: int, tensorrt: bool, fp16: bool,
                queue_delay_us: int = 2000) -> str:
    """Triton's ``config.pbtxt`` (protobuf text format) for the onnxruntime backend; ``inputs``/``outputs``
    are (name, dims without the batch dim when ``max_batch > 0``). Pure text: the test parses it with
    Triton's own ``ModelConfig`` message."""

    def tensors(items: list[tuple[str, list[int]]]) -> str:
        rows = [f'  {{ name: "{n}" data_type: TYPE_FP32 dims: [ {", ".join(str(d) for d in dims)} ] }}' for n, dims in items]
        return ",\n".join(rows)

    lines = [f'name: "{name}"', 'backend: "onnxruntime"', f"max_batch_size: {max_batch}",
             f"input [\n{tensors(inputs)}\n]", f"output [\n{tensors(outputs)}\n]"]
    if max_batch > 0:
        lines.append(f"dynamic_batching {{ max_queue_delay_microseconds: {queue_delay_us} }}")
    lines.append(f"instance_group [ {{ count: {instances} }} ]")
    for key in sorted(metadata):
        value = str(metadata[key]).replace("\\", "\\\\").replace('"', '\\"')
        lines.append(f'parameters {{ key: "{key}" value: {{ string_value: "{value}" }} }}')
    if tensorrt:
        params = [f'parameters {{ key: "precision_mode" value: "{"FP16" if fp16 else "FP32"}" }}',
                  'parameters { key: "max_workspace_size_bytes" value: "4294967296" }',
                  'parameters { key: "trt_engine_cache_enable" value: "1" }',
                  'parameters { key: "trt_engine_cache_path" value: "/tmp/triton_trt_cache" }']
        lines.append("optimization { execution_accelerators { gpu_execution_accelerator: [ {\n"
                     '  name: "tensorrt"\n  ' + "\n  ".join(params) + "\n} ] } }")
    return "\n".join(lines) + "\n"


def _batched_copy(src: Path, dst: Path) -> None:
    """``src`` with a symbolic first dim on every input and output, saved to ``dst`` (external data kept
    beside it as ``model.onnx.data``)."""
    try:
        import onnx
    except ImportError:
        raise ModelError("model triton-repo --max-batch > 0 needs the onnx package (pip install 'edgeagent[onnx]'), "
                         "or use --max-batch 0") from None
    model = onnx.load(str(src))
    for value in [*model.graph.input, *model.graph.output]:
        dims = value.type.tensor_type.shape.dim
        if dims:
            dims[0].ClearField("dim_value")
            dims[0].dim_param = "batch"
    external = any(t.HasField("data_location") and t.data_location == onnx.TensorProto.EXTERNAL
                   for t in model.graph.initializer)
    if external:
        onnx.save_model(model, str(dst), save_as_external_data=True, all_tensors_to_one_file=True,
                        location=dst.name + ".data", size_threshold=0)
    else:
        onnx.save_model(model, str(dst))


def _check_batches(path: Path, h: int, w: int, outputs: list[str]) -> None:
    """Run a batch of two through ONNX Runtime: each row must equal the same image run alone."""
    session = open_session(path, ("CPUExecutionProvider",))
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (2, 3, h, w)).astype(np.float32)
    try:
        both = session.run(outputs, {"img1": x, "img2": x[::-1].copy()})
    except Exception as exc:  # noqa: BLE001 - ORT's own exception types; re-raised as ModelError
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ModelError(f"{path}: this export does not run a batch of 2 (batch 1 baked into the graph?): {first}; "
                         "use --max-batch 0 (Triton then runs one pair per request, in parallel instances)") from None
    one = session.run(outputs, {"img1": x[:1], "img2": x[1:]})
    for name, a, b in zip(outputs, both, one, strict=True):
        if not np.allclose(a[:1], b, rtol=1e-4, atol=1e-5):
            raise ModelError(f"{path}: output {name!r} of a batch of 2 differs from the same pair alone "
                             "(the graph mixes the batch); use --max-batch 0")


def write_triton_repo(model: str | Path, out: str | Path, *, name: str = "pointmap", max_batch: int = 8,
                      fp16: bool = False, tensorrt: bool = False, instances: int = 1) -> dict[str, Any]:
    """Write ``out/name/config.pbtxt`` and ``out/name/1/model.onnx`` for ``model`` (a ``pointmap/1`` file,
    validated first: :class:`ModelError` naming it when it is off-contract). ``max_batch``: Triton's
    ``max_batch_size`` (0: no batching, the file as it is); ``fp16`` implies ``tensorrt`` (TensorRT's fp16
    precision on the GPU). Returns what was written."""
    model = Path(model)
    if max_batch < 0 or instances < 1:
        raise ModelError(f"model triton-repo: --max-batch must be >= 0 and --instances >= 1, got {max_batch}, {instances}")
    if not name or not all(c.isalnum() or c in "-_." for c in name):
        raise ModelError(f"model triton-repo: --name {name!r}: expected letters, digits, '-', '_' or '.'")
    src = OnnxPointmap(model, providers=("CPUExecutionProvider",))
    if src.info.metadata.get("edgeagent.part"):
        raise ModelError(f"{model}: a split model's part; Triton serves one file per model (export without --split)")
    info = src.info
    session = src.session
    shapes = {a.name: _dims(a.shape) for a in [*session.get_inputs(), *session.get_outputs()]}
    root = Path(out) / name
    version = root / "1"
    version.mkdir(parents=True, exist_ok=True)
    dst = version / "model.onnx"
    if max_batch > 0:
        _batched_copy(model, dst)
        _check_batches(dst, info.height, info.width, list(info.outputs))
    else:
        shutil.copyfile(model, dst)
        data = model.parent / (model.name + ".data")
        if data.exists():
            shutil.copyfile(data, version / data.name)  # the location the file names
    strip = 1 if max_batch > 0 else 0
    inputs = [(n, shapes[n][strip:]) for n in INPUTS]
    outputs = [(n, shapes[n][strip:]) for n in info.outputs]
    meta = {k: v for k, v in info.metadata.items() if k in REQUIRED_METADATA}
    text = config_text(name, inputs, outputs, meta, max_batch=max_batch, instances=instances,
                       tensorrt=tensorrt or fp16, fp16=fp16)
    (root / "config.pbtxt").write_text(text)
    return {"repository": str(Path(out)), "model": name, "config": str(root / "config.pbtxt"), "onnx": str(dst),
            "max_batch_size": max_batch, "instances": instances, "tensorrt": tensorrt or fp16, "fp16": fp16,
            "inputs": [n for n, _ in inputs], "outputs": [n for n, _ in outputs],
            "height": info.height, "width": info.width}
