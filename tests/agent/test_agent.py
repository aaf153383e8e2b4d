"""The daemon end to end: real RTSP server on loopback streaming the sim camera, real pnp registration
against the sim's reference bundle, real SQLite, a real sd_notify socket."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from edgeagent.config import load_config
from edgeagent.daemon import Agent, RestartLimit
from edgeagent.sdnotify import Notifier
from edgeagent.store.db import Store
from tests.agent.conftest import PASSWORD, FrameSequence, render_config, wait_for

rtsp = pytest.mark.rtsp


def _ok_cameras(db: Path) -> set[str]:
    if not db.exists():
        return set()
    with Store.open(db, readonly=True) as s:
        return {r["camera"] for r in s.query("SELECT DISTINCT camera FROM registrations WHERE status = 'ok'")}


def test_restart_limit_suspends_with_growing_cooldown():
    lim = RestartLimit(max_restarts=2, window_s=100.0, cooldown_s=10.0)
    assert lim.failure(0.0) == 0.0 and lim.failure(1.0) == 0.0
    assert lim.failure(2.0) == 10.0 and lim.suspended(5.0) and not lim.suspended(12.5)
    for t in (13.0, 14.0):
        assert lim.failure(t) == 0.0
    assert lim.failure(15.0) == 20.0  # the second cool-down doubles
    lim.success()
    for t in (40.0, 41.0):
        lim.failure(t)
    assert lim.failure(42.0) == 10.0
    assert lim.failure(500.0) == 0.0  # old failures leave the window


@rtsp
def test_daemon_registers_survives_a_dead_camera_and_a_full_database(reference_tiny, sim_tiny, sim_rtsp, tmp_path, notify_socket, caplog):
    caplog.set_level("INFO", logger="edgeagent")
    state = tmp_path / "state"
    state.mkdir()
    cams = {"jib": sim_rtsp.url("jib", user="viewer", password=PASSWORD), "jib2": sim_rtsp.url("jib2"), "dead": sim_rtsp.url("nothing-here")}
    (tmp_path / "site.toml").write_text(render_config(state, reference_tiny, cams))
    cfg = load_config(tmp_path / "site.toml")
    agent = Agent(cfg, notifier=Notifier(str(notify_socket.path)))
    try:
        agent.initialise()
        assert notify_socket.seen("READY=1")  # bundle, models and database are loaded
        agent.start()
        db = cfg.database_path
        # Both live cameras register; the dead one neither blocks them nor stops the daemon.
        assert wait_for(lambda: _ok_cameras(db) >= {"jib", "jib2"}, 150), agent.camera_counters()
        assert wait_for(lambda: notify_socket.seen("WATCHDOG=1"), 15)
        with Store.open(db, readonly=True) as s:
            rows = s.recent_registrations(n=20)
            alarms = {(a.camera, a.kind) for a in s.active_alarms()}
            states = s.camera_states()
        ok = [r for r in rows if r.status == "ok"]
        assert ok and all(r.method == "pnp" and r.survey_image for r in ok)
        assert ("dead", "stream_down") in alarms
        assert states["dead"].state in ("reconnecting", "down") and states["jib"].state == "live"
        assert "404" in (states["dead"].last_error or "")
        # The cameras' keyframes (registration.keyframes, on by default) in the counters /metrics reads.
        kf = agent.frame_path.keyframes
        assert kf.enabled and agent.camera_counters()["jib"]["keyframes"] == {"count": kf.count("jib"),
                                                                               "bytes": kf.nbytes("jib")}
        assert any("STATUS=3 cameras" in m for m in notify_socket.drain())

        # The camera that was down at start appears: picked up, registered, its alarm cleared.
        sim_rtsp.start_stream("nothing-here", Path(sim_tiny) / "cameras" / "jib" / "video.mp4")
        assert wait_for(lambda: "dead" in _ok_cameras(db), 90), agent.camera_counters()

        def dead_cleared() -> bool:
            with Store.open(db, readonly=True) as s:
                return ("dead", "stream_down") not in {(a.camera, a.kind) for a in s.active_alarms()}

        assert wait_for(dead_cleared, 20)

        # A full disk: registration writes fail -> store_failing, the daemon keeps going.
        pages = agent.store.query("PRAGMA page_count")[0]["page_count"]
        agent.store.set_max_page_count(pages + 1)
        failures = agent.metrics.store_failures
        assert wait_for(lambda: (None, "store_failing") in agent.monitor.active(), 90), agent.camera_counters()
        assert agent.metrics.store_failures > failures
        agent.store.set_max_page_count(1073741823)  # space is back
        with Store.open(db, readonly=True) as s:
            before = s.counts()["registrations"]

        def recovered() -> bool:
            with Store.open(db, readonly=True) as s:
                kinds = [a.kind for a in s.alarms(50)]
                return "store_failing" in kinds and s.counts()["registrations"] > before

        assert wait_for(recovered, 90), agent.camera_counters()
        assert all(c["crashes"] == 0 for c in agent.camera_counters().values())
    finally:
        t0 = time.monotonic()
        agent.stop()
        stop_s = time.monotonic() - t0
    assert stop_s < 10.0
    assert notify_socket.seen("STOPPING=1")
    with Store.open(cfg.database_path, readonly=True) as s:
        assert s.integrity_check() == ["ok"]
        stored_text = repr(s.query("SELECT * FROM cameras")) + repr(s.query("SELECT * FROM camera_state")) + repr(s.alarms(100))
    assert PASSWORD not in stored_text and PASSWORD not in caplog.text


def _children(pid: int) -> set[int]:
    from edgeagent.bench.soak import child_pids

    return set(child_pids(pid))


@rtsp
def test_edgeagent_run_stops_on_sigterm_within_10s(reference_tiny, sim_rtsp, tmp_path, notify_socket):
    state = tmp_path / "state"
    state.mkdir()
    config = tmp_path / "site.toml"
    config.write_text(render_config(state, reference_tiny, {"jib": sim_rtsp.url("jib", user="viewer", password=PASSWORD)}))
    env = {**os.environ, "NOTIFY_SOCKET": str(notify_socket.path), "WATCHDOG_USEC": "20000000", "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "edgeagent", "run", "--config", str(config)], env=env,
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for(lambda: notify_socket.seen("READY=1") or proc.poll() is not None, 120)
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        assert wait_for(lambda: notify_socket.seen("WATCHDOG=1"), 30)
        assert wait_for(lambda: len(_children(proc.pid)) >= 1, 30)  # the camera's grabber process
        children = _children(proc.pid)
        proc.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        _, err = proc.communicate(timeout=30)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err[-3000:]
    assert elapsed < 10.0
    assert notify_socket.seen("STOPPING=1")
    assert "received SIGTERM" in err and PASSWORD not in err
    assert wait_for(lambda: not any(Path(f"/proc/{c}").exists() for c in children), 5)  # no orphaned grabber


def test_bad_model_fails_fast_at_start(reference_tiny, tmp_path):
    state = tmp_path / "state"
    state.mkdir()
    broken = tmp_path / "broken.onnx"
    broken.write_bytes(b"not an onnx file")
    text = render_config(state, reference_tiny, {}).replace("[retrieval]", f'[pointmap]\nmodel = "{broken}"\n[retrieval]')
    config = tmp_path / "site.toml"
    config.write_text(text)
    proc = subprocess.run([sys.executable, "-m", "edgeagent", "run", "--config", str(config)],
                          capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert proc.returncode == 2, proc.stderr
    assert str(broken) in proc.stderr
    assert not (state / "edgeagent.db").exists()  # nothing started before the model was checked


def test_featureless_frame_is_stored_as_a_failed_registration_not_a_crash(reference_tiny, tmp_path):
    import numpy as np

    state = tmp_path / "state"
    state.mkdir()
    (tmp_path / "site.toml").write_text(render_config(state, reference_tiny, {"cam": "rtsp://127.0.0.1:9/unused"}))
    grey = np.full((540, 960, 3), 128, np.uint8)  # a covered lens: nothing to retrieve or match
    agent = Agent(load_config(tmp_path / "site.toml"), reader_factory=lambda cam, cap: FrameSequence(cam, cap, [grey], fresh=False))
    agent.initialise()
    try:
        agent.start_readers()
        rid = agent.process_tick("cam")
        assert agent.process_tick("cam") is None  # the same frame is not registered twice
        with Store.open(agent.cfg.database_path, readonly=True) as s:
            row = s.registration(rid)
            alarms = {(a.camera, a.kind) for a in s.active_alarms()}
        assert row.status in ("failed", "rejected") and row.reason
        assert ("cam", "registration_failing") in alarms  # raise_after = 1 in the test config
        assert agent.camera_counters()["cam"]["no_frame"] == 1
    finally:
        agent.stop()


def test_a_store_outage_loses_registrations_loudly_and_status_still_sees_the_daemon(reference_tiny, tmp_path):
    """A full database (SQLite's page limit on the daemon's own file): every registration made meanwhile
    is logged as LOST with the reason and counted, never as a registration; ``status`` (reading the
    files as another process would) says "running, store failing since ..." with exit 3, then 0 once space
    is back, and 1 after the daemon stopped."""
    import logging

    import numpy as np

    from edgeagent.tui.report import read_status

    def status() -> tuple[int, str]:
        """``edgeagent status`` in a process of its own, as an operator or a monitoring script runs it."""
        proc = subprocess.run([sys.executable, "-m", "edgeagent", "status", "--config", str(config)],
                              capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
        return proc.returncode, proc.stdout + proc.stderr

    class Records(logging.Handler):
        """The agent's log records, once each (the edgeagent tree stops propagating after `cli.main`)."""

        def __init__(self):
            super().__init__(logging.INFO)
            self.records: list[logging.LogRecord] = []

        def emit(self, record):
            self.records.append(record)

    records = Records()
    agent_log = logging.getLogger("edgeagent.daemon")
    agent_log.addHandler(records)
    old_level = agent_log.level
    agent_log.setLevel(logging.INFO)
    state = tmp_path / "state"
    state.mkdir()
    config = tmp_path / "site.toml"
    config.write_text(render_config(state, reference_tiny, {"cam": "rtsp://127.0.0.1:9/unused"}, interval_s=1.0))
    cfg = load_config(config)
    grey = np.full((540, 960, 3), 128, np.uint8)  # nothing to match: a quick refused registration each tick
    agent = Agent(cfg, reader_factory=lambda cam, cap: FrameSequence(cam, cap, [grey]))
    db = cfg.database_path
    try:
        agent.initialise()
        agent.start()
        assert wait_for(lambda: read_status(cfg).registrations_total >= 2, 60), agent.camera_counters()
        assert status()[0] == 0

        pages = agent.store.query("PRAGMA page_count")[0]["page_count"]
        agent.store.set_max_page_count(pages)  # the disk is full from here on
        assert wait_for(lambda: agent.metrics.registrations_lost >= 2, 120), agent.camera_counters()
        assert wait_for(lambda: read_status(cfg).agent.store_failing_since is not None, 30)
        snap = read_status(cfg)
        assert snap.agent.running and snap.agent.summary.startswith("running, store failing since ")
        assert str(db) in snap.agent.store_error and "full" in snap.agent.store_error
        code, text = status()
        assert code == 3 and "agent running, STORE FAILING since " in text and "database or disk is full" in text
        # Retention (first run 30 s after start) commits on a full disk when it has nothing to delete:
        # that is no sign that registrations can be saved again, and must not end the outage.
        # (A registration row small enough for the free space left in the file's pages is really saved: that
        # ends the outage rightly, and the next failure starts a new one.)
        before = read_status(cfg)
        since, saved = before.agent.store_failing_since, before.registrations_total
        assert wait_for(lambda: "retention" in agent.metrics.latencies_ms, 90)
        after = time.time()
        assert wait_for(lambda: read_status(cfg).agent.last_beat > after, 30)  # a heartbeat since then
        now = read_status(cfg)
        assert now.agent.store_failing_since == since or now.registrations_total > saved

        agent.store.set_max_page_count(1073741823)  # space is back
        assert wait_for(lambda: read_status(cfg).agent.store_failing_since is None, 60)
        assert status()[0] == 0
    finally:
        agent.stop()
        agent_log.removeHandler(records)
        agent_log.setLevel(old_level)
    code, text = status()
    assert code == 1 and "agent NOT RUNNING" in text  # stopped: no daemon holds the lock

    lost = [r for r in records.records if " LOST (not saved: " in r.getMessage()]
    # A tick that finished as the agent stopped logs "dropped at stop (not stored)": made, but neither stored
    # nor lost (its row was never attempted), so it is not counted.
    made = [r for r in records.records if r.getMessage().startswith("camera cam: registration ")
            and "dropped at stop" not in r.getMessage()]
    assert lost and all(r.levelno == logging.ERROR and str(db) in r.getMessage() for r in lost)
    # A blank frame (nothing for retrieval) is the frame-quality gate's rejection ("blank/occluded").
    assert all(r.getMessage().startswith("camera cam: registration rejected LOST (not saved: ") for r in lost)
    assert len(lost) == agent.metrics.registrations_lost == agent.camera_counters()["cam"]["lost"]
    with Store.open(db, readonly=True) as s:
        stored = s.counts()["registrations"]
    # Every registration logged as made is in the database; the others were logged as lost.
    assert len(made) - len(lost) == stored


