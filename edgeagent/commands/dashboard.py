"""edgeagent dashboard: the Textual TUI (reads the database only)."""

from __future__ import annotations

import argparse

from edgeagent.commands._common import add_config
from edgeagent.errors import NotImplementedYet

HELP = "terminal dashboard: per-camera status, registrations and alarms"


def configure(p: argparse.ArgumentParser) -> None:
    add_config(p)


def main(args: argparse.Namespace) -> int:
    raise NotImplementedYet("edgeagent dashboard")
