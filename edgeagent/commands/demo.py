"""edgeagent demo: the whole system on the synthetic site."""

from __future__ import annotations

import argparse
from pathlib import Path

from edgeagent.commands._common import add_json, print_json

HELP = "run the whole system on the synthetic site (RTSP, agent, dashboard)"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--headless", action="store_true", help="print a status line every few seconds instead of the dashboard")
    p.add_argument("--minutes", type=float, default=2.0, help="how long the daemon runs (default 2)")
    p.add_argument("--pointmap", choices=["none", "simulated"], default="none", help="none: pnp (default); simulated: 2dfm-ransac on the simulated pointmap model")
    p.add_argument("--preset", choices=["tiny", "small"], default="small", help="synthetic site size (default small)")
    p.add_argument("--seed", type=int, default=0, help="the synthetic site's seed (default 0)")
    p.add_argument("--sim", metavar="DIR", help="a site made elsewhere (edgeagent sim generate) instead of the cached preset")
    p.add_argument("--reference", metavar="REF", help="its reference bundle (default: built from --sim's survey and cached)")
    p.add_argument("--state-dir", default="state/demo", metavar="DIR", help="caches, database and exports (default state/demo)")
    add_json(p)


def main(args: argparse.Namespace) -> int:
    import sys
    from dataclasses import asdict

    from edgeagent.demo import DemoOptions, format_summary, run_demo

    if args.reference and not args.sim:
        from edgeagent.errors import BadInputError

        raise BadInputError("--reference needs --sim: the bundle must be of the site the demo streams")
    opts = DemoOptions(state_dir=Path(args.state_dir), minutes=args.minutes, headless=args.headless, pointmap=args.pointmap,
                       preset=args.preset, seed=args.seed, sim=Path(args.sim) if args.sim else None,
                       reference=Path(args.reference) if args.reference else None)
    summary = run_demo(opts)
    print(format_summary(summary), file=sys.stderr if args.json else sys.stdout)
    if args.json:
        print_json(asdict(summary))
    return 0 if any(c["ok"] for c in summary.registrations.values()) else 1
