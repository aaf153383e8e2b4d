"""edgeagent bench retrieval: recall@k of the global descriptor on the synthetic site and on real photos.

Two benchmarks behind one command: :mod:`.sim` (``--sim DIR``, the synthetic site with geometric ground
truth) and :mod:`.lund` (``--lund DIR``, real overlapping photos); the recall metric they share is in
:mod:`.metrics`.

Timings: ``describe_s`` is the median describe time of a 1920x1080 frame, ``query_ms`` the median
top-k time over 1000 random unit descriptors of the VLAD dimension.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from edgeagent.bench.retrieval.lund import bench_lund, lund_matches
from edgeagent.bench.retrieval.metrics import recall_at_k
from edgeagent.bench.retrieval.sim import backproject_depth, bench_sim, overlap_fractions, view_cache_figures
from edgeagent.console import say

HELP = "recall@k of the global descriptor on the synthetic site and on real photos"

__all__ = [
    "HELP",
    "configure",
    "run",
    "recall_at_k",
    "overlap_fractions",
    "backproject_depth",
    "lund_matches",
    "bench_lund",
    "bench_sim",
    "bench_timing",
    "view_cache_figures",
]


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    p.add_argument("--sim", metavar="DIR", help="simulator output (edgeagent sim generate)")
    p.add_argument("--lund", metavar="DIR", help="folder of overlapping photos, e.g. ../shared/data/lund/images")
    p.add_argument(
        "--work", metavar="DIR", default="/tmp/edgeagent-bench-retrieval", help="cache for the SfM model of --lund"
    )
    p.add_argument("--ref", metavar="REF", help="bundle built from --sim's survey: use its descriptors and re-rank")
    p.add_argument("--k", type=int, default=32, help="VLAD codebook size (default 32, as VladParams)")
    p.add_argument("--pca", type=int, default=0, help="VLAD PCA-whitened dimension (0 = off)")
    p.add_argument("--no-rerank", action="store_true", help="skip the re-ranking figures on --sim")
    p.add_argument("--no-visual-index", action="store_true", help="skip the pycolmap VisualIndex comparison")


def bench_timing(dim: int, n_db: int = 1000, repeats: int = 200, frame: np.ndarray | None = None) -> dict:
    """Median describe time of a 1920x1080 frame (s) and top-3 query time over ``n_db`` descriptors (ms).

    ``frame``: a real camera frame (e.g. the simulator's); default a blurred-noise frame, on which SIFT
    finds its whole keypoint budget (the worst case).
    """
    import cv2

    from edgeagent.retrieval.retriever import top_k_cosine
    from edgeagent.retrieval.vlad import VladDescriptor

    rng = np.random.default_rng(0)
    if frame is None:
        base = rng.integers(0, 255, (135, 240, 3), dtype=np.uint8)
        frame = cv2.GaussianBlur(cv2.resize(base, (1920, 1080), interpolation=cv2.INTER_CUBIC), (0, 0), 2)
    frame = cv2.resize(frame, (1920, 1080), interpolation=cv2.INTER_AREA) if frame.shape[:2] != (1080, 1920) else frame
    v = VladDescriptor()
    v.train([frame])
    v.describe(frame)  # warm-up: first SIFT call allocates its pyramids
    times = []
    for _ in range(7):
        t = time.perf_counter()
        v.describe(frame)
        times.append(time.perf_counter() - t)
    db = rng.standard_normal((n_db, dim)).astype(np.float32)
    db /= np.linalg.norm(db, axis=1, keepdims=True)
    q = db[0].copy()
    # Steady state, as in the daemon: the first calls pay for BLAS thread start-up and page faults.
    for _ in range(50):
        top_k_cosine(db, q, 3)
    qt = []
    for _ in range(repeats):
        t = time.perf_counter()
        top_k_cosine(db, q, 3)
        qt.append(time.perf_counter() - t)
    return {"describe_s": float(np.median(times)), "query_ms": float(np.median(qt) * 1e3), "query_db": n_db, "dim": dim}


def run(args: argparse.Namespace) -> int:
    out: dict = {}
    frame = None
    if args.sim:
        from edgeagent.retrieval.base import load_image_rgb

        first = sorted(Path(args.sim).glob("cameras/*/frames/*.png"))
        frame = load_image_rgb(first[0]) if first else None
    timing = bench_timing(dim=args.k * 128 if not args.pca else args.pca, frame=frame)
    timing["timing_frame"] = "simulator frame" if frame is not None else "blurred noise"
    out.update(timing)
    if args.sim:
        ref = Path(args.ref) if args.ref else None
        proxy = None if ref or args.no_rerank else Path(args.work) / "sim_proxy_ref"
        sim = bench_sim(Path(args.sim), args.k, args.pca, ref, proxy)
        out["sim"] = sim
        out["recall_at_1"], out["recall_at_3"] = sim["recall_at_1"], sim["recall_at_3"]
    if args.lund:
        out["lund"] = bench_lund(Path(args.lund), Path(args.work) / "lund", args.k, args.pca, not args.no_visual_index)
        out.setdefault("recall_at_1", out["lund"]["vlad"]["recall_at_1"])
        out.setdefault("recall_at_3", out["lund"]["vlad"]["recall_at_3"])
    say(json.dumps(out, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0
