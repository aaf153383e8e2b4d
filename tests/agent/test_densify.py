"""The daemon's weights-free path ends in a dense cloud: pnp, then multi-view stereo against the survey
images and the camera's own earlier frames, stored as the frame's cloud."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from edgeagent.config import load_config
from edgeagent.daemon import Agent
from edgeagent.store import Store
from tests.agent.conftest import FrameSequence, render_config


def _agent(tmp_path, reference, frames, densify):
    state = tmp_path / f"state-{densify}"
    state.mkdir()
    text = render_config(state, reference, {"jib": "rtsp://127.0.0.1:9/unused"}).replace(
        '[registration]\nmethod = "pnp"', f'[registration]\nmethod = "pnp"\ndensify = "{densify}"\ndensify_long_side = 480')
    cfg_path = tmp_path / f"site-{densify}.toml"
    cfg_path.write_text(text)
    return Agent(load_config(cfg_path), reader_factory=lambda cam, cap: FrameSequence(cam, cap, frames))


def test_pnp_frames_get_dense_clouds_that_lie_on_the_site(sim_tiny, reference_tiny, tmp_path):
    import open3d as o3d

    frames = [cv2.imread(str(Path(sim_tiny) / "cameras" / "jib" / "frames" / f"{i:06d}.png"))[:, :, ::-1].copy()
              for i in (0, 3)]
    counts = {}
    for densify in ("none", "mvs"):
        agent = _agent(tmp_path, reference_tiny, frames, densify)
        agent.initialise()
        try:
            agent.start_readers()
            rids = [agent.process_tick("jib"), agent.process_tick("jib")]
            with Store.open(agent.cfg.database_path, readonly=True) as s:
                rows = [s.registration(r) for r in rids]
                clouds = [s.cloud(r) for r in rids]
        finally:
            agent.stop()
        assert all(r.status == "ok" for r in rows), [r.reason for r in rows]
        counts[densify] = [len(c.xyz) for c in clouds]
        if densify == "mvs":
            note = rows[1].extras["densify"]
            assert note["points"] == len(clouds[1].xyz) and len(note["sources"]) >= 2, note
            # The edge band's points are stored with their lower fusion weight (the rest weigh 1).
            w = clouds[1].weight
            assert w is not None and int((w < 1).sum()) == note["edge_points"] > 0, note
            assert 0 < note["edge_points"] < 0.5 * note["points"] and w.min() >= 0.25 - 1 / 255, note
            # The cloud lies on the site's true surface.
            mesh = o3d.t.geometry.TriangleMesh.from_legacy(o3d.io.read_triangle_mesh(str(Path(sim_tiny) / "gt" / "mesh_0.ply")))
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(mesh)
            d = scene.compute_distance(o3d.core.Tensor(clouds[1].xyz.astype(np.float32))).numpy()
            assert np.median(d) < 0.15, np.median(d)
    assert min(counts["mvs"]) > 20 * max(counts["none"]), counts
