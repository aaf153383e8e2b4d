"""The daemon's hook: with ``[sitemodel] enabled``, each stored ok registration's cloud is fused, and the model
is in the database after the agent stops (a real Agent, a real tiny-site crane frame, pnp, a real SQLite file)."""

from __future__ import annotations

import json

from edgeagent.config import load_config
from edgeagent.daemon import Agent
from edgeagent.oneshot import read_rgb
from edgeagent.sitemodel.persist import load_model
from edgeagent.store.db import Store
from tests.agent.conftest import FrameSequence, render_config


def test_enabled_site_model_fuses_stored_clouds_and_is_saved_at_stop(reference_tiny, sim_tiny, tmp_path):
    meta = json.loads((sim_tiny / "sim.json").read_text())
    cam = meta["cameras"][0]
    rgb = read_rgb(sim_tiny / cam["frames_dir"] / cam["frames"][0]["file"].split("/")[-1])
    aoi = ", ".join(str(float(v)) for v in meta["site"]["aoi"])
    state = tmp_path / "state"
    state.mkdir()
    text = render_config(state, reference_tiny, {"cam": "rtsp://127.0.0.1:9/unused"},
                         extra="[sitemodel]\nenabled = true\nz_max = 12.0\nsave_every_s = 3600\n")
    (tmp_path / "site.toml").write_text(text.replace("[site]\n", f"[site]\naoi = [{aoi}]\n", 1))
    agent = Agent(load_config(tmp_path / "site.toml"), reader_factory=lambda c, cap: FrameSequence(c, cap, [rgb]))
    agent.initialise()
    try:
        agent.start_readers()
        for _ in range(2):
            agent.process_tick("cam")
    finally:
        agent.stop()
    with Store.open(agent.cfg.database_path, readonly=True) as s:
        ok = [r for r in s.registrations(status="ok")]
        model = load_model(s)
    assert ok, "the tiny crane frame should register with pnp"
    assert model is not None and model.n_clouds == len(ok) and model.cameras == ["cam"] and len(model) > 0
