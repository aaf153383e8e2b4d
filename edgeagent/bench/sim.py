"""edgeagent bench sim: synthetic-site generation time per preset (and SIFT keypoints per survey image).

Generates each requested preset into a temporary folder (or ``--out``), timing the whole run in wall-clock
seconds and CPU seconds, then counts SIFT keypoints in every survey image (the survey's SfM needs them).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

HELP = "synthetic-site generation time per preset"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", action="append", choices=["tiny", "small", "paper"],
                   help="preset to time (repeatable; default: tiny and small)")  # fmt: skip
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=None, metavar="N", help="render threads (default: up to 2)")
    p.add_argument("--out", metavar="DIR", help="keep the generated sites under DIR/<preset> (default: a temp dir)")
    p.add_argument("--no-sift", action="store_true", help="skip counting SIFT keypoints")
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")


def sift_counts(site: Path) -> list[int]:
    """SIFT keypoints (OpenCV defaults) of every survey image of a generated site, in file-name order."""
    import cv2

    sift = cv2.SIFT_create()
    return [len(sift.detect(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), None))
            for f in sorted((site / "survey" / "images").glob("*.jpg"))]  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from edgeagent import __version__
    from edgeagent.console import say
    from edgeagent.sim import generate

    presets = args.preset or ["tiny", "small"]
    results = []
    for preset in presets:
        tmp = None
        if args.out:
            target = Path(args.out) / preset
        else:
            tmp = tempfile.mkdtemp(prefix=f"edgeagent-bench-sim-{preset}-")
            target = Path(tmp) / "site"
        try:
            say(f"bench sim: generating preset {preset} (seed {args.seed}) into {target}")
            cpu0, t0 = time.process_time(), time.monotonic()
            generate(target, preset, args.seed, progress=True, workers=args.workers)
            wall, cpu = time.monotonic() - t0, time.process_time() - cpu0
            meta = json.loads((target / "sim.json").read_text())
            size = sum(f.stat().st_size for f in target.rglob("*") if f.is_file())
            row = {
                "preset": preset,
                "seconds": round(wall, 2),
                "cpu_seconds": round(cpu, 2),
                "survey_images": len(meta["survey"]["images"]),
                "survey_size": [meta["survey"]["width"], meta["survey"]["height"]],
                "cameras": len(meta["cameras"]),
                "frames": sum(c["n_frames"] for c in meta["cameras"]),
                "frame_size": [meta["cameras"][0]["width"], meta["cameras"][0]["height"]],
                "cloud_points": {str(s["index"]): s["points"] for s in meta["stages"]},
                "disk_mb": round(size / 1e6, 1),
            }
            if not args.no_sift:
                counts = sift_counts(target)
                row["sift_keypoints_min"] = min(counts)
                row["sift_keypoints_median"] = int(sorted(counts)[len(counts) // 2])
            results.append(row)
            say(f"bench sim: {preset}: {wall:.1f} s wall, {cpu:.1f} s CPU, {row['survey_images']} survey images, "
                f"{row['frames']} frames, {row['disk_mb']} MB"
                + (f", SIFT min {row['sift_keypoints_min']} / median {row['sift_keypoints_median']}" if not args.no_sift else ""))  # fmt: skip
        finally:
            if tmp:
                shutil.rmtree(tmp, ignore_errors=True)
    report = {
        "bench": "sim",
        "edgeagent": __version__,
        "cpu_count": os.cpu_count(),
        "load_avg_1min": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
        "results": results,
    }
    sys.stdout.write(json.dumps(report, indent=2) + "\n")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")
    return 0
