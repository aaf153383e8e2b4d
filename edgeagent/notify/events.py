"""What a notification says: the JSON of one event and of one camera's state, as pure functions."""

from __future__ import annotations

import re
from collections.abc import Sequence
from datetime import UTC, datetime
from typing import Any

from edgeagent.redact import mask_url
from edgeagent.store.records import Alarm, OutboxEvent

__all__ = ["SEVERITY_RANK", "event_payload", "state_payload", "sink_name", "topic_safe", "AGENT_SEGMENT"]

#: Severities in rising order; ``min_severity`` passes an event whose rank is at least its own.
SEVERITY_RANK = {"info": 0, "warning": 1, "critical": 2}
#: The topic segment of agent-wide alarms (``store_failing``), where a camera's name would be.
AGENT_SEGMENT = "_agent"


def topic_safe(name: str) -> str:
    """``name`` as one MQTT topic level: ``/``, ``#``, ``+``, spaces and control characters become ``_``
    (``"Site A/North"`` -> ``"Site_A_North"``); an empty name becomes ``_``."""
    return re.sub(r"[/#+\s\x00-\x1f]", "_", name) or "_"


def _iso(t: float) -> str:
    return datetime.fromtimestamp(t, tz=UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")[:-4] + "Z"


def event_payload(ev: OutboxEvent, site: str) -> dict[str, Any]:
    """The JSON object every sink receives for one event (``time`` UNIX s, ``time_iso`` UTC)."""
    return {
        "id": ev.event_id,
        "seq": ev.seq,
        "site": site,
        "camera": ev.camera,
        "kind": ev.kind,
        "state": ev.state,
        "severity": ev.severity,
        "message": ev.message,
        "time": ev.time,
        "time_iso": _iso(ev.time),
        "alarm_id": ev.alarm_id,
        "metrics": ev.metrics,
    }


def state_payload(camera: str | None, site: str, active: Sequence[Alarm], now: float) -> dict[str, Any]:
    """One camera's (None: the agent's) retained state: its worst active severity (``ok`` when none) and
    its active alarms."""
    mine = sorted((a for a in active if a.camera == camera), key=lambda a: (a.raised, a.id))
    worst = max(mine, key=lambda a: SEVERITY_RANK.get(a.severity, 0)).severity if mine else "ok"
    return {
        "site": site,
        "camera": camera,
        "severity": worst,
        "active": [{"kind": a.kind, "severity": a.severity, "message": a.message, "raised": a.raised,
                    "acknowledged": a.acknowledged is not None} for a in mine],
        "updated": now,
    }


def sink_name(kind: str, url: str, name: str = "") -> str:
    """The sink's label in logs and metrics and its key in the outbox cursors: ``[[notify]] name`` when set,
    else ``kind:URL`` with every secret masked (:func:`~edgeagent.redact.mask_url`: passwords, secret
    parameters, opaque path tokens)."""
    return name or f"{kind}:{mask_url(url)}"
