"""edgeagent model: check pointmap models against the pointmap/1 contract."""

from __future__ import annotations

import argparse

from edgeagent.commands._common import add_json
from edgeagent.errors import NotImplementedYet

HELP = "check an ONNX pointmap model against the pointmap/1 contract"


def configure(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="model_command", metavar="SUBCOMMAND", required=True)
    c = sub.add_parser("check", help="validate a model and time one inference")
    c.add_argument("model", metavar="MODEL.onnx")
    add_json(c)


def main(args: argparse.Namespace) -> int:
    raise NotImplementedYet(f"edgeagent model {args.model_command}")
