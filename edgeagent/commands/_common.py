"""Helpers shared by the command modules."""

from __future__ import annotations

import argparse

from edgeagent.console import print_json, say

__all__ = ["add_config", "add_json", "print_json", "say"]


def add_config(parser: argparse.ArgumentParser, required: bool = True) -> None:
    parser.add_argument("--config", "-c", required=required, metavar="FILE", help="site config (TOML)")


def add_json(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
