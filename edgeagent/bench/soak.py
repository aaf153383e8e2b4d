"""edgeagent bench soak: the daemon on several cameras: RSS, database size, missed ticks, latency percentiles."""

from __future__ import annotations

import argparse

from edgeagent.errors import NotImplementedYet

HELP = "the daemon on several cameras: RSS, database size, missed ticks, latency percentiles"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")


def run(args: argparse.Namespace) -> int:
    raise NotImplementedYet("edgeagent bench soak")
