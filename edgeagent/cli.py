"""Thin command line: parses arguments and calls one library function per command.

Each command lives in ``edgeagent/commands/<name>.py`` with ``HELP``, ``configure(parser)`` and
``main(args) -> int``; those modules import heavy dependencies inside ``main`` only, so that
``edgeagent --help`` stays fast. A command line that names a command gets the parser of that command only
(:func:`build_parser` with ``argv``): the others' modules (``bench`` imports every benchmark) are not
imported, so a one-shot command (``edgeagent progress``) does not pay for them. ``--json`` output is one JSON object on stdout; human text goes to stderr.
Exit codes: 0 ok, 1 runtime failure, 2 bad input.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from edgeagent import __version__
from edgeagent.errors import EdgeAgentError
from edgeagent.logs import setup_logging
from edgeagent.redact import redact

__all__ = ["COMMANDS", "build_parser", "main"]

#: Top-level commands, in the order ``--help`` lists them (README.md, "Commands").
COMMANDS = (
    "run",
    "dashboard",
    "status",
    "export",
    "changes",
    "progress",
    "history",
    "survey",
    "register",
    "model",
    "sim",
    "bench",
    "demo",
    "service",
    "doctor",
)


def _command_named(argv: Sequence[str]) -> str | None:
    """The command ``argv`` names (its first word that is no top-level option, ``--log-level``'s value skipped),
    when it is one of :data:`COMMANDS`; else None."""
    skip = False
    for word in argv:
        if skip:
            skip = False
        elif word == "--log-level":
            skip = True
        elif not word.startswith("-"):
            return word if word in COMMANDS else None
        elif word in ("-h", "--help", "--version"):
            return None
    return None


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The parser of every command; with ``argv`` naming one, of that command only (module docstring)."""
    named = _command_named(argv) if argv is not None else None
    parser = argparse.ArgumentParser(
        prog="edgeagent",
        description="Registered, metric 3D point clouds of a construction site from its surveillance cameras.",
    )
    parser.add_argument("--version", action="version", version=f"edgeagent {__version__}")
    parser.add_argument("--log-level", default=None, choices=["DEBUG", "INFO", "WARNING", "ERROR"], help="log level (default: from the config, else INFO)")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS if named is None else (named,):
        module = importlib.import_module(f"edgeagent.commands.{name}")
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.configure(p)
        p.set_defaults(_module=module)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    setup_logging(args.log_level or "INFO")
    try:
        return int(args._module.main(args) or 0)
    except EdgeAgentError as exc:
        if args.debug:
            logging.getLogger("edgeagent").exception("error")
        print(f"edgeagent: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("edgeagent: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # an unexpected failure: one line, the traceback only with --debug
        if args.debug:
            raise
        print(f"edgeagent: error: {redact(f'{type(exc).__name__}: {exc}')} (run with --debug for the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
