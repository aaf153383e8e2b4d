"""Helpers shared by the command modules."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from edgeagent.redact import redact


def add_config(parser: argparse.ArgumentParser, required: bool = True) -> None:
    parser.add_argument("--config", "-c", required=required, metavar="FILE", help="site config (TOML)")


def add_json(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def print_json(obj: Any) -> None:
    """Write one JSON object on stdout (passwords masked)."""
    sys.stdout.write(redact(json.dumps(obj, indent=2, sort_keys=False, default=str)) + "\n")
    sys.stdout.flush()


def say(*parts: Any) -> None:
    """Human-readable text goes to stderr so that stdout stays machine-readable."""
    print(*parts, file=sys.stderr)
