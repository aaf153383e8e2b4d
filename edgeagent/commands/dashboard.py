"""edgeagent dashboard: the Textual TUI (reads the database only).

Exit status: 0 quit, 2 a bad argument or a terminal too small to draw in (edgeagent.tui.terminal).
``--serve HOST:PORT`` serves the same app, read-only, to web browsers (textual-serve) until Ctrl+C.
"""

from __future__ import annotations

import argparse
import os

from edgeagent.commands._common import add_config

HELP = "terminal dashboard: per-camera status, registrations and alarms"


def configure(p: argparse.ArgumentParser) -> None:
    add_config(p)
    p.add_argument("--refresh", type=float, default=1.0, metavar="S", help="seconds between database polls (default 1)")
    p.add_argument("--history-days", type=float, default=7.0, metavar="N",
                   help="how far back the alarm history (key h) goes, days (default 7)")
    p.add_argument("--read-only", action="store_true", help="change nothing: 'a' (acknowledge) and 'e' (export) say so")
    p.add_argument("--serve", metavar="HOST:PORT",
                   help="serve the dashboard to web browsers (read-only, one app per browser tab; textual-serve), "
                        "e.g. 127.0.0.1:8080")
    p.add_argument("--allow-remote", action="store_true",
                   help="with --serve: accept a non-loopback address (anyone who reaches it sees the site)")


def main(args: argparse.Namespace) -> int:
    from edgeagent.config import load_config
    from edgeagent.errors import BadInputError
    from edgeagent.tui.terminal import terminal_size, too_small

    if not args.refresh > 0:
        raise BadInputError(f"--refresh must be a positive number of seconds, got {args.refresh!r}")
    if not args.history_days > 0:
        raise BadInputError(f"--history-days must be a positive number of days, got {args.history_days!r}")
    cfg = load_config(args.config)
    if args.serve:
        return serve(cfg, args)
    if args.read_only and os.environ.get("TEXTUAL_DRIVER", "").endswith(":WebDriver"):
        _die_with_server()
    size = terminal_size()
    problem = None if size is None else too_small(*size)
    if problem:
        # Before the app's import: its image widget probes the cell size there and divides by the columns.
        raise BadInputError(f"dashboard: {problem}")
    from edgeagent.tui.app import DashboardApp

    app = DashboardApp(cfg, refresh_s=args.refresh, history_days=args.history_days, read_only=args.read_only)
    app.run()
    return int(app.return_code or 0)


def _die_with_server() -> None:
    """A browser tab's app (started by ``--serve``'s server, which it replaced its shell for) ends when the
    server does, even by ``kill -9``: an orphaned app whose page is gone would spin on its dead pipe."""
    import ctypes
    import signal

    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:  # the server was gone before prctl took effect
        os._exit(0)


def serve(cfg, args: argparse.Namespace) -> int:
    """The browser view: textual-serve runs ``edgeagent dashboard --read-only`` for each browser tab that
    connects and streams it over a websocket. Loopback only unless ``--allow-remote`` (then a WARNING):
    the page has no login of its own; put it behind the site's reverse proxy for that."""
    import logging
    import shlex
    import sys
    from pathlib import Path

    from edgeagent.config import is_loopback_host, parse_listen
    from edgeagent.errors import BadInputError, ConfigError

    try:
        host, port = parse_listen(args.serve)
    except (ConfigError, ValueError) as exc:
        raise BadInputError(f"--serve {args.serve!r}: {exc}") from None
    if not is_loopback_host(host):
        if not args.allow_remote:
            raise BadInputError(f"--serve {args.serve}: {host} is not a loopback address; the page has no login, so "
                                "add --allow-remote to serve it to the network anyway (or use 127.0.0.1)")
        logging.getLogger("edgeagent").warning("dashboard: serving on %s:%d, beyond this machine, without a login", host, port)
    try:
        from textual_serve.server import Server
    except ImportError:
        raise BadInputError("--serve needs textual-serve (pip install textual-serve; scripts/setup.sh installs it)") from None
    config = str(Path(args.config).absolute()) if args.config else str(Path(cfg.source).absolute())
    # exec: the shell textual-serve starts the app with becomes the app, whose parent is then this server
    # (it dies with it: _die_with_server).
    command = "exec " + shlex.join([sys.executable, "-m", "edgeagent", "dashboard", "--config", config, "--read-only",
                                    "--refresh", f"{args.refresh:g}", "--history-days", f"{args.history_days:g}"])
    print(f"dashboard: serving read-only on http://{host}:{port}/ (Ctrl+C stops)", file=sys.stderr, flush=True)
    Server(command, host=host, port=port, title=f"edgeagent · {cfg.site.name or 'site'}").serve()
    return 0
