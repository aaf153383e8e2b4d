"""edgeagent dashboard: the Textual TUI (reads the database only).

Exit status: 0 quit, 2 a bad argument or a terminal too small to draw in (edgeagent.tui.terminal).
"""

from __future__ import annotations

import argparse

from edgeagent.commands._common import add_config

HELP = "terminal dashboard: per-camera status, registrations and alarms"


def configure(p: argparse.ArgumentParser) -> None:
    add_config(p)
    p.add_argument("--refresh", type=float, default=1.0, metavar="S", help="seconds between database polls (default 1)")
    p.add_argument("--history-days", type=float, default=7.0, metavar="N",
                   help="how far back the alarm history (key h) goes, days (default 7)")


def main(args: argparse.Namespace) -> int:
    from edgeagent.config import load_config
    from edgeagent.errors import BadInputError
    from edgeagent.tui.terminal import terminal_size, too_small

    if not args.refresh > 0:
        raise BadInputError(f"--refresh must be a positive number of seconds, got {args.refresh!r}")
    if not args.history_days > 0:
        raise BadInputError(f"--history-days must be a positive number of days, got {args.history_days!r}")
    cfg = load_config(args.config)
    size = terminal_size()
    problem = None if size is None else too_small(*size)
    if problem:
        # Before the app's import: its image widget probes the cell size there and divides by the columns.
        raise BadInputError(f"dashboard: {problem}")
    from edgeagent.tui.app import DashboardApp

    app = DashboardApp(cfg, refresh_s=args.refresh, history_days=args.history_days)
    app.run()
    return int(app.return_code or 0)
