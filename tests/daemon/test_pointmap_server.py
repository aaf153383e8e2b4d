"""The daemon with its pointmap network on a real Triton server (tests/fixtures/triton.py, 127.0.0.1): the
server killed during a run with two cameras (frames fall back to pnp, pointmap_unavailable raised, the
database whole), restarted (2dfm-ransac resumes, the alarm clears), and a server slower than the deadline
(timeouts counted, every camera's tick ends)."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np

from edgeagent.config import load_config
from edgeagent.daemon import Agent
from edgeagent.store.db import Store
from tests.agent.conftest import FrameSequence, render_config
from tests.fixtures.triton import start_triton

CAMS = ("cam0", "cam1")


def _frames(sim: Path) -> list[np.ndarray]:
    import cv2

    paths = sorted((sim / "cameras" / "jib" / "frames").glob("*.png"))[:2]
    return [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in paths]


def _agent(tmp: Path, reference: Path, frames: list[np.ndarray], url: str, pointmap: str = "") -> Agent:
    state = tmp / "state"
    state.mkdir(parents=True)
    text = render_config(state, reference, dict.fromkeys(CAMS, "rtsp://127.0.0.1:9/unused"))
    text = text.replace('method = "pnp"', 'method = "2dfm-ransac"\npose_refine = "none"\nfallback = "pnp"', 1)
    text = text.replace("[retrieval]", f'[pointmap]\nmodel = "{url}"\nunavailable_alarm_s = 0\n{pointmap}\n[retrieval]', 1)
    (tmp / "site.toml").write_text(text)
    by_name = dict(zip(CAMS, frames, strict=True))
    agent = Agent(load_config(tmp / "site.toml"),
                  reader_factory=lambda cam, cap: FrameSequence(cam, cap, [by_name[cam.name]]))
    agent.initialise()
    agent.start_readers()
    return agent


def _rows(db: Path) -> list[dict]:
    with Store.open(db, readonly=True) as s:
        rows = s.query("SELECT id, camera, method, status, reason, extras FROM registrations ORDER BY id")
        return [dict(r, extras=json.loads(r["extras"] or "{}")) for r in rows]


def _alarms(agent: Agent) -> set[tuple[str | None, str]]:
    with Store.open(agent.cfg.database_path, readonly=True) as s:
        return {(a.camera, a.kind) for a in s.active_alarms()}


def _tick_all(agent: Agent) -> None:
    errors: list[BaseException] = []

    def tick(name: str) -> None:
        try:
            assert agent.process_tick(name) is not None
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=tick, args=(n,)) for n in CAMS]
    for t in threads:
        t.start()
    for t in threads:
        t.join(300)
    assert not any(t.is_alive() for t in threads), "a camera's tick never ended"
    assert not errors, errors


def test_server_killed_falls_back_to_pnp_and_resumes_when_restarted(reference_tiny, sim_tiny, triton_model, tmp_path):
    server = start_triton(triton_model, tmp_path)
    agent = _agent(tmp_path, reference_tiny, _frames(Path(sim_tiny)), server.url("grpc"))
    try:
        _tick_all(agent)  # the server answers: the paper's method
        rows = _rows(agent.cfg.database_path)
        assert [r["method"] for r in rows] == ["2dfm-ransac"] * 2
        assert all(r["extras"]["pointmap_model"] == f"triton:{server.url('grpc')}" for r in rows)

        server.stop()  # the GPU box goes away mid-run
        _tick_all(agent)
        agent._pointmap_job()
        rows = _rows(agent.cfg.database_path)
        assert len(rows) == 4
        fallback = rows[2:]
        assert [r["method"] for r in fallback] == ["pnp"] * 2 and {r["camera"] for r in fallback} == set(CAMS)
        for r in fallback:
            assert r["extras"]["fallback"]["from"] == "2dfm-ransac"
            assert "pointmap server away" in r["extras"]["fallback"]["reason"]
            assert "pointmap_model" not in r["extras"]
        assert (None, "pointmap_unavailable") in _alarms(agent)
        health = agent.pointmap_health()
        assert health["state"] == "down" and sum(health["errors"].values()) >= 2
        assert "pointmap server down" in agent.status_line()
        with Store.open(agent.cfg.database_path, readonly=True) as s:
            assert s.integrity_check() == ["ok"]

        server.start()  # same ports
        for _ in range(20):  # the channel reconnects within its capped back-off (a frame may still fall back)
            _tick_all(agent)
            if _rows(agent.cfg.database_path)[-1]["method"] == "2dfm-ransac":
                break
        agent._pointmap_job()
        last = _rows(agent.cfg.database_path)[-2:]
        assert [r["method"] for r in last] == ["2dfm-ransac"] * 2
        assert (None, "pointmap_unavailable") not in _alarms(agent)
        assert agent.pointmap_health()["state"] == "up"
    finally:
        agent.stop()
        server.stop()


def test_server_past_the_deadline_counts_timeouts_and_no_camera_stalls(reference_tiny, sim_tiny, triton_model, tmp_path):
    server = start_triton(triton_model, tmp_path, "--sleep-s=5")
    agent = _agent(tmp_path, reference_tiny, _frames(Path(sim_tiny)), server.url("grpc"),
                   pointmap="timeout_s = 0.5\nmax_in_flight = 1")
    try:
        _tick_all(agent)  # both cameras at once, one slot: the second waits for it at most its own deadline
        rows = _rows(agent.cfg.database_path)
        assert sorted(r["camera"] for r in rows) == list(CAMS)
        assert all(r["method"] == "pnp" and "fallback" in r["extras"] for r in rows)
        errors = agent.pointmap_health()["errors"]
        assert errors["timeout"] + errors["busy"] == 2 and errors["timeout"] >= 1
    finally:
        agent.stop()
        server.stop()
