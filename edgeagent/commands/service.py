"""edgeagent service: install the systemd unit."""

from __future__ import annotations

import argparse

from edgeagent.errors import NotImplementedYet

HELP = "install the systemd service (renders systemd/edgeagent.service with real paths)"


def configure(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="service_command", metavar="SUBCOMMAND", required=True)
    i = sub.add_parser("install", help="render and install edgeagent.service")
    i.add_argument("--config", metavar="PATH", default="/etc/edgeagent/site.toml")
    i.add_argument("--user", metavar="NAME", default="edgeagent")


def main(args: argparse.Namespace) -> int:
    raise NotImplementedYet(f"edgeagent service {args.service_command}")
