"""edgeagent bench pointmap --server URL: a pointmap model on a Triton / KServe v2 server under N concurrent
cameras (threads sharing one :class:`~edgeagent.pointmap.remote.RemotePointmap`, as the daemon's workers do).

Per N: pairs per second over the run, request latency p50/p95 (ms, the round trip with preprocessing, as a
camera waits for it), errors by kind, and the batch sizes the server itself formed (its KServe v2 statistics:
executions per batch size during that run; empty when the server restricts that API).
"""

from __future__ import annotations

import argparse
import json
import os
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from edgeagent.console import say
from edgeagent.errors import PointmapUnavailable

__all__ = ["bench_server", "run_server"]


def _delta(after: dict[int, int], before: dict[int, int]) -> dict[int, int]:
    return {b: n - before.get(b, 0) for b, n in sorted(after.items()) if n - before.get(b, 0) > 0}


def bench_server(url: str, cameras: int, seconds: float, *, timeout_s: float = 30.0, max_in_flight: int = 0,
                 token: str = "") -> dict[str, Any]:
    """``cameras`` threads sending synthetic pairs to ``url`` for ``seconds``; one shared client with
    ``max_in_flight`` slots (0: one per camera). Returns the figures (seconds, milliseconds)."""
    from edgeagent.pointmap.check import synthetic_pair
    from edgeagent.pointmap.remote import RemotePointmap, parse_server_url

    src = RemotePointmap(parse_server_url(url), timeout_s=timeout_s, max_in_flight=max_in_flight or cameras, token=token)
    h, w = src.info.height, src.info.width
    pairs = [synthetic_pair(h, w, seed=i) for i in range(cameras)]
    src.infer(*pairs[0])  # warm: connection, first execution
    before = src.batch_stats()
    lat: list[list[float]] = [[] for _ in range(cameras)]
    errors: dict[str, int] = {}
    lock = threading.Lock()
    gate = threading.Barrier(cameras + 1)
    deadline: list[float] = []

    def camera(i: int) -> None:
        gate.wait()
        while time.perf_counter() < deadline[0]:
            t0 = time.perf_counter()
            try:
                src.infer(*pairs[i])
            except PointmapUnavailable as exc:
                with lock:
                    errors[exc.kind] = errors.get(exc.kind, 0) + 1
                continue
            lat[i].append(1e3 * (time.perf_counter() - t0))

    threads = [threading.Thread(target=camera, args=(i,), daemon=True) for i in range(cameras)]
    for t in threads:
        t.start()
    deadline.append(time.perf_counter() + seconds)
    t_start = time.perf_counter()
    gate.wait()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t_start
    all_ms = np.asarray([v for row in lat for v in row], dtype=np.float64)
    batches = _delta(src.batch_stats(), before)
    executions = sum(batches.values())
    return {
        "server": src.server.label,
        "model": {"height": h, "width": w, "outputs": list(src.info.outputs), "max_batch_size": src.max_batch_size},
        "cameras": cameras,
        "seconds": round(wall, 2),
        "pairs": int(all_ms.size),
        "pairs_per_s": round(all_ms.size / wall, 2),
        "latency_p50_ms": round(float(np.percentile(all_ms, 50)), 2) if all_ms.size else None,
        "latency_p95_ms": round(float(np.percentile(all_ms, 95)), 2) if all_ms.size else None,
        "per_camera_pairs": [len(row) for row in lat],
        "errors": errors,
        "server_batch_sizes": {str(b): n for b, n in batches.items()},
        "server_mean_batch": round(sum(b * n for b, n in batches.items()) / executions, 2) if executions else None,
    }


def run_server(args: argparse.Namespace) -> int:
    """``bench pointmap --server URL --cameras 1,4,16 --seconds S [--json F]``."""
    counts = [int(c) for c in str(args.cameras).split(",") if c.strip()]
    report: dict[str, Any] = {"machine": {"cpus": os.cpu_count(), "load_average_1min": round(os.getloadavg()[0], 2)},
                              "runs": []}
    for n in counts:
        r = bench_server(args.server, n, args.seconds, timeout_s=args.server_timeout)
        r["load_average_1min"] = round(os.getloadavg()[0], 2)
        report["runs"].append(r)
        say(f"bench pointmap --server: {n} camera(s): {r['pairs_per_s']} pairs/s, p50 {r['latency_p50_ms']} ms, "
            f"p95 {r['latency_p95_ms']} ms, server batches {r['server_batch_sizes'] or 'n/a'}, errors {r['errors'] or 0} "
            f"(load {r['load_average_1min']})")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")
        say(f"bench pointmap: wrote {args.json}")
    return 0
