"""edgeagent export: the latest site cloud as PLY or LAS."""

from __future__ import annotations

import argparse

from edgeagent.commands._common import add_config, add_json
from edgeagent.errors import NotImplementedYet

HELP = "export the latest site cloud (PLY or LAS) from the newest clouds"


def configure(p: argparse.ArgumentParser) -> None:
    add_config(p)
    p.add_argument("--out", required=True, metavar="FILE", help="output file")
    p.add_argument("--format", choices=["ply", "las"], default=None, help="default: from the file name")
    p.add_argument("--voxel", type=float, default=None, metavar="M", help="voxel size for downsampling (m)")
    p.add_argument("--camera", action="append", default=None, metavar="NAME", help="only these cameras (repeatable)")
    add_json(p)


def main(args: argparse.Namespace) -> int:
    raise NotImplementedYet("edgeagent export")
