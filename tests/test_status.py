"""``edgeagent status``: text and JSON, exit codes for scripts (0 running, 1 not running / no database)."""

from __future__ import annotations

import json

import pytest

from edgeagent.cli import main
from edgeagent.config import load_config
from edgeagent.tui.report import read_status, status_dict, status_text
from tests.tui.sample_db import NOW, make_sample_db, make_schema_db, write_config


@pytest.fixture
def cfg_path(tmp_path):
    db = tmp_path / "edgeagent.db"
    return write_config(tmp_path, db), db


def test_status_text_of_a_running_agent(cfg_path):
    path, db = cfg_path
    make_sample_db(db)
    text = status_text(read_status(load_config(path), clock=lambda: NOW))
    assert "agent running: pid 4242, edgeagent 0.1.0, up 3 h 02 min, heartbeat 2.0 s ago" in text
    lines = text.splitlines()
    crane = next(line for line in lines if line.startswith("crane-north"))
    assert crane.split() == ["crane-north", "crane", "live", "5.0", "0.4", "s", "10", "s", "ok", "2dfm-ransac",
                             "886", "0.137", "3.200", "400", "0.29", "1.4°", "–", "0", "ok"]  # Calib.: none yet
    assert "[critical] gate-ptz stream_down, 90 s ago: no frame for 90 s (> 30 s)" in text
    # The cleared alarms are not listed as active.
    assert "store_failing" not in text and "active alarms: 2" in text


