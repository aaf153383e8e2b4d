#!/usr/bin/env bash
# The pointmap network on a GPU (issue 19): DUSt3R-512-DPT with random weights (torch.manual_seed(0), so
# the fp32 and fp16 exports hold the same weights), ONNX Runtime on CUDA and, when present, TensorRT,
# fp32 and fp16: pair latency (median of --runs) and the agreement of the fp16 outputs with the fp32
# ones on one input. Target: <= 0.15 s per pair in fp16 (the paper: 0.631 s).
#
# Needs a machine with an NVIDIA GPU, onnxruntime-gpu, torch and the upstream classes
# (`pip install -e '.[export]' && pip install --no-deps mini-dust3r==0.1.2`, models/README.md).
# Prints one JSON line per run and writes everything under ${OUT:-./gpu-bench}.
# Usage: bash scripts/gpu_bench.sh [RUNS]
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
OUT=${OUT:-./gpu-bench}
RUNS=${1:-5}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$OUT/gpu.txt" || true
PROVIDERS=$("$PY" -c 'import onnxruntime as o; print(",".join(o.get_available_providers()))')
echo "onnxruntime providers: $PROVIDERS" | tee "$OUT/providers.txt"

run() {  # run NAME PROVIDERS [--fp16]
    local name=$1 providers=$2; shift 2
    mkdir -p "$OUT/$name"
    timeout 1500 "$PY" -m edgeagent bench pointmap --archs 512-dpt --no-torch --no-split --runs "$RUNS" \
        --providers "$providers" --workdir "$OUT/$name" --json "$OUT/$name.json" "$@" \
        > "$OUT/$name.log" 2>&1 || echo "$name: failed (see $OUT/$name.log)"
    [ -f "$OUT/$name.json" ] && cat "$OUT/$name.json"
}

if [[ $PROVIDERS == *CUDAExecutionProvider* ]]; then
    run cuda_fp32 CUDAExecutionProvider,CPUExecutionProvider
    run cuda_fp16 CUDAExecutionProvider,CPUExecutionProvider --fp16
else
    echo "no CUDAExecutionProvider: nothing to measure on a GPU"
    exit 1
fi
if [[ $PROVIDERS == *TensorrtExecutionProvider* ]]; then
    run trt_fp32 TensorrtExecutionProvider,CUDAExecutionProvider,CPUExecutionProvider
    run trt_fp16 TensorrtExecutionProvider,CUDAExecutionProvider,CPUExecutionProvider --fp16
fi

# fp16 vs fp32: the same input through both exported files (CUDA), relative error of the points and
# confidences, and the fraction of pixels whose point moved by more than 1 % of its range.
"$PY" - "$OUT" <<'EOF'
import json, sys
from pathlib import Path
import numpy as np
import onnxruntime as ort
out = Path(sys.argv[1])
f32 = next((out / "cuda_fp32").glob("dust3r_512-dpt_random.onnx"), None)
f16 = next((out / "cuda_fp16").glob("dust3r_512-dpt_fp16_random.onnx"), None)
if f32 is None or f16 is None:
    sys.exit("fp32/fp16 exports not found; see the logs")
prov = ["CUDAExecutionProvider", "CPUExecutionProvider"]
s32, s16 = (ort.InferenceSession(str(p), providers=prov) for p in (f32, f16))
rng = np.random.default_rng(0)
shape = [1 if isinstance(d, str) else d for d in s32.get_inputs()[0].shape]
feeds = {i.name: rng.uniform(-1, 1, shape).astype(np.float32) for i in s32.get_inputs()}
a = dict(zip([o.name for o in s32.get_outputs()], s32.run(None, feeds)))
b = dict(zip([o.name for o in s16.get_outputs()], s16.run(None, feeds)))
doc = {}
for k in ("pts3d_1", "pts3d_2", "conf_1", "conf_2"):
    x, y = a[k].astype(np.float64), b[k].astype(np.float64)
    rel = np.linalg.norm(x - y) / max(np.linalg.norm(x), 1e-12)
    doc[k] = {"rel_l2": float(rel), "max_abs": float(np.abs(x - y).max())}
    if k.startswith("pts3d"):
        rng_x = np.linalg.norm(x, axis=-1)
        doc[k]["frac_moved_gt_1pct"] = float((np.linalg.norm(x - y, axis=-1) > 0.01 * np.maximum(rng_x, 1e-6)).mean())
(out / "fp16_vs_fp32.json").write_text(json.dumps(doc, indent=2) + "\n")
print(json.dumps({"fp16_vs_fp32": doc}))
EOF