_RUN_WITH_A_DISK_THAT_FILLS = """
import resource, signal, sys
from edgeagent.cli import main
# SIGUSR1 toggles a 4 KiB file-size limit on this daemon: every database and WAL write then fails (EFBIG,
# as ENOSPC on a full disk would), while files of up to 4 KiB (the heartbeat file) can still be rewritten.
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
hard = resource.getrlimit(resource.RLIMIT_FSIZE)[1]
def toggle(*_):
    full = resource.getrlimit(resource.RLIMIT_FSIZE)[0] != hard
    resource.setrlimit(resource.RLIMIT_FSIZE, (hard if full else 4096, hard))
signal.signal(signal.SIGUSR1, toggle)
sys.exit(main(["run", "--config", sys.argv[1]]))
"""


def test_status_sees_a_live_daemon_whose_heartbeat_row_cannot_be_written(reference_tiny, tmp_path, notify_socket):
    """``edgeagent run`` whose database writes all fail (a real file-size limit): the agent row goes stale,
    yet ``status`` says "running, store failing since ..." (exit 3), not "NOT RUNNING"."""
    from edgeagent.store.reader import HEARTBEAT_INTERVAL_S, STALE_AFTER_BEATS

    state = tmp_path / "state"
    state.mkdir()
    config = tmp_path / "site.toml"
    config.write_text(render_config(state, reference_tiny, {}))  # no cameras: the heartbeat alone
    db = state / "edgeagent.db"
    env = {**os.environ, "NOTIFY_SOCKET": str(notify_socket.path), "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-c", _RUN_WITH_A_DISK_THAT_FILLS, str(config)], env=env,
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def status() -> tuple[int, str]:
        p = subprocess.run([sys.executable, "-m", "edgeagent", "status", "--config", str(config)],
                           capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
        return p.returncode, p.stdout + p.stderr

    def row_age() -> float:
        with Store.open(db, readonly=True) as s:
            return time.time() - s.agent()["last_beat"]

    try:
        assert wait_for(lambda: notify_socket.seen("READY=1") or proc.poll() is not None, 120)
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        assert wait_for(lambda: db.exists() and status()[0] == 0, 30)
        proc.send_signal(signal.SIGUSR1)  # the disk is full
        stale = STALE_AFTER_BEATS * HEARTBEAT_INTERVAL_S
        assert wait_for(lambda: row_age() > stale + 2, 90)  # the row says "dead" ...
        code, text = status()
        assert proc.poll() is None
        assert code == 3, text  # ... status knows better
        assert "agent running, STORE FAILING since " in text and str(db) in text and "NOT RUNNING" not in text
        proc.send_signal(signal.SIGUSR1)  # space is back
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err[-3000:]
    assert "saving the agent heartbeat failed" in err
    code, text = status()
    assert code == 1 and "agent NOT RUNNING" in text
    assert not (state / "edgeagent.db.beat").exists()  # a clean stop leaves no heartbeat behind
