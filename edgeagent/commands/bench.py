"""edgeagent bench: reproducible benchmarks that print figures.

Each benchmark is a module ``edgeagent/bench/<name>.py`` with ``HELP``, ``configure(parser)`` and
``run(args) -> int`` (heavy imports inside ``run``).
"""

from __future__ import annotations

import argparse
import importlib

HELP = "benchmarks that print figures: registration (the paper's Table 1), retrieval, pointmap, sim, survey, store, pipeline, soak, dense, dashboard, changes, conditions, holdout, progress"

#: Benchmark names, each a module in edgeagent/bench/.
BENCHES = ("registration", "retrieval", "pointmap", "sim", "survey", "store", "pipeline", "soak", "dense", "dashboard", "changes",
           "conditions", "holdout", "progress")


def configure(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="bench", metavar="BENCH", required=True)
    for name in BENCHES:
        module = importlib.import_module(f"edgeagent.bench.{name}")
        b = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.configure(b)
        b.set_defaults(_bench=module)


def main(args: argparse.Namespace) -> int:
    return int(args._bench.run(args) or 0)
