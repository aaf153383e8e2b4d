"""edgeagent survey: UAV photos to a georeferenced reference bundle."""

from __future__ import annotations

import argparse

from edgeagent.commands._common import add_json
from edgeagent.errors import NotImplementedYet

HELP = "build, import or inspect the reference bundle (the UAV survey)"


def configure(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="survey_command", metavar="SUBCOMMAND", required=True)
    b = sub.add_parser("build", help="UAV images -> reference bundle (pycolmap SfM)")
    b.add_argument("--images", required=True, metavar="DIR")
    b.add_argument("--out", required=True, metavar="REF")
    b.add_argument("--georef", metavar="FILE", help="CSV of camera centres (image,x,y,z) or ground control points")
    b.add_argument("--gps", action="store_true", help="georeference from EXIF GPS (local ENU frame)")
    i = sub.add_parser("import", help="import a COLMAP model made elsewhere")
    i.add_argument("--colmap", required=True, metavar="SPARSE_DIR")
    i.add_argument("--images", required=True, metavar="DIR")
    i.add_argument("--out", required=True, metavar="REF")
    i.add_argument("--georef", metavar="FILE")
    n = sub.add_parser("info", help="summary of a reference bundle")
    n.add_argument("ref", metavar="REF")
    add_json(n)


def main(args: argparse.Namespace) -> int:
    raise NotImplementedYet(f"edgeagent survey {args.survey_command}")
