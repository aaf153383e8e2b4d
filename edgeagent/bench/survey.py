"""edgeagent bench survey: reference bundle build and load times."""

from __future__ import annotations

import argparse

from edgeagent.errors import NotImplementedYet

HELP = "reference bundle build and load times"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")


def run(args: argparse.Namespace) -> int:
    raise NotImplementedYet("edgeagent bench survey")
