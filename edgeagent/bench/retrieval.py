"""edgeagent bench retrieval: recall@k of the global descriptor on the synthetic site and on real photos."""

from __future__ import annotations

import argparse

from edgeagent.errors import NotImplementedYet

HELP = "recall@k of the global descriptor on the synthetic site and on real photos"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")


def run(args: argparse.Namespace) -> int:
    raise NotImplementedYet("edgeagent bench retrieval")
