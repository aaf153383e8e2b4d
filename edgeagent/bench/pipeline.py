"""edgeagent bench pipeline: per-stage latency of the whole frame pipeline."""

from __future__ import annotations

import argparse

from edgeagent.errors import NotImplementedYet

HELP = "per-stage latency of the whole frame pipeline"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")


def run(args: argparse.Namespace) -> int:
    raise NotImplementedYet("edgeagent bench pipeline")
