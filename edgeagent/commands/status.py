"""edgeagent status: the dashboard's information as text.

Exit status: 0 when the agent is running, 3 when it is running but cannot write its database ("running,
store failing since ..."), 1 when it is not (stale or no heartbeat, no daemon holding the lock) or the
database cannot be read, 2 for a bad config, 4 with ``--fail-on warning|critical`` while the agent runs
with an active alarm of that severity or worse (its own code, so a check tells "an alarm" from "not
running"; for Nagios-style checks map 4 to WARNING or CRITICAL as the option asked). ``--json`` prints
one object in every case but a bad config; its per-camera ``state``/``health`` are judged as the text
output judges them (``stale`` when the agent is down or a value is older than its period).
"""

from __future__ import annotations

import argparse

from edgeagent.commands._common import add_config, add_json

HELP = ("one-shot status of the agent, the cameras and the alarms (exit 1 when the agent is not running, 3 when its "
        "store is failing, 4 for an alarm at or above --fail-on)")

#: Exit status with ``--fail-on`` when an alarm of that severity or worse is active.
EXIT_ALARM = 4

#: Severities in rising order (``--fail-on`` counts its own and every one above).
_RANK = {"info": 0, "warning": 1, "critical": 2}


def configure(p: argparse.ArgumentParser) -> None:
    add_config(p)
    add_json(p)
    p.add_argument("--fail-on", choices=("warning", "critical"), default=None,
                   help=f"exit {EXIT_ALARM} while the agent runs with an active alarm of this severity or worse")


def fail_on_exit(code: int, severities: list[str], fail_on: str | None) -> int:
    """The exit status with ``--fail-on``: a running agent (``code`` 0) with an active alarm of severity
    ``fail_on`` or worse exits :data:`EXIT_ALARM`; every other status keeps its code."""
    if code != 0 or fail_on is None:
        return code
    return EXIT_ALARM if any(_RANK.get(s, 0) >= _RANK[fail_on] for s in severities) else 0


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
    intervals = {c.name: c.interval_s for c in cfg.cameras}
    if args.json:
        print_json(status_dict(snap, intervals))
    else:
        print(status_text(snap, cfg.site.name, intervals))
    return fail_on_exit(exit_code(snap), [a.severity for a in snap.active_alarms], getattr(args, "fail_on", None))
