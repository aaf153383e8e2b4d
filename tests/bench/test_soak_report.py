"""The soak bench's report: the --json keys, the capacity rule, the sim mounts (pure, no daemon)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from edgeagent.bench.soak import JSON_KEYS, _mount_toml, build_parser_defaults, capacity, cpu_s, headline
from edgeagent.config import parse_config


def _doc(cameras: int, missed: int, dense_max: float | None = None) -> dict:
    doc = {"cameras": cameras, "interval_s": 8.0, "minutes": 5.0, "ticks": 100, "missed_ticks": missed,
           "e2e_ms": {"p50": 700.0, "p95": 1500.0, "max": 2000.0, "n": 90}, "cpu_s_per_frame": 0.9,
           "memory_and_db": {"rss_growth_mb": 3.2}, "samples": [1, 2, 3], "densify": "none", "dense": None}
    if dense_max is not None:
        doc["densify"] = "mvs"
        doc["dense"] = {"latency_ms": {"p50": 3000.0, "p95": 6000.0}, "cpu_s_per_frame": 1.1, "clouds": 9,
                        "per_camera_s": {f"cam{i + 1}": {"achieved": dense_max / 2, "max": dense_max} for i in range(cameras)},
                        "skipped": {"superseded": 1}}
    return doc


def test_json_has_exactly_the_issue_keys():
    out = headline(_doc(3, 2))
    assert tuple(out) == JSON_KEYS
    assert out["latency_ms"] == {"p50": 700.0, "p95": 1500.0}
    assert out["missed"] == 2 and out["rss_growth_mb"] == 3.2 and out["cpu_s_per_frame"] == 0.9
    json.dumps(out)  # JSON-ready
    assert out["dense_latency_ms"] is None  # --densify none
    dense = headline(_doc(3, 0, dense_max=20.0))
    assert dense["densify"] == "mvs" and dense["dense_latency_ms"] == {"p50": 3000.0, "p95": 6000.0}
    assert dense["densify_cpu_s_per_frame"] == 1.1 and dense["dense_per_camera_s"]["cam2"]["max"] == 20.0


def test_soak_measures_the_daemons_default_densify():
    from edgeagent.config import parse_config as parse

    reg = parse('[site]\nreference = "r"\n', "<t>").registration
    assert build_parser_defaults()["densify"] == reg.densify
    assert build_parser_defaults()["keyframes"] == reg.keyframes == 2  # the daemon's keyframes too


def test_capacity_is_the_largest_count_that_kept_up():
    assert capacity([_doc(3, 0), _doc(4, 0), _doc(5, 1)]) == 4
    assert capacity([_doc(5, 1), _doc(3, 0), _doc(4, 0)]) == 4  # in camera order
    assert capacity([_doc(3, 2)]) == 0
    assert capacity([_doc(3, 0), _doc(4, 1), _doc(5, 0)]) == 3  # a count past a miss does not count
    # Densifying, a count keeps up only while every camera gets a dense cloud often enough.
    assert capacity([_doc(3, 0, 40.0), _doc(4, 0, 55.0), _doc(5, 0, 70.0)], dense_every_s=60.0) == 4
    assert capacity([_doc(3, 0, 70.0)], dense_every_s=60.0) == 0
    assert capacity([_doc(3, 0, 70.0)]) == 3  # no dense rule asked for


def test_sim_mounts_keep_ptz_and_crane_geometry():
    ptz = _mount_toml({"name": "mast", "mount": "ptz"})
    crane = _mount_toml({"name": "jib", "mount": "crane", "mast_xy": [10, 20], "radius_m": 30})
    assert ptz == 'mount = "ptz"\n'  # was "fixed": its panning raised a false pose_drift
    for name, keys in (("a", ptz), ("b", crane)):
        cfg = parse_config(f'[site]\nreference = "r"\n[[cameras]]\nname = "{name}"\nurl = "rtsp://127.0.0.1/x"\n{keys}', "<t>")
        assert cfg.cameras[0].mount in ("ptz", "crane")
    assert parse_config(f'[site]\nreference = "r"\n[[cameras]]\nname = "b"\nurl = "rtsp://127.0.0.1/x"\n{crane}', "<t>").cameras[0].jib_radius_m == 30.0


def test_cpu_seconds_from_proc():
    assert cpu_s(os.getpid()) > 0.0
    assert cpu_s(2**22 + 12345) == 0.0


def test_a_crane_mast_is_written_in_the_bundles_frame():
    from edgeagent.bench.georef import Georef
    from edgeagent.geometry import rotation_from_axis_angle, sim3_matrix

    # A GPS bundle: its frame 42 m off the simulator's, turned 1.3 degrees, scaled 0.5 % (bundle -> site).
    m = sim3_matrix(1.005, rotation_from_axis_angle([0.0, 0.0, 1.0], np.radians(1.3)), [42.0, -7.0, 1.5])
    georef = Georef(m, {"fit": "survey cameras"})
    keys = _mount_toml({"name": "jib", "mount": "crane", "mast_xy": [10.0, 20.0], "height_m": 30.0, "radius_m": 16.0},
                       georef)
    cam = parse_config(f'[site]\nreference = "r"\n[[cameras]]\nname = "jib"\nurl = "rtsp://127.0.0.1/x"\n{keys}',
                       "<t>").cameras[0]
    back = georef.points(np.array([[*cam.mast_xy, 30.0]]))[0]  # the written mast, carried back onto the site
    assert np.allclose(back[:2], [10.0, 20.0], atol=1e-3)
    assert cam.jib_radius_m == pytest.approx(16.0 / 1.005, abs=1e-4)
    assert abs(cam.mast_xy[0] - 10.0) > 30.0  # in the sim's frame it would sit metres off every camera
