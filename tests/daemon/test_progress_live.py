"""The daemon judges the plan live: a real daemon init on a real SQLite file with ``[progress] ifc``, the site
model fed clouds and saved as the site-model job saves it; the plan's elements are judged against the saved
copy. The plan is read after ``READY=1``, on a thread of its own (a real start with a real sd_notify socket).
A plan that cannot be read never stops the daemon (ERROR log and the ``progress_ifc_failed`` warning),
and a judgement that cannot be written is counted by the store guard and leaves the stored state whole. The last
test lets the scheduler's own site-model job run."""

from __future__ import annotations

import logging
import shutil
import sqlite3
import tempfile
from pathlib import Path

from edgeagent.config import load_config
from edgeagent.daemon import Agent
from edgeagent.store.db import Store
from edgeagent.store.progress import PROGRESS_IFC_FAILED, load_progress
from tests.progress.ifc_maker import make_ifc
from tests.progress.test_status import PLAN, T0, TOP, _cloud
from tests.sitemodel.test_persist import _result


def _config(tmp_path, reference, ifc, interval_s: float = 1.0, save_every_s: float = 300.0) -> object:
    state = tmp_path / "state"
    state.mkdir(exist_ok=True)
    path = tmp_path / "site.toml"
    path.write_text(f'[site]\nstate_dir = "{state}"\nreference = "{reference}"\naoi = [-10.0, -10.0, 10.0, 10.0]\n'
                    f"[sitemodel]\nenabled = true\nz_max = 8.0\nsave_every_s = {save_every_s}\n"
                    f'[progress]\nifc = "{ifc}"\ninterval_s = {interval_s}\nconfirm = 1\n')
    return load_config(path)


def _start(cfg) -> Agent:
    """The init steps the plan needs, then its reader thread, waited for."""
    agent = Agent(cfg)
    agent.init_config()
    agent.init_database()
    agent.init_notify()
    agent.init_alarms()
    agent.init_progress()
    loader = agent.start_progress()
    if loader is not None:
        loader.join(60.0)
        assert not loader.is_alive()
    return agent


def _feed(agent: Agent, t: float) -> None:
    for i in range(3):
        agent.sitemodel.observe("top", _result((TOP, None), _cloud()), t + 60.0 * i)


def _active(cfg) -> dict[str, object]:
    with Store.open(cfg.database_path, readonly=True) as s:
        return {a.kind: a for a in s.active_alarms()}


def test_the_daemon_judges_the_plan_after_a_site_model_save(tmp_path, fabricated_reference):
    cfg = _config(tmp_path, fabricated_reference, make_ifc(tmp_path / "plan.ifc", PLAN))
    agent = _start(cfg)
    try:
        assert agent.progress is not None and len(agent.progress.plan.elements) == len(PLAN)
        assert agent.sitemodel.on_saved is not None
        _feed(agent, T0)
        assert agent.sitemodel.save(agent._guarded_write)  # what the site-model job runs
        with Store.open(cfg.database_path, readonly=True) as s:
            rows = {r.name: r for r in load_progress(s)}
        assert {n: r.status for n, r in rows.items()} == {"slab": "built", "built": "built", "not_built": "not built",
                                                          "unseen": "unseen", "half": "partly built"}
        assert rows["built"].cameras == ("top",) and rows["built"].storey == "Level 0"
        assert agent.progress.judgements == 1
        assert PROGRESS_IFC_FAILED not in _active(cfg)

        # A judgement that cannot be written (another writer holds the lock): counted, the outage begun,
        # the stored state as it was.
        before = rows
        failures = agent.metrics.store_failures
        with agent.store._lock:
            agent.store._conn.execute("PRAGMA busy_timeout = 100")
        other = sqlite3.connect(cfg.database_path)
        other.execute("BEGIN IMMEDIATE")
        try:
            agent.progress._judged = None  # due now
            assert agent.progress.judge(agent.sitemodel.model, agent._guarded_write) is None
        finally:
            other.rollback()
            other.close()
        assert agent.metrics.store_failures > failures
        failing = agent.store_failing()  # the outage the guard keeps (store_failing is raised after alarms.raise_after)
        assert failing is not None and "saving the plan's progress" in failing[1]
        with Store.open(cfg.database_path, readonly=True) as s:
            assert {r.name: r for r in load_progress(s)} == before
    finally:
        agent.stop()


