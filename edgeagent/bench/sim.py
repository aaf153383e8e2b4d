"""edgeagent bench sim: synthetic-site generation time per preset."""

from __future__ import annotations

import argparse

from edgeagent.errors import NotImplementedYet

HELP = "synthetic-site generation time per preset"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")


def run(args: argparse.Namespace) -> int:
    raise NotImplementedYet("edgeagent bench sim")
