"""Where edgeagent's command-line output goes: one JSON object on stdout, human text on stderr.

A foundation module: the commands and the benches both print through it (a bench is a library that the
CLI calls, so it must not reach back into ``edgeagent.commands``).
"""

from __future__ import annotations

import json
import sys
from typing import Any

from edgeagent.redact import redact

__all__ = ["print_json", "say"]


def print_json(obj: Any) -> None:
    """Write one JSON object on stdout (passwords masked)."""
    sys.stdout.write(redact(json.dumps(obj, indent=2, sort_keys=False, default=str)) + "\n")
    sys.stdout.flush()


def say(*parts: Any) -> None:
    """Human-readable text goes to stderr so that stdout stays machine-readable."""
    print(*parts, file=sys.stderr)
