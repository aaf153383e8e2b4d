"""The daemon stores the camera's view: after each stored registration, one small JPEG per camera
(replaced, never appended), with the registration's points when it is ok. Real pnp on the tiny sim's
crane frame against its reference bundle, real SQLite."""

from __future__ import annotations

import cv2
import numpy as np

from edgeagent.config import load_config
from edgeagent.daemon import Agent
from edgeagent.store import StoreReader
from tests.agent.conftest import FrameSequence, render_config


def test_each_stored_registration_replaces_the_cameras_thumbnail(reference_tiny, sim_tiny, tmp_path):
    frame_path = sorted((sim_tiny / "cameras" / "jib" / "frames").iterdir())[0]
    crane = cv2.cvtColor(cv2.imread(str(frame_path)), cv2.COLOR_BGR2RGB)
    grey = np.full_like(crane, 128)  # a covered lens: a failed registration
    state = tmp_path / "state"
    state.mkdir()
    (tmp_path / "site.toml").write_text(render_config(state, reference_tiny, {"cam": "rtsp://127.0.0.1:9/unused"}))
    agent = Agent(load_config(tmp_path / "site.toml"), reader_factory=lambda cam, cap: FrameSequence(cam, cap, [grey, crane]))
    agent.initialise()
    try:
        agent.start_readers()
        failed = agent.process_tick("cam")
        with StoreReader(agent.cfg.database_path) as r:
            first = r.thumbnail("cam")
        assert first is not None and first.registration_id == failed and first.status != "ok" and first.points is None
        ok = agent.process_tick("cam")
        with StoreReader(agent.cfg.database_path) as r:
            row = r.registration(ok)
            th = r.thumbnail("cam")
            n = r.query("SELECT count(*) AS n FROM thumbnails")[0]["n"]
    finally:
        agent.stop()
    assert row.status == "ok", row.reason
    assert n == 1 and th.registration_id == ok and th.status == "ok"
    h, w = crane.shape[:2]
    assert max(th.width, th.height) == min(320, max(w, h)) and abs(th.width / th.height - w / h) < 0.02
    decoded = cv2.imdecode(np.frombuffer(th.jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == (th.height, th.width, 3)
    # pnp's triangulated tie points, projected back into the frame, land inside it.
    assert th.points and all(0 <= x < th.width and 0 <= y < th.height for x, y in th.points)
