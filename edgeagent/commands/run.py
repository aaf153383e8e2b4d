"""edgeagent run: the daemon (systemd ExecStart)."""

from __future__ import annotations

import argparse

from edgeagent.commands._common import add_config, say

HELP = "run the daemon: cameras to registered clouds in SQLite, with alarms"


def configure(p: argparse.ArgumentParser) -> None:
    add_config(p)
    p.add_argument("--validate-config", action="store_true", help="check the config, print 'ok' or every problem, exit 2 on any")


def main(args: argparse.Namespace) -> int:
    from edgeagent.config import load_config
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
    return run_daemon(args.config, log_level=getattr(args, "log_level", None))


def run_daemon(config_path: str, *, log_level: str | None = None) -> int:
    """Load the config and run :class:`edgeagent.agent.Agent` until SIGTERM/SIGINT; 0 on a clean stop.

    The process leaves within the agent's stop timeout even if a registration thread is still inside a
    long native call (ONNX Runtime, pycolmap): those threads cannot be interrupted, and systemd must
    see the stop promptly.
    """
    import logging
    import os
    import sys
    import threading

    from edgeagent.config import load_config
    from edgeagent.daemon import Agent
    from edgeagent.logs import setup_logging

    cfg = load_config(config_path)
    if log_level is None:
        setup_logging(cfg.logging.level)
    code = Agent(cfg).run()
    stragglers = [t for t in threading.enumerate() if t is not threading.main_thread() and t.is_alive() and not t.daemon]
    if stragglers:
        logging.getLogger("edgeagent").warning("leaving %d busy worker thread(s) behind at exit", len(stragglers))
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code
