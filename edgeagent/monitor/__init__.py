"""monitor stage: alarms with hysteresis (docs/alarms.md).

Pure rules in :mod:`~edgeagent.monitor.rules`, the hysteresis step in :mod:`~edgeagent.monitor.hysteresis`,
per-camera state in :class:`~edgeagent.monitor.monitor.AlarmMonitor`, store writes in
:mod:`~edgeagent.monitor.sink`.
"""

from edgeagent.monitor.monitor import (
    KINDS,
    SEVERITY,
    AlarmEvent,
    AlarmMonitor,
    BaselineEvent,
    Event,
    StreamObservation,
)
from edgeagent.monitor.sink import reconcile, write_events

__all__ = [
    "AlarmMonitor",
    "AlarmEvent",
    "BaselineEvent",
    "Event",
    "StreamObservation",
    "KINDS",
    "SEVERITY",
    "write_events",
    "reconcile",
]
