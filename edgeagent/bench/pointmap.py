"""edgeagent bench pointmap: ONNX pointmap inference and mutual-NN matching time per pair.

Figures (seconds, this machine's CPU unless a GPU provider is chosen):

- ``matching``: :func:`~edgeagent.pointmap.matching.mutual_nn_matches` on a 512x384 pointmap pair
  (a smooth synthetic surface, all points confident), default ``max_points``;
- ``preprocess``: upstream preprocessing of a 1920x1080 frame and survey image to 384x512;
- ``full_size``: for each full-size upstream architecture with *random* weights (no checkpoint is
  needed or shipped), torch time per pair (upstream's own forward), the encoder's time for one view
  (what caching a survey image's encoding would save), export time and ONNX Runtime time per pair
  through :class:`~edgeagent.pointmap.onnx_model.OnnxPointmap`. Skipped, with the reason, when torch or
  the upstream classes are not importable.
"""

from __future__ import annotations

import argparse
import functools
import gc
import json
import math
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from edgeagent.console import say
from edgeagent.errors import ModelError

HELP = "ONNX pointmap inference and mutual-NN matching time per pair"

#: The ViT-Large encoder / ViT-Base decoder shared by the published DUSt3R checkpoints.
_LARGE = dict(enc_embed_dim=1024, enc_depth=24, enc_num_heads=16, dec_embed_dim=768, dec_depth=12, dec_num_heads=12)

#: Full-size upstream architectures (constructor kwargs as in the published checkpoints' args.model).
ARCHITECTURES: dict[str, dict[str, Any]] = {
    "512-dpt": {"size": (384, 512), "kwargs": dict(img_size=(512, 512), head_type="dpt", **_LARGE)},
    "224-linear": {"size": (224, 224), "kwargs": dict(img_size=(224, 224), head_type="linear", **_LARGE)},
}


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    p.add_argument("--runs", type=int, default=3, help="timed repetitions per figure (median reported)")
    p.add_argument(
        "--archs",
        default="512-dpt,224-linear",
        help=f"full-size architectures to time, comma-separated ({', '.join(ARCHITECTURES)}); '' skips them",
    )
    p.add_argument("--threads", type=int, default=0, help="ONNX Runtime intra-op threads (0 = default)")
    p.add_argument(
        "--providers", default="CPUExecutionProvider", help="ONNX Runtime providers for the full-size runs"
    )
    p.add_argument("--fp16", action="store_true", help="export the full-size models in fp16 (heads fp32)")
    p.add_argument("--workdir", default=None, help="where to write the exported models (default: a temp dir)")
    p.add_argument("--no-torch", action="store_true", help="skip the torch timings of the full-size models")
    p.add_argument("--no-split", action="store_true", help="skip the encoder/decoder split timings")
    p.add_argument("--server", metavar="URL", help="instead: a model on a Triton / KServe v2 server "
                   "(grpc://HOST:8001/MODEL) under concurrent cameras (edgeagent/bench/pointmap_server.py)")
    p.add_argument("--cameras", default="1,4,16", help="with --server: concurrent cameras per run, comma-separated")
    p.add_argument("--seconds", type=float, default=20.0, help="with --server: seconds per run")
    p.add_argument("--server-timeout", type=float, default=30.0, help="with --server: each request's deadline (s)")


def _median_time(fn, runs: int) -> float:
    """Median wall-clock seconds of ``fn()`` over ``runs`` calls."""
    return _median_times(fn, runs)[0]


