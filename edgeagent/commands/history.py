"""edgeagent history: the registration metrics of the database, as CSV or JSON, for spreadsheets.

Read-only (it opens the database ``mode=ro``). One row per registration, oldest first: time (ISO-8601
UTC and UNIX seconds), camera, status, reason, method, survey image, counts, inlier ratio, inlier RMSE
(m), scale, camera centre (site frame, m), orientation (degrees) and stage timings (ms).
Exit status: 0 ok, 1 when the database cannot be read, 2 for bad input (config, camera name, --since).
"""

from __future__ import annotations

import argparse
import math
import sys
from datetime import UTC, datetime
from typing import Any

from edgeagent.commands._common import add_config
from edgeagent.errors import BadInputError

HELP = "registration metrics (time, camera, status, inliers, RMSE, scale, centre, timings) as CSV or JSON"


def configure(p: argparse.ArgumentParser) -> None:
    add_config(p)
    p.add_argument("--camera", action="append", default=None, metavar="NAME", help="only these cameras (repeatable)")
    p.add_argument("--since", default=None, metavar="S",
                   help="only registrations from this time on: ISO-8601 (UTC unless it names a zone) or UNIX seconds")
    p.add_argument("--csv", default=None, metavar="FILE", help="write CSV to FILE ('-': stdout); the default")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def parse_since(text: str | None) -> float | None:
    """``--since`` as UNIX seconds: a number is UNIX seconds, anything else an ISO-8601 time (UTC unless
    it has an offset). Raises :class:`BadInputError` naming the value."""
    if text is None:
        return None
    try:
        t = float(text)
    except ValueError:
        try:
            when = datetime.fromisoformat(text.strip())
        except ValueError:
            raise BadInputError(
                f"--since {text!r}: not a time; give ISO-8601 (2026-12-15T08:00:00Z) or UNIX seconds"
            ) from None
        if when.tzinfo is None:
            when = when.replace(tzinfo=UTC)
        return when.timestamp()
    if not math.isfinite(t):
        raise BadInputError(f"--since {text!r}: not a time; give ISO-8601 (2026-12-15T08:00:00Z) or UNIX seconds")
    return t


def read_history(cfg: Any, cameras: list[str] | None = None, since: float | None = None) -> list[dict[str, Any]]:
    """The rows of ``cfg``'s database (read-only): :meth:`edgeagent.store.reader.ReadAPI.history`."""
    from edgeagent.store.reader import StoreReader

    with StoreReader(cfg.database_path) as reader:
        return reader.history(cameras, since=since)


def main(args: argparse.Namespace) -> int:
    from edgeagent.commands._common import print_json, say
    from edgeagent.config import load_config
    from edgeagent.store.reader import write_history_csv

    if args.json and args.csv == "-":
        raise BadInputError("--json and --csv - both write to stdout: give --csv a file name, or drop one of them")
    since = parse_since(args.since)
    cfg = load_config(args.config)
    rows = read_history(cfg, args.camera, since)
    if args.csv not in (None, "-"):
        try:
            with open(args.csv, "w", newline="", encoding="utf-8") as fh:
                write_history_csv(rows, fh)
        except OSError as exc:
            raise BadInputError(f"{args.csv}: cannot write the CSV file: {exc.strerror or exc}") from None
        say(f"{args.csv}: {len(rows)} registration(s)")
    elif not args.json:
        write_history_csv(rows, sys.stdout)
    if args.json:
        print_json({"database": str(cfg.database_path), "cameras": args.camera or [], "since": since,
                    "count": len(rows), "rows": rows})
    return 0
