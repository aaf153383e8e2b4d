"""What a notification says: the JSON of one event and of one camera's state, as pure functions."""

from __future__ import annotations

import re
from collections.abc import Sequence
from datetime import UTC, datetime
from typing import Any

from edgeagent.redact import mask_url
from edgeagent.store.records import Alarm, OutboxEvent

__all__ = ["SEVERITY_RANK", "event_payload", "state_payload", "stats_payload", "discovery_configs", "sink_name", "topic_safe",
           "AGENT_SEGMENT"]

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


def stats_payload(view: Any, site: str, now: float) -> dict[str, Any]:
    """One camera's retained stats (``<prefix>/<site>/<camera>/stats``) from its judged dashboard view
    (:class:`edgeagent.store.freshness.CameraView`): what a home-automation bridge or a site display
    plots. ``state``/``health`` say ``stale`` when the values may no longer hold, as ``status --json``."""
    r = view.row
    return {
        "site": site,
        "camera": r.name,
        "state": view.state,
        "health": view.health,
        "fresh": view.stream == "fresh" and view.registration == "fresh",
        "drift_m": r.drift_m,
        "drift_deg": r.drift_deg,
        "inlier_rmse_m": r.inlier_rmse_m,
        "inliers": r.n_inliers,
        "fps": r.fps,
        "last_frame": None if r.last_frame_age_s is None else now - r.last_frame_age_s,
        "last_registration": None if r.reg_age_s is None else now - r.reg_age_s,
        "last_status": r.reg_status,
        "points": r.cloud_points,
        "active_alarms": r.active_alarms,
        "updated": now,
    }


def discovery_configs(camera: str, site: str, *, discovery_prefix: str, state_topic: str, stats_topic: str,
                      availability_topic: str, version: str) -> list[tuple[str, dict[str, Any]]]:
    """Home Assistant MQTT discovery for one camera (``(topic, config)`` pairs, published retained): a
    ``problem`` binary sensor on the camera's state topic (on while any alarm of it is active) and drift
    sensors (m, degrees) on its stats topic, all unavailable while the daemon's availability topic says
    ``offline``; one device per camera (HA's discovery schema: home-assistant.io/integrations/mqtt)."""
    node = topic_safe(f"edgeagent_{site}")
    obj = topic_safe(camera)
    uid = f"{node}_{obj}"
    device = {"identifiers": [uid], "name": f"{site} {camera}", "manufacturer": "edgeagent", "model": "site camera",
              "sw_version": version}
    common = {"availability_topic": availability_topic, "payload_available": "online",
              "payload_not_available": "offline", "device": device}
    return [
        (f"{discovery_prefix}/binary_sensor/{node}/{obj}_problem/config", {
            **common, "name": "problem", "unique_id": f"{uid}_problem", "device_class": "problem",
            "state_topic": state_topic, "value_template": "{{ 'ON' if value_json.severity != 'ok' else 'OFF' }}",
            "json_attributes_topic": state_topic}),
        (f"{discovery_prefix}/sensor/{node}/{obj}_drift_m/config", {
            **common, "name": "drift", "unique_id": f"{uid}_drift_m", "unit_of_measurement": "m",
            "state_class": "measurement", "state_topic": stats_topic, "value_template": "{{ value_json.drift_m }}",
            "json_attributes_topic": stats_topic}),
        (f"{discovery_prefix}/sensor/{node}/{obj}_drift_deg/config", {
            **common, "name": "rotation drift", "unique_id": f"{uid}_drift_deg", "unit_of_measurement": "°",
            "state_class": "measurement", "state_topic": stats_topic, "value_template": "{{ value_json.drift_deg }}"}),
    ]
