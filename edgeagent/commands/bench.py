"""edgeagent bench: reproducible benchmarks that print figures."""

from __future__ import annotations

import argparse

from edgeagent.errors import NotImplementedYet

HELP = "benchmarks: registration (the paper's Table 1), pipeline, soak"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("which", choices=["registration", "pipeline", "soak"])
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")


def main(args: argparse.Namespace) -> int:
    raise NotImplementedYet(f"edgeagent bench {args.which}")
