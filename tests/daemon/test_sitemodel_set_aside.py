"""A stored site model that cannot be read never stops the daemon: its start sets the row aside, starts a
fresh model and raises the agent-wide ``sitemodel_set_aside`` warning (naming database and row), which
``edgeagent changes --reset`` clears. A real daemon init on a real SQLite file."""

from __future__ import annotations

from edgeagent.cli import main
from edgeagent.config import load_config
from edgeagent.daemon import Agent
from edgeagent.store.db import Store
from edgeagent.store.sitemodel import SITEMODEL_SET_ASIDE, load_site_model, save_site_model


def _config(tmp_path, reference) -> object:
    state = tmp_path / "state"
    state.mkdir()
    path = tmp_path / "site.toml"
    path.write_text(f'[site]\nstate_dir = "{state}"\nreference = "{reference}"\naoi = [-10.0, -10.0, 10.0, 10.0]\n'
                    "[sitemodel]\nenabled = true\nz_max = 6.0\n")
    return path


def test_an_unreadable_model_row_is_set_aside_alarmed_and_reset(tmp_path, fabricated_reference, capsys):
    path = _config(tmp_path, fabricated_reference)
    cfg = load_config(path)
    with Store.open(cfg.database_path) as s:  # a row truncated by a crash or a bad disk
        save_site_model(s, '{"format": "sitemodel/1"}', b"PK\x03\x04 cut short", n_clouds=3, updated=1.0)
    agent = Agent(cfg)
    try:
        agent.init_config()
        agent.init_database()  # raised SiteModelError (BadZipFile before that) and the daemon exited 1
        agent.init_notify()
        agent.init_alarms()
        assert agent.sitemodel is not None and len(agent.sitemodel.model) == 0
        with Store.open(cfg.database_path, readonly=True) as s:
            (alarm,) = [a for a in s.active_alarms() if a.kind == SITEMODEL_SET_ASIDE]
            aside = s.query("SELECT id, n_clouds, data FROM sitemodel_set_aside")
        assert alarm.camera is None and alarm.severity == "warning"
        assert str(cfg.database_path) in alarm.message and "row id 1" in alarm.message and "--reset" in alarm.message
        assert [(r["id"], r["n_clouds"], bytes(r["data"])) for r in aside] == [(1, 3, b"PK\x03\x04 cut short")]
    finally:
        agent.stop()
    assert main(["changes", "--config", str(path), "--reset"]) == 0
    with Store.open(cfg.database_path, readonly=True) as s:
        assert not [a for a in s.active_alarms() if a.kind == SITEMODEL_SET_ASIDE]
        assert load_site_model(s) is None
        assert s.query("SELECT count(*) AS n FROM sitemodel_set_aside")[0]["n"] == 1  # kept for a look
