"""edgeagent progress: each element of the as-planned IFC against the site model (docs/progress.md).

Exit status: 0 done, 1 the database cannot be read, 2 a bad argument or IFC file (not IFC, no building
elements, not placed in the site frame, no IFC given).
"""

from __future__ import annotations

import argparse

from edgeagent.commands._common import add_config, add_json

HELP = "progress against the BIM model: each IFC element built, partly built, not built or unseen"


def configure(p: argparse.ArgumentParser) -> None:
    add_config(p)
    p.add_argument("--ifc", metavar="FILE", default=None,
                   help="the as-planned IFC file (default: [progress] ifc); placed in the site frame by "
                        "[progress] ifc_to_site or its IfcMapConversion to the site frame")
    p.add_argument("--csv", metavar="FILE", default=None, help="also write one row per element, keyed by GlobalId")
    p.add_argument("--out", metavar="FILE", default=None,
                   help="also write a copy of the IFC with Pset_EdgeagentProgress on every judged element")
    add_json(p)


def main(args: argparse.Namespace) -> int:
    from pathlib import Path

    from edgeagent.commands._common import print_json, say
    from edgeagent.config import load_config
    from edgeagent.errors import BadInputError
    from edgeagent.progress.report import site_progress, table_lines, write_csv

    out = Path(args.csv) if args.csv else None
    if out is not None and not out.parent.exists():
        raise BadInputError(f"--csv {out}: folder {out.parent} does not exist")
    annotated = Path(args.out) if args.out else None
    if annotated is not None and not annotated.parent.exists():
        raise BadInputError(f"--out {annotated}: folder {annotated.parent} does not exist")
    cfg = load_config(args.config)
    result = site_progress(cfg, args.ifc)
    doc = result.to_json()
    if annotated is not None:
        from edgeagent.progress.annotate import annotate_ifc

        doc["annotated_ifc"] = str(annotate_ifc(result.plan.path, annotated, result.elements))
    if out is not None:
        doc["csv"] = str(write_csv(result, out))
    if args.json:
        print_json(doc)
        return 0
    for line in table_lines(result):
        say(line)
    if out is not None:
        say(f"wrote {doc['csv']}")
    if annotated is not None:
        say(f"wrote {doc['annotated_ifc']}")
    return 0
