"""edgeagent status: the dashboard's information as text.

Exit status: 0 when the agent is running, 3 when it is running but cannot write its database ("running,
store failing since ..."), 1 when it is not (stale or no heartbeat, no daemon holding the lock) or the
database cannot be read, 2 for a bad config. ``--json`` prints one object in every one of those cases but
the last.
"""

from __future__ import annotations

import argparse

from edgeagent.commands._common import add_config, add_json

HELP = "one-shot status of the agent, the cameras and the alarms (exit 1 when the agent is not running, 3 when its store is failing)"


def configure(p: argparse.ArgumentParser) -> None:
    add_config(p)
    add_json(p)


def main(args: argparse.Namespace) -> int:
    from edgeagent.commands._common import print_json
    from edgeagent.config import load_config
    from edgeagent.errors import StoreError
    from edgeagent.tui.report import exit_code, read_status, status_dict, status_text

    cfg = load_config(args.config)
    try:
        snap = read_status(cfg)
    except StoreError as exc:
        if not args.json:
            raise
        print_json({"database": str(cfg.database_path), "running": False, "error": str(exc)})
        return 1
    if args.json:
        print_json(status_dict(snap))
    else:
        print(status_text(snap, cfg.site.name))
    return exit_code(snap)
