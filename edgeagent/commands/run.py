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
            cfg = load_config(args.config)
        except ConfigError as exc:
            if exc.problems:
                say(f"{args.config}: {len(exc.problems)} problem(s)")
                for problem in exc.problems:
                    print(problem)
            else:
                print(str(exc))
            return 2
        warnings = config_warnings(cfg)
        for w in warnings:
            print(f"warning: {w}")
        print("ok" if not warnings else f"ok, with {len(warnings)} warning(s): the daemon will not start until they are fixed")
        return 0
    return run_daemon(args.config, log_level=getattr(args, "log_level", None))


def config_warnings(cfg) -> list[str]:
    """What a valid config still lacks for ``run`` to start: the files it names (``--validate-config``
    checks the text; this looks at the disk, as ``doctor`` does in full)."""
    from pathlib import Path

    out = []
    ref = cfg.site.reference
    if not ref:
        out.append("site.reference is empty: build the survey's bundle with `edgeagent survey build` and name it there")
    elif not (Path(ref) / "reference.json").is_file():
        out.append(f"site.reference = {ref!r}: {Path(ref) / 'reference.json'} not found")
    model = cfg.pointmap.model
    if model not in ("none", "simulated") and "://" not in model and not Path(model).is_file():
        out.append(f"pointmap.model = {model!r}: file not found")
    if not cfg.cameras:
        out.append("no [[cameras]]: the daemon would have nothing to do")
    return out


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
