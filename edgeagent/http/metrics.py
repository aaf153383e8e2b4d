"""The Prometheus metrics of the daemon, collected at scrape time from a read-only snapshot of the
database and the agent's in-memory counters (nothing here writes)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from prometheus_client import CollectorRegistry, Histogram
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, InfoMetricFamily, Metric
from prometheus_client.process_collector import ProcessCollector

from edgeagent import __version__
from edgeagent.store.freshness import snapshot_dict
from edgeagent.store.progress import status_totals
from edgeagent.store.reader import StoreReader, read_snapshot

__all__ = ["AgentCollector", "TickHistograms", "build_registry", "snapshot_dict", "RuntimeStats", "SEVERITIES"]

SEVERITIES = ("info", "warning", "critical")
#: Tick stage latency buckets, seconds (a registration takes 1-20 s on the site PC).
BUCKETS = (0.001, 0.005, 0.01, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 20.0, 40.0, 80.0)

#: ``() -> {camera: {"registrations": {status: n}, "lost": n, "ticks": n, ...}}``: the agent's counters.
RuntimeStats = Callable[[], dict[str, dict[str, Any]]]


#: The JSON ``/api/stats`` serves: the one ``status --json`` prints.


class TickHistograms:
    """Per-stage tick latency (``edgeagent_tick_stage_seconds{stage}``), fed by the agent in ms."""

    def __init__(self, registry: CollectorRegistry):
        self.hist = Histogram("edgeagent_tick_stage_seconds", "Latency of each stage of a camera tick",
                              ["stage"], registry=registry, buckets=BUCKETS)

    def observe(self, stage: str, ms: float) -> None:
        self.hist.labels(stage=stage).observe(max(0.0, ms) / 1e3)


class AgentCollector:
    """Everything else, read when scraped: per camera (registrations, inlier RMSE, inliers, frame age,
    stream up, reconnects), active alarms by severity, the outbox per sink, database size, RSS."""

    def __init__(self, cfg: Any, runtime: RuntimeStats | None = None):
        self.cfg = cfg
        self.runtime = runtime or (lambda: {})

    def collect(self) -> Iterator[Metric]:
        snap = read_snapshot(self.cfg)
        with StoreReader(self.cfg.database_path) as reader:
            sinks = reader.outbox_sinks()
            progress = status_totals(reader)
        counters = self.runtime()

        regs = CounterMetricFamily("edgeagent_registrations", "Registrations made since the daemon started, by status",
                                   labels=["camera", "status"])
        lost = CounterMetricFamily("edgeagent_registrations_lost", "Registrations made but not saved (store failing)",
                                   labels=["camera"])
        for cam, c in sorted(counters.items()):
            for status in ("ok", "rejected", "failed"):
                regs.add_metric([cam, status], float(c.get("registrations", {}).get(status, 0)))
            lost.add_metric([cam], float(c.get("lost", 0)))
        yield regs
        yield lost

        # The scheduler: each camera's achieved interval against its configured one, and the ticks it
        # skipped by reason (busy: the previous still ran; stale: superseded while waiting; late).
        interval = GaugeMetricFamily("edgeagent_tick_interval_seconds",
                                     "Seconds between a camera's ticks: configured, and achieved (median start to start)",
                                     labels=["camera", "kind"])
        skipped = CounterMetricFamily("edgeagent_ticks_skipped", "Camera ticks the scheduler skipped, by reason",
                                      labels=["camera", "reason"])
        ran = CounterMetricFamily("edgeagent_ticks", "Camera ticks run since the daemon started", labels=["camera"])
        for cam, c in sorted(counters.items()):
            if c.get("interval_s") is not None:
                interval.add_metric([cam, "configured"], float(c["interval_s"]))
            if c.get("achieved_interval_s") is not None:
                interval.add_metric([cam, "achieved"], float(c["achieved_interval_s"]))
            for reason, n in sorted(c.get("skipped", {}).items()):
                skipped.add_metric([cam, reason], float(n))
            ran.add_metric([cam], float(c.get("ticks", 0)))
        yield interval
        yield skipped
        yield ran

        # The dense queue (registration.densify = "mvs"): dense clouds made, frames it skipped by reason
        # (superseded, interval, unchanged, failed, stopped: docs/densify.md), what waits, the achieved interval.
        dense_done = CounterMetricFamily("edgeagent_dense_clouds", "Dense clouds stored since the daemon started",
                                         labels=["camera"])
        dense_skipped = CounterMetricFamily("edgeagent_dense_skipped", "Ok registrations the dense queue did not densify, by reason",
                                            labels=["camera", "reason"])
        dense_pending = GaugeMetricFamily("edgeagent_dense_pending", "Frames waiting for the dense queue (0 or 1 per camera)",
                                          labels=["camera"])
        dense_interval = GaugeMetricFamily("edgeagent_dense_interval_seconds",
                                           "Achieved seconds between a camera's dense clouds (median)", labels=["camera"])
        for cam, c in sorted(counters.items()):
            d = c.get("dense")
            if not d:
                continue
            dense_done.add_metric([cam], float(d.get("done", 0)))
            for reason, n in sorted(d.get("skipped", {}).items()):
                dense_skipped.add_metric([cam, reason], float(n))
            dense_pending.add_metric([cam], float(d.get("pending", 0)))
            if d.get("achieved_interval_s") is not None:
                dense_interval.add_metric([cam], float(d["achieved_interval_s"]))
        yield dense_done
        yield dense_skipped
        yield dense_pending
        yield dense_interval

        # Each camera's keyframes (registration.keyframes, docs/registration.md "Keyframes"): in memory only.
        kf_count = GaugeMetricFamily("edgeagent_keyframes", "Keyframes the camera holds (its own accepted frames)",
                                     labels=["camera"])
        kf_bytes = GaugeMetricFamily("edgeagent_keyframes_bytes", "Bytes the camera's keyframes hold (without FLANN indexes)",
                                     labels=["camera"])
        for cam, c in sorted(counters.items()):
            k = c.get("keyframes")
            if k:
                kf_count.add_metric([cam], float(k.get("count", 0)))
                kf_bytes.add_metric([cam], float(k.get("bytes", 0)))
        yield kf_count
        yield kf_bytes

        gauges = {
            "drift_m": GaugeMetricFamily("edgeagent_camera_drift_meters",
                                         "Camera centre's drift from its baseline pose (m, site frame, by the mount's rule)",
                                         labels=["camera"]),
            "drift_deg": GaugeMetricFamily("edgeagent_camera_drift_degrees",
                                           "Camera rotation's drift from its baseline (degrees; fixed mounts)", labels=["camera"]),
            "frame_ts": GaugeMetricFamily("edgeagent_camera_last_frame_timestamp_seconds",
                                          "UNIX time of the camera's newest frame", labels=["camera"]),
            "reg_ts": GaugeMetricFamily("edgeagent_camera_last_registration_timestamp_seconds",
                                        "UNIX time of the camera's newest stored registration", labels=["camera"]),
            "rmse": GaugeMetricFamily("edgeagent_inlier_rmse_meters", "Inlier RMSE of the last registration (m)", labels=["camera"]),
            "inl": GaugeMetricFamily("edgeagent_inliers", "Inliers of the last registration", labels=["camera"]),
            "age": GaugeMetricFamily("edgeagent_frame_age_seconds", "Seconds since the camera's newest frame", labels=["camera"]),
            "up": GaugeMetricFamily("edgeagent_stream_up", "1 while the camera's stream is live", labels=["camera"]),
        }
        reconnects = CounterMetricFamily("edgeagent_stream_reconnects", "Stream reconnects since the reader started", labels=["camera"])
        calibrated = GaugeMetricFamily("edgeagent_camera_calibrated", "1 while the camera's self-calibration is in use",
                                       labels=["camera"])
        reproj = GaugeMetricFamily("edgeagent_calibration_reprojection_px",
                                   "Reprojection RMSE (px) of the camera's self-calibration fit and of its last frame on it",
                                   labels=["camera", "kind"])
        for row in snap.cameras:
            if row.drift_m is not None:
                gauges["drift_m"].add_metric([row.name], float(row.drift_m))
            if row.drift_deg is not None:
                gauges["drift_deg"].add_metric([row.name], float(row.drift_deg))
            if row.last_frame_age_s is not None:
                gauges["frame_ts"].add_metric([row.name], float(snap.now - row.last_frame_age_s))
            if row.reg_age_s is not None:
                gauges["reg_ts"].add_metric([row.name], float(snap.now - row.reg_age_s))
            if row.calibration is not None:
                calibrated.add_metric([row.name], 1.0 if row.calibration == "calibrated" else 0.0)
            if row.calibration_rmse_px is not None:
                reproj.add_metric([row.name, "fit"], float(row.calibration_rmse_px))
            if row.recent_rmse_px is not None:
                reproj.add_metric([row.name, "recent"], float(row.recent_rmse_px))
            if row.inlier_rmse_m is not None:
                gauges["rmse"].add_metric([row.name], float(row.inlier_rmse_m))
            if row.n_inliers is not None:
                gauges["inl"].add_metric([row.name], float(row.n_inliers))
            if row.last_frame_age_s is not None:
                gauges["age"].add_metric([row.name], float(row.last_frame_age_s))
            gauges["up"].add_metric([row.name], 1.0 if row.state == "live" else 0.0)
            reconnects.add_metric([row.name], float(row.reconnects))
        yield from gauges.values()
        yield reconnects
        yield calibrated
        yield reproj

        alarms = GaugeMetricFamily("edgeagent_active_alarms", "Active alarms by severity", labels=["severity"])
        for sev in SEVERITIES:
            alarms.add_metric([sev], float(sum(a.severity == sev for a in snap.active_alarms)))
        yield alarms
        # One series per active alarm (camera "" for agent-wide ones): 1 while it is active; a cleared
        # alarm's series disappears, as Prometheus' own ALERTS series do.
        active = GaugeMetricFamily("edgeagent_alarm_active", "1 for each active alarm, by camera, kind and severity",
                                   labels=["camera", "kind", "severity"])
        seen: set[tuple[str, str, str]] = set()
        for a in snap.active_alarms:
            key = (a.camera or "", a.kind, a.severity)
            if key not in seen:
                seen.add(key)
                active.add_metric(list(key), 1.0)
        yield active
        info = InfoMetricFamily("edgeagent_build", "The running edgeagent", value={"version": __version__})
        yield info

        running = GaugeMetricFamily("edgeagent_running", "1 when the heartbeat is fresh and the daemon holds its lock")
        running.add_metric([], 1.0 if snap.agent.running else 0.0)
        yield running

        depth = GaugeMetricFamily("edgeagent_outbox_pending", "Notification events waiting for the sink", labels=["sink"])
        sent = CounterMetricFamily("edgeagent_outbox_delivered", "Notification events delivered to the sink", labels=["sink"])
        dropped = CounterMetricFamily("edgeagent_outbox_dropped", "Events the bounded outbox dropped before the sink had them", labels=["sink"])
        for name, s in sinks.items():
            depth.add_metric([name], float(s.pending))
            sent.add_metric([name], float(s.delivered))
            dropped.add_metric([name], float(s.dropped))
        yield depth
        yield sent
        yield dropped

        # The plan's elements by status as the daemon last judged them (docs/progress.md); none without a plan.
        if any(progress.values()):
            elements = GaugeMetricFamily("edgeagent_progress_elements",
                                         "Elements of the as-planned IFC by status, as the daemon last judged them",
                                         labels=["status"])
            for status, n in progress.items():
                elements.add_metric([status], float(n))
            yield elements

        db = Path(snap.path)
        size = sum(p.stat().st_size for p in (db, db.with_name(db.name + "-wal")) if p.exists())
        g = GaugeMetricFamily("edgeagent_database_bytes", "Database file plus its WAL (bytes)")
        g.add_metric([], float(size))
        yield g


class PointmapCollector:
    """The pointmap server's state, requests, errors by kind and latency (``pointmap.model`` a server URL)."""

    def __init__(self, health: Callable[[], dict[str, Any] | None]):
        self.health = health

    def collect(self) -> Iterator[Metric]:
        h = self.health()
        if h is None:
            return
        up = GaugeMetricFamily("edgeagent_pointmap_server_up", "1 while the pointmap server answers, 0 while it is away",
                               labels=["model"])
        up.add_metric([h["model"]], 1.0 if h["state"] == "up" else 0.0)
        yield up
        reqs = CounterMetricFamily("edgeagent_pointmap_requests", "Requests to the pointmap server, by outcome",
                                   labels=["model", "outcome"])
        reqs.add_metric([h["model"], "ok"], float(h["ok"]))
        for kind, n in sorted(h["errors"].items()):
            reqs.add_metric([h["model"], kind], float(n))
        yield reqs
        lat = GaugeMetricFamily("edgeagent_pointmap_latency_seconds", "Pointmap request latency over recent requests",
                                labels=["model", "quantile"])
        for q in ("p50", "p95"):
            v = h.get(f"latency_{q}_ms")
            if v is not None:
                lat.add_metric([h["model"], q], v / 1e3)
        yield lat
        inflight = GaugeMetricFamily("edgeagent_pointmap_in_flight", "Pointmap requests in flight", labels=["model"])
        inflight.add_metric([h["model"]], float(h["in_flight"]))
        yield inflight


def build_registry(cfg: Any, runtime: RuntimeStats | None = None, *,
                   pointmap: Callable[[], dict[str, Any] | None] | None = None) -> tuple[CollectorRegistry, TickHistograms]:
    """A registry of its own (not prometheus_client's global one): the agent's collector, tick
    histograms, the pointmap server's (``pointmap``: its health, when the model is on a server) and the
    standard ``process_*`` metrics."""
    registry = CollectorRegistry()
    registry.register(AgentCollector(cfg, runtime))
    if pointmap is not None:
        registry.register(PointmapCollector(pointmap))
    ProcessCollector(registry=registry)
    return registry, TickHistograms(registry)
