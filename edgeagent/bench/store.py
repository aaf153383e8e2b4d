"""edgeagent bench store: registration+cloud write latency, retention and reopen times (see edgeagent/store/bench.py)."""

from edgeagent.store.bench import HELP, configure, run

__all__ = ["HELP", "configure", "run"]
