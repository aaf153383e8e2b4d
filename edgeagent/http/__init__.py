"""http room: the daemon's read-only HTTP endpoint (Prometheus ``/metrics``, ``/api/stats``)."""

from edgeagent.http.metrics import AgentCollector, TickHistograms, build_registry, snapshot_dict
from edgeagent.http.server import MetricsServer, parse_listen

__all__ = ["MetricsServer", "parse_listen", "AgentCollector", "TickHistograms", "build_registry", "snapshot_dict"]
