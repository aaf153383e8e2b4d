"""edgeagent sim: the synthetic construction site with ground truth."""

from __future__ import annotations

import argparse

from edgeagent.commands._common import add_json, print_json, say

HELP = "generate the synthetic construction site (survey images, camera videos, ground truth)"


def configure(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="sim_command", metavar="SUBCOMMAND", required=True)
    g = sub.add_parser("generate", help="render a synthetic site (layout: docs/sim.md)")
    g.add_argument("--out", required=True, metavar="DIR", help="output folder (created; a previous site is replaced)")
    g.add_argument("--preset", choices=["tiny", "small", "small-removal", "paper"], default="small")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--workers", type=int, default=None, metavar="N", help="render threads (default: up to 2)")
    g.add_argument("--distortion", type=float, default=0.0, metavar="K1",
                   help="radial distortion k1 of the crane cameras (COLMAP SIMPLE_RADIAL; default 0: pinhole)")
    g.add_argument("--conditions", default=None, metavar="SPEC",
                   help="live frames over times of day and weather: 'all' or a comma list of clear, low-sun, "
                        "overcast, dusk, night, night-dark, fog, substream (default: the seeded sun; the survey never changes)")
    g.add_argument("--lens", choices=["pinhole", "wide"], default="pinhole",
                   help="crane-camera lenses: wide = each camera its own wide-angle radial distortion (k1, k2)")
    g.add_argument("--gps-error", default="consumer", metavar="MODEL",
                   help="survey EXIF GPS error: consumer (default: a non-RTK drone, docs/sim.md), exact (the GT "
                        "centres), or consumer,key=value,... e.g. consumer,jumps=2,stale=0,bias_xy=0")
    g.add_argument("--busy", action="store_true",
                   help="workers, trucks, an excavator, the crane's hook and load and a parked van move through the "
                        "crane cameras' frames, with per-frame masks (docs/sim.md \"A busy site\"); survey unchanged")
    g.add_argument("--interval", type=float, default=None, metavar="S",
                   help="seconds between a camera's frames (default: the preset's 0.5): a site seen at a real capture "
                        "interval over hours; frame times and the busy site's actors run on it")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    add_json(g)


def main(args: argparse.Namespace) -> int:
    import json
    import time
    from pathlib import Path

    from edgeagent.errors import BadInputError
    from edgeagent.sim import generate
    from edgeagent.sim.gps import parse_gps_error

    try:
        gps_error = parse_gps_error(args.gps_error)
    except ValueError as exc:
        raise BadInputError(f"--gps-error {args.gps_error!r}: {exc}") from None
    t0 = time.monotonic()
    out = generate(Path(args.out), args.preset, args.seed, progress=not args.quiet, workers=args.workers,
                   distortion=args.distortion, gps_error=gps_error, conditions=args.conditions, lens=args.lens,
                   busy=args.busy, interval_s=args.interval)
    seconds = time.monotonic() - t0
    meta = json.loads((out / "sim.json").read_text())
    summary = {
        "out": str(out),
        "preset": args.preset,
        "seed": args.seed,
        "distortion": args.distortion,
        "gps_faults": meta["survey"]["exif"]["gps_faults"],
        "seconds": round(seconds, 2),
        "survey_images": len(meta["survey"]["images"]),
        "cameras": {c["name"]: c["n_frames"] for c in meta["cameras"]},
        "stages": [s["index"] for s in meta["stages"]],
    }
    if args.json:
        print_json(summary)
    else:
        cams = ", ".join(f"{k} ({v} frames)" for k, v in summary["cameras"].items())
        say(f"sim: {args.preset} site (seed {args.seed}) in {out}: {summary['survey_images']} survey images, "
            f"cameras {cams}; {seconds:.1f} s")
    return 0
