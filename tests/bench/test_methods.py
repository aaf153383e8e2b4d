"""One meaning per method label across every bench (edgeagent/bench/methods.py): every label a bench prints
or writes is in the one table, with the table's meaning and ground-truth flag; the daemon's paths map to it."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from edgeagent.bench import changes, conditions, methods, pipeline, registration
from edgeagent.bench.georef import Georef, aoi_in_bundle
from edgeagent.bench.methods import DAEMON_PATHS, METHODS, daemon_path, ground_truth_flag, label_of
from edgeagent.config import RegistrationConfig


def _choices(configure, dest: str) -> list[str]:
    p = argparse.ArgumentParser()
    configure(p)
    return next(a.choices for a in p._actions if a.dest == dest)


def test_every_benchs_labels_are_the_tables():
    reg_rows = [k for k, _, _ in (*registration.ROWS, *registration.DENSE_ROWS, *registration.EXTRA_ROWS)]
    assert set(reg_rows) | {"gt-pose"} <= set(METHODS)
    assert set(changes.SOURCES) <= set(METHODS) and set(changes.HEADLINE_ORDER) == set(changes.SOURCES)
    assert {s: METHODS[s].meaning for s in changes.SOURCES} == changes.SOURCE_LABELS
    # The same label names the same path in both: the daemon's 2DFM-RANSAC path is on pnp's pose in each.
    assert dict((k, lbl) for k, lbl, _ in registration.ROWS)["2dfm-ransac"] == "2DFM-RANSAC on pnp's pose"
    assert "pnp's pose" in changes.SOURCE_LABELS["2dfm-ransac"] and "Sim3 alone" in changes.SOURCE_LABELS["2dfm-ransac-sim3"]
    # Benches that take the daemon's registration.method: each choice maps to a table label.
    for configure in (conditions.configure, pipeline.configure):
        for m in _choices(configure, "method"):
            assert daemon_path(m) in METHODS and daemon_path(m, densify="none") in METHODS


def test_the_daemon_defaults_are_the_daemon_paths_and_gt_rows_are_flagged():
    d = RegistrationConfig()
    assert daemon_path(d.method, d.densify, d.pose_refine) == "pnp+densify" == DAEMON_PATHS[0]
    assert daemon_path("2dfm-ransac", d.densify, d.pose_refine) == "2dfm-ransac" == DAEMON_PATHS[1]
    assert daemon_path("2dfm-ransac", pose_refine="none") == "2dfm-ransac-sim3"
    assert changes.headline_source(list(changes.SOURCES)) == "pnp+densify"
    assert changes.headline_source(["gt-pose", "2dfm-ransac"]) == "2dfm-ransac"
    flagged = {m for m in METHODS if ground_truth_flag(m)}
    assert {"gt-pose", "gt-pose-filtered", "icp-p2l-0.25", "fgr-dense"} <= flagged
    assert not flagged & {"pnp", "pnp+densify", "2dfm-ransac", "2dfm-ransac-sim3", "2dfm-ransac-sim3-unfiltered"}
    assert all(METHODS[m].ground_truth for m in flagged)  # each says what of the truth it gets


def test_a_renamed_or_unknown_label_names_the_new_one():
    with pytest.raises(KeyError, match="renamed '2dfm-ransac'"):
        label_of("2dfm-ransac+pnp")
    with pytest.raises(KeyError, match="unknown method label 'sift'"):
        label_of("sift")
    with pytest.raises(KeyError, match="registration.method 'icp'"):
        daemon_path("icp")
    assert methods.RENAMED["2dfm-ransac-unfiltered"] in METHODS


def test_georef_carries_points_poses_and_the_aoi_between_frames():
    # bundle -> site: scale 2, 90 deg about z, shift (10, 0, 1).
    m = np.eye(4)
    m[:3, :3] = 2.0 * np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    m[:3, 3] = [10.0, 0.0, 1.0]
    g = Georef(m, {"identity": False})
    assert np.allclose(g.points(np.array([[1.0, 0.0, 0.0]])), [[10.0, 2.0, 1.0]])
    c, r = g.pose([0.0, 1.0, 0.0], np.eye(3))
    assert np.allclose(c, [8.0, 0.0, 1.0]) and np.allclose(r, m[:3, :3] / 2.0)
    # The site AOI x in [8, 12], y in [-2, 2] is x in [-1, 1], y in [-1, 1] of the bundle's frame.
    assert np.allclose(aoi_in_bundle((8.0, -2.0, 12.0, 2.0), g), (-1.0, -1.0, 1.0, 1.0))
    ident = Georef(np.eye(4), {"identity": True})
    assert aoi_in_bundle((0.0, 0.0, 1.0, 1.0), ident) == (0.0, 0.0, 1.0, 1.0)
    assert np.array_equal(ident.points(np.ones((2, 3))), np.ones((2, 3)))
