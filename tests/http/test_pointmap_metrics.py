"""/metrics for a pointmap server: state, requests by outcome, latency, in flight (from RemotePointmap.health)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, generate_latest

from edgeagent.http.metrics import PointmapCollector


def test_pointmap_collector_exposes_state_errors_and_latency():
    health = {"model": "triton:grpc://127.0.0.1:8001/pointmap", "state": "down", "ok": 7,
              "errors": {"refused": 3, "timeout": 2, "server_error": 0, "unloaded": 0, "busy": 1},
              "latency_p50_ms": 12.0, "latency_p95_ms": 40.0, "in_flight": 1}
    reg = CollectorRegistry()
    reg.register(PointmapCollector(lambda: health))
    text = generate_latest(reg).decode()
    model = 'model="triton:grpc://127.0.0.1:8001/pointmap"'
    assert f"edgeagent_pointmap_server_up{{{model}}} 0.0" in text
    assert f'edgeagent_pointmap_requests_total{{{model},outcome="refused"}} 3.0' in text
    assert f'edgeagent_pointmap_requests_total{{{model},outcome="ok"}} 7.0' in text
    assert f'edgeagent_pointmap_latency_seconds{{{model},quantile="p95"}} 0.04' in text
    assert f"edgeagent_pointmap_in_flight{{{model}}} 1.0" in text


def test_no_server_model_no_metrics():
    reg = CollectorRegistry()
    reg.register(PointmapCollector(lambda: None))
    assert "edgeagent_pointmap" not in generate_latest(reg).decode()
