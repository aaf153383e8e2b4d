"""One path for a frame: ``edgeagent register`` stores what the daemon's tick would (real pnp, real
densify, the real tiny site's bundle)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from edgeagent.config import load_config
from edgeagent.daemon import Agent
from edgeagent.oneshot import read_rgb, register_image
from edgeagent.store.db import Store
from tests.agent.conftest import FrameSequence, render_config


def test_register_gives_what_the_daemon_stores_for_the_same_frame(reference_tiny, sim_tiny, tmp_path):
    image = sorted((Path(sim_tiny) / "cameras" / "jib" / "frames").glob("*.png"))[1]
    state = tmp_path / "state"
    state.mkdir()
    # The defaults otherwise: pnp, densify "mvs", the AOI from the bundle.
    toml = tmp_path / "site.toml"
    toml.write_text(render_config(state, reference_tiny, {"cam": "rtsp://127.0.0.1:9/unused"}))
    cfg = load_config(toml)
    assert cfg.registration.densify == "mvs"
    frame = read_rgb(image)
    agent = Agent(cfg, reader_factory=lambda cam, cap: FrameSequence(cam, cap, [frame]))
    try:
        agent.initialise()
        agent.start_readers()
        rid = agent.process_tick("cam")
    finally:
        agent.stop()
    with Store.open(cfg.database_path, readonly=True) as s:
        stored = s.registration(rid)
        cloud = s.cloud(rid)
    one = register_image(reference_tiny, image, config=toml).result
    assert stored.status == one.status == "ok"
    assert stored.survey_image == one.survey_image
    assert (stored.n_matches, stored.n_pairs, stored.n_inliers) == (one.n_matches, one.n_pairs, one.n_inliers)
    assert np.allclose(stored.centre, one.camera_centre, atol=1e-6)
    # The same densify ran on both: a dense cloud of the same size, not pnp's sparse one.
    assert one.extras["densify"]["points"] > 1000
    assert stored.extras["densify"]["points"] == one.extras["densify"]["points"]
    assert cloud is not None and len(cloud.xyz) == len(one.cloud_xyz)


def test_fixed_camera_frame_that_jumps_from_its_recent_poses_is_refused(reference_tiny, sim_tiny, tmp_path):
    # The tiny site's jib camera: frames 0 and 1 from one pose, frame 2 panned 6 deg. Configured as a
    # fixed camera, three ticks on frame 0 make its history; the panned frame is then refused (2 deg).
    frames = sorted((Path(sim_tiny) / "cameras" / "jib" / "frames").glob("*.png"))
    still, panned = read_rgb(frames[0]), read_rgb(frames[2])
    state = tmp_path / "state"
    state.mkdir()
    toml = tmp_path / "site.toml"
    toml.write_text(render_config(state, reference_tiny, {"cam": "rtsp://127.0.0.1:9/unused"}))
    cfg = load_config(toml)
    assert cfg.cameras[0].mount == "fixed"
    agent = Agent(cfg, reader_factory=lambda cam, cap: FrameSequence(cam, cap, [still, still, still, panned]))
    try:
        agent.initialise()
        agent.start_readers()
        rids = [agent.process_tick("cam") for _ in range(4)]
    finally:
        agent.stop()
    with Store.open(cfg.database_path, readonly=True) as s:
        rows = [s.registration(r) for r in rids]
    assert [r.status for r in rows[:3]] == ["ok"] * 3, [r.reason for r in rows]
    assert rows[3].status == "rejected" and "pose jump: rotation" in rows[3].reason, rows[3].reason
    assert "registration.max_pose_jump_deg" in rows[3].reason
    assert all(r.gate == "pnp" for r in rows)
    # The same panned frame on its own (no history: `edgeagent register`) is accepted.
    assert register_image(reference_tiny, frames[2], config=toml).result.ok