def _median_times(fn, runs: int) -> tuple[float, float]:
    """Median (wall-clock, process CPU) seconds of ``fn()``; CPU time is the fairer figure on a busy box."""
    wall, cpu = [], []
    for _ in range(max(1, runs)):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def bench_matching(runs: int = 5, h: int = 384, w: int = 512) -> dict[str, Any]:
    """Mutual-NN matching on a synthetic ``h x w`` pair (smooth surface, view 2 a shifted noisy copy)."""
    import numpy as np

    from edgeagent.pointmap.base import ImageMapping, PairPointmaps
    from edgeagent.pointmap.matching import mutual_nn_matches

    rng = np.random.default_rng(0)
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    z = 3.0 + 0.5 * np.sin(u / 60.0) * np.cos(v / 45.0)
    p1 = np.stack([(u - w / 2) / 400 * z, (v - h / 2) / 400 * z, z], axis=-1).astype(np.float32)
    p2 = np.roll(p1, 40, axis=1) + rng.normal(0, 0.002, p1.shape).astype(np.float32)
    conf = (1.0 + rng.exponential(3.0, (h, w))).astype(np.float32)
    m = ImageMapping(w, h, w, h, 1.0)
    pm = PairPointmaps(p1, p2, conf, conf.copy(), m, m, "bench")
    n = len(mutual_nn_matches(pm, 1.5)[0])
    wall, cpu = _median_times(lambda: mutual_nn_matches(pm, 1.5), runs)
    return {
        "size": f"{w}x{h}",
        "max_points": 30000,
        "conf_threshold": 1.5,
        "matches": n,
        "s": round(wall, 4),
        "cpu_s": round(cpu, 4),
    }


def bench_preprocess(runs: int = 5) -> dict[str, Any]:
    import numpy as np

    from edgeagent.pointmap.preprocess import preprocess_pair

    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, (1080, 1920, 3), dtype=np.uint8)
    b = rng.integers(0, 256, (1080, 1920, 3), dtype=np.uint8)
    return {
        "from": "1920x1080",
        "to": "512x384",
        "s": round(_median_time(lambda: preprocess_pair(a, b, 512, (384, 512)), runs), 4),
    }


def bench_architecture(
    name: str,
    workdir: Path,
    runs: int,
    threads: int,
    providers: tuple[str, ...],
    fp16: bool,
    with_torch: bool = True,
    split: bool = True,
) -> dict[str, Any]:
    """Torch and ONNX Runtime time per pair for one full-size architecture with random weights; with
    ``split`` also the encoder/decoder split with and without the survey image's encoding cached."""
    import torch

    from edgeagent.pointmap.check import synthetic_pair
    from edgeagent.pointmap.export import export_model, export_split, import_upstream
    from edgeagent.pointmap.onnx_model import OnnxPointmap, SplitOnnxPointmap

    spec = ARCHITECTURES[name]
    h, w = spec["size"]
    up = import_upstream()
    if threads > 0:
        torch.set_num_threads(threads)
    torch.manual_seed(0)
    common = dict(
        pos_embed="RoPE100",
        output_mode="pts3d",
        depth_mode=("exp", -math.inf, math.inf),
        conf_mode=("exp", 1, math.inf),
        patch_embed_cls="PatchEmbedDust3R",
        landscape_only=False,
    )
    net = up.AsymmetricCroCo3DStereo(**common, **spec["kwargs"]).eval()
    params = sum(p.numel() for p in net.parameters())
    x = torch.rand(1, 3, h, w) * 2 - 1
    shape = torch.tensor([[h, w]])
    v1 = {"img": x, "true_shape": shape, "instance": ["0"]}
    v2 = {"img": x.clone(), "true_shape": shape, "instance": ["1"]}
    out: dict[str, Any] = {"arch": name, "height": h, "width": w, "params": params}
    say(f"bench pointmap: {name}: {params / 1e6:.0f} M parameters")
    if with_torch:
        with torch.no_grad():
            net(v1, v2)  # warm-up
            wall, cpu = _median_times(functools.partial(net, v1, v2), runs)
            out.update(torch_s_per_pair=round(wall, 3), torch_cpu_s_per_pair=round(cpu, 3))
            wall, cpu = _median_times(functools.partial(net._encode_image, x, shape), runs)
            out.update(torch_encoder_one_view_s=round(wall, 3), torch_encoder_one_view_cpu_s=round(cpu, 3))
        say(f"bench pointmap: {name}: torch {out['torch_s_per_pair']} s per pair")
    say(f"bench pointmap: {name}: exporting ...")
    path = workdir / f"dust3r_{name}{'_fp16' if fp16 else ''}_random.onnx"
    rep = export_model(
        net, path, h, w, checkpoint=f"random-init {name}", fp16=fp16, upstream=up, verify=False
    )
    out.update(export_s=rep["export_s"], onnx_bytes=rep["bytes"], external_data=bool(rep["external_data"]))
    if split:
        srep = export_split(
            net,
            workdir / f"dust3r_{name}_split",
            h,
            w,
            checkpoint=f"random-init {name}",
            fp16=fp16,
            upstream=up,
            verify=False,
        )
        out["split_export_s"] = srep["export_s"]
    del net
    gc.collect()
    say(f"bench pointmap: {name}: exported in {rep['export_s']} s; ONNX Runtime ...")
    t0 = time.perf_counter()
    model = OnnxPointmap(path, providers=providers, intra_op_threads=threads)
    out["onnx_load_s"] = round(time.perf_counter() - t0, 2)
    out["providers"] = model.providers
    frame, survey = synthetic_pair(h, w)
    model.infer(frame, survey)  # warm-up (allocations, first-run graph work)
    wall, cpu = _median_times(functools.partial(model.infer, frame, survey), runs)
    out.update(onnx_s_per_pair=round(wall, 3), onnx_cpu_s_per_pair=round(cpu, 3))
    out["onnx_finite"] = model.infer(frame, survey).finite()
    say(f"bench pointmap: {name}: ONNX Runtime {out['onnx_s_per_pair']} s per pair ({model.providers[0]})")
    del model
    gc.collect()
    if split:
        sm = SplitOnnxPointmap(
            workdir / f"dust3r_{name}_split" / "decoder.onnx", providers=providers, intra_op_threads=threads
        )
        sm.infer(frame, survey, survey_name="survey")  # warm-up, fills the cache
        wall, cpu = _median_times(functools.partial(sm.infer, frame, survey), runs)
        out.update(onnx_split_s_per_pair=round(wall, 3), onnx_split_cpu_s_per_pair=round(cpu, 3))
        wall, cpu = _median_times(functools.partial(sm.infer, frame, survey, survey_name="survey"), runs)
        out.update(
            onnx_split_cached_s_per_pair=round(wall, 3), onnx_split_cached_cpu_s_per_pair=round(cpu, 3)
        )
        say(
            f"bench pointmap: {name}: split {out['onnx_split_s_per_pair']} s per pair, "
            f"{out['onnx_split_cached_s_per_pair']} s with the survey encoding cached"
        )
        del sm
        gc.collect()
    return out


