"""edgeagent status: the dashboard's information as text."""

from __future__ import annotations

import argparse

from edgeagent.commands._common import add_config, add_json
from edgeagent.errors import NotImplementedYet

HELP = "one-shot status of the agent, the cameras and the alarms"


def configure(p: argparse.ArgumentParser) -> None:
    add_config(p)
    add_json(p)


def main(args: argparse.Namespace) -> int:
    raise NotImplementedYet("edgeagent status")
