"""The simulator's survey GPS error model (edgeagent.sim.gps): pure functions, hand-checked."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.sim.gps import CONSUMER, EXACT, GpsErrorModel, gps_errors, parse_gps_error


def _track(n: int = 30) -> np.ndarray:
    return np.column_stack([np.arange(n) * 10.0, np.zeros(n), np.full(n, 40.0)])


def test_exact_model_writes_the_true_centres():
    c = _track()
    pos, faults = gps_errors(c, EXACT, np.random.default_rng(0))
    assert np.array_equal(pos, c) and faults == [""] * len(c) and EXACT.exact and not CONSUMER.exact


def test_consumer_model_has_its_faults_and_a_common_offset():
    c = _track(40)
    pos, faults = gps_errors(c, CONSUMER, np.random.default_rng(3))
    assert faults.count("jump") == CONSUMER.jump_len and faults.count("stale") == 1 and faults[0] == ""
    s = faults.index("stale")
    assert np.array_equal(pos[s], pos[s - 1]) and faults[s - 1] == ""
    j = faults.index("jump")
    assert faults[j : j + CONSUMER.jump_len] == ["jump"] * CONSUMER.jump_len
    off = np.hypot(*(pos[j : j + 2, :2] - c[j : j + 2, :2]).T)
    good = [i for i, f in enumerate(faults) if not f]
    err = pos[good] - c[good]
    # Jumps are 15-40 m on top of a few metres; the good fixes share most of their error (the offset).
    assert off.min() > 15.0 - 6.0 and np.abs(err[:, :2]).max() < 10.0
    assert np.std(err[:, 0]) < np.abs(err[:, 0]).mean() + 1.0


def test_altitude_drift_is_steady():
    m = GpsErrorModel(0, 0, 0, 0, 120, 0, 0, drift_z_m_per_min=3.0, interval_s=2.0, jumps=0, stale=0)
    pos, _ = gps_errors(_track(31), m, np.random.default_rng(0))
    # 30 intervals of 2 s at 3 m/min: 3 m, linearly.
    assert pos[-1, 2] - 40.0 == pytest.approx(3.0) and np.allclose(np.diff(pos[:, 2]), 0.1)


def test_parse_gps_error():
    assert parse_gps_error("exact") == EXACT and parse_gps_error("consumer") == CONSUMER
    m = parse_gps_error("consumer,jumps=2,stale=0,bias_xy=0,jump_m=20:30")
    assert (m.jumps, m.stale, m.bias_xy, m.jump_m, m.noise_xy) == (2, 0, 0.0, (20.0, 30.0), CONSUMER.noise_xy)
    with pytest.raises(ValueError, match="'nope'"):
        parse_gps_error("consumer,nope=1")
    with pytest.raises(ValueError, match="expected exact or consumer"):
        parse_gps_error("rtk")
