"""edgeagent doctor: checks dependencies, model, reference, state dir."""

from __future__ import annotations

import argparse

from edgeagent.commands._common import add_config, add_json, print_json

HELP = "check dependencies, ONNX Runtime providers, the model, the reference bundle and the state dir"


def configure(p: argparse.ArgumentParser) -> None:
    add_config(p, required=False)
    add_json(p)


def main(args: argparse.Namespace) -> int:
    from edgeagent.config import load_config
    from edgeagent.doctor import format_table, run_checks

    cfg = load_config(args.config) if args.config else None
    checks = run_checks(cfg)
    failed = [c for c in checks if c.required and not c.ok]
    if args.json:
        print_json({"ok": not failed, "checks": [c.__dict__ for c in checks]})
    else:
        print(format_table(checks))
        print("all required checks passed" if not failed else f"{len(failed)} required check(s) failed: " + ", ".join(c.what for c in failed))
    return 1 if failed else 0
