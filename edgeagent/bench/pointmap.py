"""edgeagent bench pointmap: ONNX pointmap inference and mutual-NN matching time per pair."""

from __future__ import annotations

import argparse

from edgeagent.errors import NotImplementedYet

HELP = "ONNX pointmap inference and mutual-NN matching time per pair"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")


def run(args: argparse.Namespace) -> int:
    raise NotImplementedYet("edgeagent bench pointmap")
