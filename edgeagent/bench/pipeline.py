"""edgeagent bench pipeline: per-stage latency of the whole frame pipeline.

One camera of the simulated site is read from its video file by the real capture reader (grabber child
process, frame checks), and the daemon's own per-frame path (:meth:`edgeagent.daemon.Agent.process_tick`:
retrieval with the per-camera view cache, registration, the SQLite write, alarms) runs ``--frames``
times, one frame after the other, without the scheduler. Printed: per-stage latency percentiles (ms)
and registrations per status. ``--method 2dfm-ransac`` uses the simulated pointmap model (synthetic
site only; timings then exclude a real network's inference).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from edgeagent.bench.methods import daemon_path, ground_truth_flag

HELP = "per-stage latency of the whole frame pipeline"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", type=int, default=10, help="frames pushed through the pipeline (default 10)")
    p.add_argument("--method", choices=["pnp", "2dfm-ransac"], default="pnp")
    p.add_argument("--preset", choices=["tiny", "small"], default="tiny", help="simulator preset (generated and cached)")
    p.add_argument("--sim", metavar="DIR", help="an existing simulated site instead of the cached preset")
    p.add_argument("--reference", metavar="REF", help="its reference bundle (default: built from the sim and cached)")
    p.add_argument("--camera", help="which sim camera (default: the first)")
    p.add_argument("--cache", metavar="DIR", help="cache of generated sites and bundles (as bench registration)")
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")


def run_pipeline(sim_dir: Path, reference: Path, state_dir: Path, *, frames: int = 10, method: str = "pnp", camera: str | None = None) -> dict[str, Any]:
    """Push ``frames`` frames of one sim camera through the daemon's per-frame path; return the figures."""
    from edgeagent.config import parse_config
    from edgeagent.daemon import Agent

    meta = json.loads((sim_dir / "sim.json").read_text())
    name = camera or meta["cameras"][0]["name"]
    video = sim_dir / "cameras" / name / "video.mp4"
    pointmap = f'[pointmap]\nmodel = "simulated"\nsim_dir = "{sim_dir}"\n' if method == "2dfm-ransac" else ""
    text = (
        f'[site]\nstate_dir = "{state_dir}"\nreference = "{reference}"\n{pointmap}'
        f'[registration]\nmethod = "{method}"\nmin_inliers = 20\n'
        f'[[cameras]]\nname = "{name}"\nurl = "{video}"\ninterval_s = 3600.0\n'
    )
    agent = Agent(parse_config(text, "<bench pipeline>"))
    t0 = time.perf_counter()
    agent.initialise()
    init_s = time.perf_counter() - t0
    agent.start_readers()
    reader = agent.reader(name)
    done = 0
    last = -1
    try:
        while done < frames:
            frame = reader.wait_frame(last, timeout=60.0)
            if frame is None:
                break
            last = frame.index
            agent.process_tick(name)
            done += 1
            sys.stderr.write(f"\rpipeline: {done}/{frames} frames")
            sys.stderr.flush()
    finally:
        sys.stderr.write("\n")
        agent.stop()
    return {
        "sim": str(sim_dir),
        "camera": name,
        "method": method,
        # The daemon's default densify and pose_refine: the label of bench/methods.py.
        "path": daemon_path(method),
        "uses_ground_truth": ground_truth_flag(daemon_path(method)),
        "frames": done,
        "init_s": round(init_s, 2),
        "registrations": agent.camera_counters()[name]["registrations"],
        "latency_ms": agent.metrics.percentiles(),
    }


def run(args: argparse.Namespace) -> int:
    import tempfile

    from edgeagent.bench.registration import _cache_dir, ensure_reference, ensure_sim
    from edgeagent.logs import setup_logging

    cache = _cache_dir(args.cache)
    sim_dir = Path(args.sim) if args.sim else ensure_sim(args.preset, 0, cache)
    reference = Path(args.reference) if args.reference else ensure_reference(sim_dir, cache)
    setup_logging("WARNING")
    doc = run_pipeline(sim_dir, reference, Path(tempfile.mkdtemp(prefix="edgeagent-pipeline-")), frames=args.frames,
                       method=args.method, camera=args.camera)
    print(f"pipeline: {doc['frames']} frames of {doc['camera']} ({doc['method']}), start-up {doc['init_s']} s, "
          f"registrations {doc['registrations']}", file=sys.stderr)
    print("  latency ms (p50 / p90 / p99 / max, n):", file=sys.stderr)
    for stage, p in doc["latency_ms"].items():
        print(f"    {stage:14s} {p['p50']:9.1f} {p['p90']:9.1f} {p['p99']:9.1f} {p['max']:9.1f}  {p['n']}", file=sys.stderr)
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
    return 0
