"""Soak bench figures: the pure summary over RSS/database samples, and the /proc readers."""

from __future__ import annotations

import os

import pytest

from edgeagent.bench.soak import child_pids, db_size_mb, rss_mb, summarise


def test_summary_measures_growth_after_warmup_and_database_flatness():
    samples = [{"t": t, "rss_mb": 300.0 + (100.0 if t >= 60 else 0.0) + t / 60.0, "children_rss_mb": 50.0,
                "db_mb": min(2.0, t / 100.0)} for t in range(0, 1800, 10)]
    s = summarise(samples, warmup_s=60.0)
    assert s["rss_start_mb"] == 300.0
    assert s["rss_after_warmup_mb"] == pytest.approx(401.0)
    # The warm-up jump is excluded; medians of the first and last quarter are ~3/4 of the span apart.
    assert s["rss_growth_mb"] == pytest.approx(0.75 * (1790 - 60) / 60.0, rel=0.05)
    assert s["rss_with_grabbers_slope_mb_per_h"] == pytest.approx(60.0, rel=0.01)
    assert s["db_mb_max"] == 2.0 and s["db_mb_second_half_range"] == 0.0  # flat under retention


def test_proc_readers(tmp_path):
    assert rss_mb(os.getpid()) > 10.0
    assert rss_mb(2**22 + 12345) == 0.0  # no such process
    assert os.getpid() in child_pids(os.getppid())
    (tmp_path / "x.db").write_bytes(b"\0" * 1_000_000)
    (tmp_path / "x.db-wal").write_bytes(b"\0" * 500_000)
    assert db_size_mb(tmp_path / "x.db") == pytest.approx(1.5)
