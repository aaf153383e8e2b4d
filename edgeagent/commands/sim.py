"""edgeagent sim: the synthetic construction site with ground truth."""

from __future__ import annotations

import argparse

from edgeagent.errors import NotImplementedYet

HELP = "generate the synthetic construction site (survey images, camera videos, ground truth)"


def configure(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="sim_command", metavar="SUBCOMMAND", required=True)
    g = sub.add_parser("generate", help="render a synthetic site")
    g.add_argument("--out", required=True, metavar="DIR")
    g.add_argument("--preset", choices=["tiny", "small", "paper"], default="small")
    g.add_argument("--seed", type=int, default=0)


def main(args: argparse.Namespace) -> int:
    raise NotImplementedYet(f"edgeagent sim {args.sim_command}")
