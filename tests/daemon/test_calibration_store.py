"""The daemon's tick feeds each camera's self-calibration, stores it, and a restarted daemon registers on
the stored fit (real pnp on the tiny site through a wide lens, real SQLite)."""

from __future__ import annotations

from pathlib import Path

import pytest

from edgeagent.config import load_config
from edgeagent.daemon import Agent
from edgeagent.oneshot import read_rgb
from edgeagent.store.db import Store
from tests.agent.conftest import FrameSequence, render_config


def test_the_daemon_stores_the_calibration_and_a_restart_registers_on_it(reference_tiny, sim_tiny_wide, tmp_path):
    frames = [read_rgb(p) for p in sorted((Path(sim_tiny_wide) / "cameras" / "jib" / "frames").glob("*.png"))]
    state = tmp_path / "state"
    state.mkdir()
    toml = tmp_path / "site.toml"
    toml.write_text(render_config(state, reference_tiny, {"cam": "rtsp://127.0.0.1:9/unused"}).replace(
        'method = "pnp"', 'method = "pnp"\nself_calibration_frames = 3\ndensify = "none"')
        # The jib camera slews: not a fixed mount, whose pose pnp's history would hold to its recent ones.
        .replace('interval_s = 3.0\n', 'interval_s = 3.0\nmount = "ptz"\n'))
    cfg = load_config(toml)
    agent = Agent(cfg, reader_factory=lambda cam, cap: FrameSequence(cam, cap, frames[:4]))
    try:
        agent.initialise()
        agent.start_readers()
        rids = [agent.process_tick("cam") for _ in range(4)]
    finally:
        agent.stop()
    with Store.open(cfg.database_path, readonly=True) as s:
        rows = s.calibrations()
        fourth = s.registration(rids[3])
    assert rows["cam"]["state"] == "calibrated" and rows["cam"]["intrinsics"]["k1"] < -0.2, rows
    assert fourth.extras["intrinsics"]["model"] == "self-calibrated", fourth.extras["intrinsics"]  # fit of frames 1-3
    agent = Agent(cfg, reader_factory=lambda cam, cap: FrameSequence(cam, cap, frames[4:5]))
    try:
        agent.initialise()
        agent.start_readers()
        rid = agent.process_tick("cam")
    finally:
        agent.stop()
    with Store.open(cfg.database_path, readonly=True) as s:
        after = s.registration(rid)
    assert after.status == "ok" and after.extras["intrinsics"]["model"] == "self-calibrated"
    assert after.extras["intrinsics"]["k1"] == pytest.approx(rows["cam"]["intrinsics"]["k1"])  # the stored fit