def test_status_json_and_exit_codes(cfg_path, capsys):
    path, db = cfg_path
    make_sample_db(db, agent="stopped", now=1.0e9)  # a beat far in the past
    assert main(["status", "--config", str(path), "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)
    assert doc["running"] is False and doc["agent"]["summary"].startswith("not running: last heartbeat")
    assert [c["name"] for c in doc["cameras"]] == ["crane-north", "gate-ptz", "tower-east"]
    assert {a["kind"] for a in doc["active_alarms"]} == {"stream_down", "registration_failing"}


def test_status_exit_0_when_running(cfg_path, capsys):
    path, db = cfg_path
    con = make_schema_db(db)
    import time

    con.execute("INSERT INTO agent VALUES (1, 7, '0.1.0', ?, ?, NULL, 'x', NULL)", (time.time() - 60, time.time()))
    con.close()
    assert main(["status", "--config", str(path)]) == 0
    out = capsys.readouterr().out
    assert "agent running: pid 7" in out and "no cameras in the database yet" in out


def test_status_without_database(cfg_path, capsys):
    path, db = cfg_path
    assert main(["status", "--config", str(path)]) == 1
    assert f"{db}: database not found: the daemon has not run yet" in capsys.readouterr().err
    assert main(["status", "--config", str(path), "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)
    assert doc["running"] is False and "has not run yet" in doc["error"]


def test_status_on_the_store_fixture(filled_db, tmp_path):
    """The store engineer's fixture (written through Store) reads back as the dashboard shows it."""
    from tests.fixtures.store import FILLED_NOW, FILLED_PASSWORD

    cfg = load_config(write_config(tmp_path, filled_db))
    snap = read_status(cfg, clock=lambda: FILLED_NOW)
    doc = status_dict(snap)
    assert snap.agent.running and snap.agent.pid == 4242
    assert [c.name for c in snap.cameras] == ["crane-north", "gate", "ptz-east"]
    assert snap.camera("ptz-east").health == "critical"
    assert FILLED_PASSWORD not in json.dumps(doc, default=str)
    assert FILLED_PASSWORD not in status_text(snap)


# ------------------------------------------------------------------ the heartbeat file and the lock (issue 17)


def _beat_file(db, **fields):
    import os

    from edgeagent.store.beat import BeatFile

    beat = BeatFile(db).open()
    beat.write({"pid": os.getpid(), "version": "0.1.0", "started": NOW - 600, "beat": NOW - 1.0,
                "site_name": "demo-site", "status": "1 cameras", **fields})
    return beat


def test_a_fresh_heartbeat_file_outvotes_a_stale_row_and_names_the_store_failure(cfg_path):
    from edgeagent.store.lock import InstanceLock
    from edgeagent.tui.report import exit_code

    path, db = cfg_path
    make_sample_db(db, agent="stopped")  # the row's beat is 1 h old: the disk filled up an hour ago
    with InstanceLock(db):  # the daemon is alive and holds its lock
        beat = _beat_file(db, store_failing_since=NOW - 3600.0,
                          store_error=f"{db}: saving the agent heartbeat failed: database or disk is full")
        snap = read_status(load_config(path), clock=lambda: NOW)
        beat.close()
    a = snap.agent
    assert a.running and a.beat_age_s == 1.0 and a.store_failing_since == NOW - 3600.0
    assert a.summary == f"running, store failing since 2027-01-15 07:00:00Z ({db}: saving the agent heartbeat failed: database or disk is full)"
    assert exit_code(snap) == 3
    text = status_text(snap)
    assert "agent running, STORE FAILING since 2027-01-15 07:00:00Z (1 h 00 min ago)" in text and "NOT RUNNING" not in text
    assert status_dict(snap)["store_failing_since"] == NOW - 3600.0


def test_a_fresh_beat_without_a_daemon_holding_the_lock_is_not_running(cfg_path):
    from edgeagent.store.lock import InstanceLock

    path, db = cfg_path
    make_sample_db(db)  # the row's beat is 2 s old ...
    InstanceLock(db).acquire().release()  # ... but the daemon that wrote it is gone (kill -9)
    beat = _beat_file(db)
    beat.close(remove=False)
    snap = read_status(load_config(path), clock=lambda: NOW)
    assert not snap.agent.running and snap.agent.summary.startswith(f"not running: no daemon holds {db}.lock")


def test_status_exit_3_while_the_store_fails(cfg_path, capsys):
    import time

    from edgeagent.store.lock import InstanceLock

    path, db = cfg_path
    make_sample_db(db, agent="stopped", now=time.time())
    with InstanceLock(db):
        beat = _beat_file(db, beat=time.time(), store_failing_since=time.time() - 30, store_error="disk is full")
        assert main(["status", "--config", str(path)]) == 3
        assert "STORE FAILING" in capsys.readouterr().out
        assert main(["status", "--config", str(path), "--json"]) == 3
        doc = json.loads(capsys.readouterr().out)
        beat.close()
    assert doc["running"] is True and doc["agent"]["store_error"] == "disk is full"


def test_a_heartbeat_record_stays_inside_its_preallocated_size(tmp_path):
    from edgeagent.store.beat import BEAT_SIZE, read_beat

    db = tmp_path / "x.db"
    beat = _beat_file(db, status="s" * 5000, store_error="e" * 5000, store_failing_since=1.0)
    assert (tmp_path / "x.db.beat").stat().st_size == BEAT_SIZE
    info = read_beat(db)
    assert info["beat"] == NOW - 1.0 and info["store_failing_since"] == 1.0 and info["store_error"].endswith("...")
    beat.close()
    assert read_beat(db) is None and not (tmp_path / "x.db.beat").exists()


# ------------------------------------------------------------------ --fail-on (issue 20)


def test_fail_on_critical_exits_4_with_a_critical_alarm_active_and_0_without(cfg_path, capsys):
    import time

    from edgeagent.store.db import Store

    path, db = cfg_path
    con = make_schema_db(db)
    con.execute("INSERT INTO agent VALUES (1, 7, '0.1.0', ?, ?, NULL, 'x', NULL)", (time.time() - 60, time.time()))
    con.close()
    with Store.open(db) as store:
        store.raise_alarm("store_failing", "disk full", severity="critical")
        store.raise_alarm("stream_frozen", "frozen", severity="warning")
    args = ["status", "--config", str(path)]
    assert main(args) == 0  # without --fail-on, alarms do not change the exit status
    assert main([*args, "--fail-on", "critical"]) == 4  # its own code: not 1, "not running"
    assert main([*args, "--fail-on", "warning", "--json"]) == 4
    with Store.open(db) as store:
        store.clear_alarm("store_failing")
    assert main([*args, "--fail-on", "critical"]) == 0
    assert main([*args, "--fail-on", "warning"]) == 4
    with Store.open(db) as store:
        store.clear_alarm("stream_frozen")
    assert main([*args, "--fail-on", "warning"]) == 0
    capsys.readouterr()


def test_fail_on_keeps_not_running_and_store_failing():
    from edgeagent.commands.status import fail_on_exit

    assert fail_on_exit(1, [], "critical") == 1  # not running stays 1
    assert fail_on_exit(3, [], "critical") == 3  # running, store failing stays 3
    assert fail_on_exit(0, ["info"], "warning") == 0
    assert fail_on_exit(0, ["critical"], None) == 0
    assert fail_on_exit(0, ["critical"], "warning") == 4


def test_status_json_of_a_stopped_agent_says_every_camera_is_stale_as_the_text_does(cfg_path, capsys):
    """A stopped agent's last written camera rows say live/ok; the JSON must not (issue 32)."""
    path, db = cfg_path
    make_sample_db(db, agent="stopped")
    cfg = load_config(path)
    snap = read_status(cfg, clock=lambda: NOW)
    doc = json.loads(json.dumps(status_dict(snap, {c.name: c.interval_s for c in cfg.cameras}), default=str))
    assert doc["running"] is False and doc["cameras"]
    stored = {c["name"]: (c["stored_state"], c["stored_health"]) for c in doc["cameras"]}
    assert any(st == "live" for st, _ in stored.values())  # what the rows hold ...
    for c in doc["cameras"]:  # ... is not what the JSON reports
        if c["stored_state"] is not None:
            assert c["state"] == "stale" and c["health"] == "stale" and c["fresh"] is False, c
    text = status_text(snap)
    assert "stale" in text and "NOT RUNNING" in text


def test_status_json_of_a_running_agent_keeps_fresh_cameras_as_stored(filled_db, tmp_path):
    from tests.fixtures.store import FILLED_NOW

    cfg = load_config(write_config(tmp_path, filled_db))
    doc = status_dict(read_status(cfg, clock=lambda: FILLED_NOW), {c.name: c.interval_s for c in cfg.cameras})
    fresh = [c for c in doc["cameras"] if c["stream_freshness"] == "fresh"]
    assert fresh and all(c["state"] == c["stored_state"] for c in fresh)