def test_an_unreadable_plan_is_logged_alarmed_and_the_daemon_runs_on(tmp_path, fabricated_reference, caplog):
    bad = tmp_path / "plan.ifc"
    bad.write_text("this is not an IFC file\n")
    cfg = _config(tmp_path, fabricated_reference, bad)
    logging.getLogger("edgeagent").addHandler(caplog.handler)
    try:
        with caplog.at_level(logging.ERROR, logger="edgeagent"):
            agent = _start(cfg)
    finally:
        logging.getLogger("edgeagent").removeHandler(caplog.handler)
    try:
        assert agent.progress is None and agent.sitemodel.on_saved is None
        errors = [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR]
        assert any(str(bad) in m and "cannot open as IFC" in m for m in errors), errors
        alarm = _active(cfg)[PROGRESS_IFC_FAILED]
        assert alarm.camera is None and alarm.severity == "warning"
        assert str(bad) in alarm.message and "cannot open as IFC" in alarm.message
        _feed(agent, T0)
        assert agent.sitemodel.save(agent._guarded_write)  # the site model goes on
    finally:
        agent.stop()
    # Fixed and restarted: the plan is read, the warning cleared.
    make_ifc(bad, PLAN)
    agent = _start(cfg)
    try:
        assert agent.progress is not None
        assert PROGRESS_IFC_FAILED not in _active(cfg)
    finally:
        agent.stop()


def test_a_plan_not_placed_in_the_site_frame_is_refused_with_its_reason(tmp_path, fabricated_reference):
    cfg = _config(tmp_path, fabricated_reference, make_ifc(tmp_path / "plan.ifc", PLAN, crs="EPSG:25832"))
    agent = _start(cfg)
    try:
        assert agent.progress is None
        msg = _active(cfg)[PROGRESS_IFC_FAILED].message
        assert "EPSG:25832" in msg and "ifc_to_site" in msg
    finally:
        agent.stop()


def test_interval_zero_reads_no_plan(tmp_path, fabricated_reference):
    cfg = _config(tmp_path, fabricated_reference, tmp_path / "missing.ifc", interval_s=0.0)
    agent = _start(cfg)
    try:
        assert agent.progress is None and PROGRESS_IFC_FAILED not in _active(cfg)  # not read at all
    finally:
        agent.stop()


def test_ready_comes_before_the_plan_is_read_and_a_bad_plan_still_raises_the_alarm(tmp_path, reference_tiny):
    """A real start (``initialise``, ``start``: the tiny site's reference bundle, its retrieval index and the
    database, no camera) with a real sd_notify socket: READY=1 is sent with nothing of
    the IFC read (no plan, no alarm yet); the plan's reader thread then reads it. A file that is no IFC is
    found after READY the same way, and raises ``progress_ifc_failed`` with its reason."""
    from edgeagent.sdnotify import Notifier
    from tests.agent.conftest import NotifySocket, wait_for

    ifc = make_ifc(tmp_path / "plan.ifc", PLAN)
    for plan_file, good in ((ifc, True), (tmp_path / "bad.ifc", False)):
        if not good:
            plan_file.write_text("this is not an IFC file\n")
        cfg = _config(tmp_path, reference_tiny, plan_file)
        sock_dir = Path(tempfile.mkdtemp(prefix="ea-notify-"))  # AF_UNIX paths are short
        ns = NotifySocket(sock_dir / "n.sock")
        agent = Agent(cfg, notifier=Notifier(str(ns.path)))
        try:
            agent.initialise()
            assert ns.seen("READY=1")
            # Ready, and nothing of the IFC read: no plan, no reader thread yet, no alarm either way.
            assert agent.progress is None and agent.progress_loader is None
            assert agent.sitemodel.on_saved is None and PROGRESS_IFC_FAILED not in _active(cfg)
            agent.start()
            assert agent.progress_loader is not None
            agent.progress_loader.join(60.0)
            if good:
                assert agent.progress is not None and len(agent.progress.plan.elements) == len(PLAN)
                assert agent.sitemodel.on_saved is not None
                assert agent.progress._geometry is not None  # computed on the reader thread, not at a judgement
                assert PROGRESS_IFC_FAILED not in _active(cfg)
            else:
                assert wait_for(lambda c=cfg: PROGRESS_IFC_FAILED in _active(c), 10)
                msg = _active(cfg)[PROGRESS_IFC_FAILED].message
                assert str(plan_file) in msg and "cannot open as IFC" in msg
                assert agent.progress is None and agent.sitemodel.on_saved is None
        finally:
            agent.stop()
            ns.close()
            shutil.rmtree(sock_dir, ignore_errors=True)


def test_the_site_model_job_of_a_started_daemon_judges_the_plan(tmp_path, fabricated_reference):
    """The scheduler's own site-model job (a save every second) of a started daemon judges the plan."""
    from tests.agent.conftest import wait_for

    cfg = _config(tmp_path, fabricated_reference, make_ifc(tmp_path / "plan.ifc", PLAN), save_every_s=1.0)
    agent = _start(cfg)
    try:
        agent.start_scheduler()
        _feed(agent, T0)

        def judged() -> bool:
            with Store.open(cfg.database_path, readonly=True) as s:
                return len(load_progress(s)) == len(PLAN)

        assert wait_for(judged, 20)
        assert agent.progress.judgements >= 1
    finally:
        agent.stop()
