"""edgeagent run: the daemon (systemd ExecStart)."""

from __future__ import annotations

import argparse

from edgeagent.commands._common import add_config, say
from edgeagent.errors import NotImplementedYet

HELP = "run the daemon: cameras to registered clouds in SQLite, with alarms"


def configure(p: argparse.ArgumentParser) -> None:
    add_config(p)
    p.add_argument("--validate-config", action="store_true", help="check the config, print 'ok' or every problem, exit 2 on any")


def main(args: argparse.Namespace) -> int:
    from edgeagent.config import config_problems, load_config
    from edgeagent.errors import ConfigError

    if args.validate_config:
        try:
            load_config(args.config)
        except ConfigError as exc:
            if exc.problems:
                say(f"{args.config}: {len(exc.problems)} problem(s)")
                for problem in exc.problems:
                    print(problem)
            else:
                print(str(exc))
            return 2
        print("ok")
        return 0
    del config_problems
    raise NotImplementedYet("edgeagent run")
