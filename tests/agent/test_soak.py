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


def test_summary_tells_the_heap_from_the_mapped_bundle():
    # The heap flat, the file-backed part growing as survey images are met for the first time (mmapped features).
    samples = [{"t": t, "rss_mb": 300.0 + min(t, 1200) / 20.0, "rss_anon_mb": 200.0, "rss_file_mb": 100.0 + min(t, 1200) / 20.0,
                "children_rss_mb": 0.0, "db_mb": 1.0} for t in range(0, 1800, 10)]
    s = summarise(samples, warmup_s=120.0)
    assert s["rss_growth_mb"] > 40.0
    assert s["rss_anon_growth_mb"] == 0.0
    assert s["rss_file_growth_mb"] == pytest.approx(s["rss_growth_mb"])
    # Samples without the split (an older soak's) leave the two keys out.
    old = summarise([{k: v for k, v in x.items() if not k.startswith("rss_anon") and not k.startswith("rss_file")}
                     for x in samples], warmup_s=120.0)
    assert "rss_anon_growth_mb" not in old and old["rss_growth_mb"] == s["rss_growth_mb"]


def test_proc_reader_splits_rss():
    import numpy as np

    anon0 = rss_mb(os.getpid(), "RssAnon")
    block = np.ones(64 * 1024 * 1024 // 8)  # 64 MB of heap, touched
    assert rss_mb(os.getpid(), "RssAnon") - anon0 > 50.0
    assert rss_mb(os.getpid(), "RssFile") > 0.0
    del block
