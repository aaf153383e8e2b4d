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
                             "886", "0.137", "3.200", "0.29", "1.4°", "0", "ok"]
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
