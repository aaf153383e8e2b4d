"""edgeagent register: register one image end to end."""

from __future__ import annotations

import argparse

from edgeagent.commands._common import add_json
from edgeagent.errors import NotImplementedYet

HELP = "register one camera image against the reference bundle"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--reference", required=True, metavar="REF")
    p.add_argument("--image", required=True, metavar="IMG")
    p.add_argument("--method", choices=["pnp", "2dfm-ransac"], default="pnp")
    p.add_argument("--model", metavar="M.onnx")
    p.add_argument("--out", metavar="CLOUD.ply")
    add_json(p)


def main(args: argparse.Namespace) -> int:
    raise NotImplementedYet("edgeagent register")
