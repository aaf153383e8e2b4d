"""edgeagent demo: the whole system on the synthetic site."""

from __future__ import annotations

import argparse

from edgeagent.commands._common import say

HELP = "run the whole system on the synthetic site (RTSP, agent, dashboard)"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--headless", action="store_true", help="print status lines instead of the dashboard")
    p.add_argument("--minutes", type=float, default=3.0)


def main(args: argparse.Namespace) -> int:
    from edgeagent.doctor import format_table, run_checks

    print(format_table(run_checks()))
    say("edgeagent demo: the demo is not built yet; the checks above show what this machine has.")
    return 1
