"""edgeagent bench store on a tiny workload: the figures it prints describe what it wrote."""

from __future__ import annotations

import json

from edgeagent.bench.store import measure
from edgeagent.cli import main


def test_measure_counts_what_it_wrote_and_retention_deleted(tmp_path):
    figures = measure(points=500, cameras=2, rounds=4, keep_clouds=3, folder=tmp_path)
    assert figures["registrations"] == 8 and figures["points_per_cloud"] == 500
    assert figures["clouds_deleted"] == 2  # one per camera beyond the newest 3
    assert figures["file_bytes"] == (tmp_path / "bench.db").stat().st_size
    a = figures["add_registration_ms"]
    assert 0 < a["p50"] <= a["p95"] <= a["max"]


def test_bench_store_command_prints_one_json_object(capsys):
    assert main(["bench", "store", "--points", "200", "--cameras", "1", "--rounds", "2", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["registrations"] == 2 and doc["clouds_deleted"] == 0
