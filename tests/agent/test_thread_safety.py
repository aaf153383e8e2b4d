"""Several cameras registered at once give the same results as one at a time (the daemon's real tick:
retrieval, pnp with per-thread OpenCV objects and seeded FLANN forests, the store)."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from edgeagent.config import load_config
from edgeagent.daemon import Agent
from edgeagent.store.db import Store
from tests.agent.conftest import FrameSequence, render_config


def _frames(sim: Path) -> list[np.ndarray]:
    import cv2

    paths = sorted((sim / "cameras" / "jib" / "frames").glob("*.png"))
    return [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in paths]


def _run(tmp: Path, reference: Path, frames: list[np.ndarray], *, concurrent: bool) -> dict[str, tuple]:
    """Register camera ``cam<i>`` from ``frames[i]`` in a fresh daemon; return each camera's stored figures."""
    state = tmp / "state"
    state.mkdir(parents=True)
    names = [f"cam{i}" for i in range(len(frames))]
    (tmp / "site.toml").write_text(render_config(state, reference, dict.fromkeys(names, "rtsp://127.0.0.1:9/unused")))
    by_name = dict(zip(names, frames, strict=True))
    agent = Agent(load_config(tmp / "site.toml"), reader_factory=lambda cam, cap: FrameSequence(cam, cap, [by_name[cam.name]], fresh=False))
    agent.initialise()
    ids: dict[str, int | None] = {}
    errors: list[BaseException] = []
    try:
        agent.start_readers()
        if concurrent:
            gate = threading.Barrier(len(names))

            def tick(name: str) -> None:
                try:
                    gate.wait()
                    ids[name] = agent.process_tick(name)
                except BaseException as exc:  # noqa: BLE001 - reported below
                    errors.append(exc)

            threads = [threading.Thread(target=tick, args=(n,)) for n in names]
            for t in threads:
                t.start()
            for t in threads:
                t.join(300)
        else:
            for n in names:
                ids[n] = agent.process_tick(n)
        assert not errors, errors
        out = {}
        with Store.open(agent.cfg.database_path, readonly=True) as s:
            for n in names:
                r = s.registration(ids[n])
                out[n] = (r.status, r.survey_image, r.n_matches, r.n_pairs, r.n_inliers,
                          None if r.inlier_rmse_m is None else round(r.inlier_rmse_m, 9),
                          None if r.centre is None else tuple(round(float(v), 6) for v in r.centre),
                          None if r.yaw_deg is None else round(r.yaw_deg, 6))
        return out
    finally:
        agent.stop()


def test_concurrent_registration_of_several_cameras_matches_one_at_a_time(reference_tiny, sim_tiny, tmp_path):
    frames = _frames(Path(sim_tiny))
    assert len(frames) >= 4
    one_by_one = _run(tmp_path / "seq", reference_tiny, frames, concurrent=False)
    at_once = _run(tmp_path / "par", reference_tiny, frames, concurrent=True)
    assert sum(v[0] == "ok" for v in one_by_one.values()) >= len(frames) // 2, one_by_one  # real registrations
    assert at_once == one_by_one
