"""edgeagent bench registration: 2DFM-RANSAC vs FPFH-RANSAC, FGR, ICP and pnp on the synthetic site (the paper's Table 1)."""

from __future__ import annotations

import argparse

from edgeagent.errors import NotImplementedYet

HELP = "2DFM-RANSAC vs FPFH-RANSAC, FGR, ICP and pnp on the synthetic site (the paper's Table 1)"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")


def run(args: argparse.Namespace) -> int:
    raise NotImplementedYet("edgeagent bench registration")
