"""edgeagent progress: each element of the as-planned IFC against the site model (docs/progress.md).

Exit status: 0 done, 1 the database cannot be read, 2 a bad argument or IFC file (not IFC, no building
elements, not placed in the site frame, no IFC given), a schedule CSV that cannot be read, or an output
(--csv, --out, --png) whose folder is missing or not writable.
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
    p.add_argument("--png", metavar="FILE", default=None,
                   help="also draw a plan view and an oblique view of the elements coloured by status (PNG)")
    p.add_argument("--schedule", metavar="FILE", default=None,
                   help="plan dates: a CSV GlobalId,planned_date, over the IFC's own IfcTask dates per element "
                        "(default: [progress] schedule)")
    p.add_argument("--as-of", metavar="YYYY-MM-DD", default=None,
                   help="judge behind plan on this date (default: today, UTC)")
    add_json(p)


def main(args: argparse.Namespace) -> int:
    import os
    from pathlib import Path

    from edgeagent.commands._common import print_json, say
    from edgeagent.config import load_config
    from edgeagent.errors import BadInputError
    from edgeagent.progress.report import site_progress, table_lines, write_csv
    from edgeagent.progress.schedule import parse_as_of

    def output(flag: str, value: str | None) -> Path | None:
        # Refused before any work: a missing or unwritable folder, naming the option and the path.
        if not value:
            return None
        path = Path(value)
        if not path.parent.exists():
            raise BadInputError(f"{flag} {path}: folder {path.parent} does not exist")
        if not path.parent.is_dir():
            raise BadInputError(f"{flag} {path}: {path.parent} is not a folder")
        if path.is_dir():
            raise BadInputError(f"{flag} {path}: is a folder, not a file")
        if not os.access(path.parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
            raise BadInputError(f"{flag} {path}: not writable")
        return path

    out, annotated, png = output("--csv", args.csv), output("--out", args.out), output("--png", args.png)
    as_of = parse_as_of(args.as_of)
    cfg = load_config(args.config)
    result = site_progress(cfg, args.ifc, schedule=args.schedule, as_of=as_of)
    doc = result.to_json()
    if png is not None:
        from edgeagent.progress.render import render_site_progress

        doc["png"] = str(render_site_progress(result, png).path)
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
    if png is not None:
        say(f"wrote {doc['png']}")
    return 0