def run(args: argparse.Namespace) -> int:
    import os
    import platform

    if getattr(args, "server", None):
        from edgeagent.bench.pointmap_server import run_server

        return run_server(args)

    archs = [a.strip() for a in args.archs.split(",") if a.strip()]
    unknown = [a for a in archs if a not in ARCHITECTURES]
    if unknown:
        say(f"bench pointmap: unknown architecture {unknown[0]!r} (known: {', '.join(ARCHITECTURES)})")
        return 2
    report: dict[str, Any] = {
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            # 2 shared vCPUs: the load tells how much of them this run had.
            "load_average_1min": round(os.getloadavg()[0], 2),
        },
    }
    say("bench pointmap: matching ...")
    report["matching"] = bench_matching(max(args.runs, 5))
    say(
        f"bench pointmap: mutual-NN matching {report['matching']['s']} s wall, {report['matching']['cpu_s']} s CPU "
        f"at 512x384 ({report['matching']['matches']} matches)"
    )
    report["preprocess"] = bench_preprocess(max(args.runs, 5))
    say(f"bench pointmap: preprocessing a 1920x1080 pair {report['preprocess']['s']} s")
    report["full_size"] = []
    if archs:
        try:
            import torch  # noqa: F401

            from edgeagent.pointmap.export import import_upstream

            import_upstream()
        except (ImportError, ModelError) as exc:  # say why and keep the other figures
            report["full_size_skipped"] = f"torch/upstream not importable: {exc}"
            say(f"bench pointmap: full-size models skipped: {report['full_size_skipped']}")
            archs = []
    providers = tuple(p.strip() for p in args.providers.split(",") if p.strip())
    with tempfile.TemporaryDirectory(prefix="edgeagent-bench-pointmap-") as tmp:
        workdir = Path(args.workdir) if args.workdir else Path(tmp)
        workdir.mkdir(parents=True, exist_ok=True)
        for name in archs:
            report["full_size"].append(
                bench_architecture(
                    name,
                    workdir,
                    args.runs,
                    args.threads,
                    providers,
                    args.fp16,
                    with_torch=not args.no_torch,
                    split=not args.no_split,
                )
            )
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")
        say(f"bench pointmap: wrote {args.json}")
    return 0
