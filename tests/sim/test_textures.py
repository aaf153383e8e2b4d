"""The survey images carry enough texture for SIFT-based SfM."""

from __future__ import annotations

from pathlib import Path

from edgeagent.bench.sim import sift_counts


def test_each_survey_image_yields_2000_sift_keypoints(sim_tiny: Path):
    counts = sift_counts(sim_tiny)
    assert len(counts) >= 10
    assert min(counts) >= 2000, counts
