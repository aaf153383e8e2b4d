"""The optional site model never stops the daemon: an unreadable stored row is set aside and a fresh model
starts, `edgeagent changes --reset` resets it, a grid too big for memory is refused at validation with the
figure, and `changes` never holds two models' index at once. Real SQLite files throughout."""

from __future__ import annotations

import contextlib
import json
import logging

import pytest

from edgeagent.cli import main
from edgeagent.config import MAX_SITEMODEL_INDEX_BYTES, CameraConfig, parse_config, sitemodel_index_bytes
from edgeagent.errors import ConfigError, SiteModelError
from edgeagent.sitemodel.grid import Grid
from edgeagent.sitemodel.live import LiveSiteModel, params_from_config
from edgeagent.sitemodel.model import SiteModel
from edgeagent.sitemodel.persist import load_model
from edgeagent.store import Store
from edgeagent.store.lock import InstanceLock
from edgeagent.store.sitemodel import load_site_model
from tests.sitemodel.scene import AOI, BOX, CAM_A, see
from tests.sitemodel.test_persist import _filled_store, _result

CFG = parse_config("[site]\naoi = [-10.0, -10.0, 10.0, 10.0]\n[sitemodel]\nenabled = true\nz_max = 6.0\n")
PARAMS = params_from_config(CFG.sitemodel)


@contextlib.contextmanager
def _logged(caplog, level=logging.WARNING):
    """caplog on ``edgeagent.sitemodel`` itself: the CLI's setup_logging stops ``edgeagent`` propagating to root."""
    logger = logging.getLogger("edgeagent.sitemodel")
    logger.addHandler(caplog.handler)
    try:
        with caplog.at_level(level, logger="edgeagent.sitemodel"):
            yield
    finally:
        logger.removeHandler(caplog.handler)


def _saved_model(path) -> int:
    with Store.open(path) as s:
        s.upsert_camera(CameraConfig(name="a", url="rtsp://127.0.0.1/x"))
        live = LiveSiteModel.open(s, AOI, PARAMS, 3600)
        live.observe("a", _result(CAM_A, see(CAM_A, [BOX])), 1.0)
        live.close()
        return len(live.model)


def _truncate_row(path) -> bytes:
    with Store.open(path) as s:
        meta, data, _ = load_site_model(s)
        with s._write("truncating the model for the test") as c:
            c.execute("UPDATE sitemodel SET data = ? WHERE id = 1", (data[: len(data) // 3],))
    return data[: len(data) // 3]


def test_a_truncated_row_is_set_aside_and_a_fresh_model_starts(tmp_path, caplog):
    path = tmp_path / "site.db"
    assert _saved_model(path) > 0
    cut = _truncate_row(path)
    with Store.open(path) as s, _logged(caplog, logging.ERROR):
        live = LiveSiteModel.open(s, AOI, PARAMS, 3600)  # raised BadZipFile before
        assert len(live.model) == 0 and live.model.n_clouds == 0
        aside = live.set_aside
        assert aside is not None and aside.database == str(path) and aside.row == 1
        assert "BadZipFile" in aside.reason or "zip" in aside.reason.lower()
        rows = s.query("SELECT id, reason, data FROM sitemodel_set_aside")
        assert [(r["id"], bytes(r["data"])) for r in rows] == [(1, cut)]  # kept whole
        assert load_site_model(s) is None
        # the fresh model works and saves
        live.observe("a", _result(CAM_A, see(CAM_A, [BOX])), 2.0)
        live.close()
        assert load_model(s).n_clouds == 1
    msg = caplog.text
    assert str(path) in msg and "sitemodel_set_aside" in msg and "row id 1" in msg
    with Store.open(path) as s:
        assert LiveSiteModel.open(s, AOI, PARAMS, 3600).set_aside is None  # nothing more to set aside


@pytest.mark.parametrize("meta", ["{not json", '{"format": "sitemodel/1"}',
                                  '{"format": "sitemodel/1", "grid": {"origin": [0, 0, 0], "voxel_m": 0.001, '
                                  '"shape": [100000, 100000, 1000]}, "params": {}}'])
def test_any_unreadable_meta_is_a_site_model_error_not_a_crash(meta):
    with pytest.raises(SiteModelError) as info:
        SiteModel.from_bytes(meta, b"PK\x03\x04 truncated", where="x.db: sitemodel")
    assert "x.db: sitemodel" in str(info.value)


def test_changes_reset_deletes_the_model_and_refuses_while_a_daemon_runs(tmp_path, capsys):
    db = tmp_path / "site.db"
    _filled_store(db)
    _saved_model(db)
    cfg = tmp_path / "site.toml"
    cfg.write_text(f"[site]\nstate_dir = '{tmp_path}'\naoi = [-10.0, -10.0, 10.0, 10.0]\n[storage]\ndatabase = '{db}'\n")
    with InstanceLock(db):  # a daemon on this database
        assert main(["changes", "--config", str(cfg), "--reset"]) == 1
        assert "another edgeagent daemon" in capsys.readouterr().err
    with Store.open(db) as s:
        assert load_site_model(s) is not None
    assert main(["changes", "--config", str(cfg), "--reset", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == {"database": str(db), "removed": True}
    with Store.open(db) as s:
        assert load_site_model(s) is None
        assert s.query("SELECT count(*) AS n FROM clouds")[0]["n"] == 12  # the clouds stay
    assert main(["changes", "--config", str(cfg), "--reset"]) == 0
    assert "no stored site model" in capsys.readouterr().err  # say(): messages on stderr


def test_changes_rebuilds_past_an_unreadable_row(tmp_path, capsys, caplog):
    db = tmp_path / "site.db"
    _filled_store(db)
    _saved_model(db)
    _truncate_row(db)
    cfg = tmp_path / "site.toml"
    cfg.write_text(f"[site]\nstate_dir = '{tmp_path}'\naoi = [-10.0, -10.0, 10.0, 10.0]\n[storage]\ndatabase = '{db}'\n"
                   "[sitemodel]\nz_max = 6.0\n")
    with _logged(caplog):
        assert main(["changes", "--config", str(cfg), "--since", "1970-01-01T00:00:00Z", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["model"]["source"] == "rebuilt"
    assert str(db) in caplog.text and "--reset" in caplog.text


def test_a_grid_too_big_is_refused_at_validation_with_its_memory():
    text = "[site]\naoi = [-50.0, -40.0, 60.0, 45.0]\n[sitemodel]\nvoxel_m = 0.01\n"
    with pytest.raises(ConfigError) as info:
        parse_config(text)
    (p,) = [p for p in info.value.problems if p.startswith("sitemodel.voxel_m:")]
    need = sitemodel_index_bytes((-50.0, -40.0, 60.0, 45.0), -1.0, 20.0, 0.01)
    assert need > 600 * 2**30  # the index (int32) and first-crossed times (uint32) of 196 G voxels
    assert f"{need / 2**20:,.0f} MiB" in p and "limit 1024 MiB" in p and "dense arrays" in p
    # 400 x 400 m at the default voxel is refused too, 200 x 200 m is fine
    with pytest.raises(ConfigError):
        parse_config("[site]\naoi = [0.0, 0.0, 400.0, 400.0]\n")
    assert parse_config("[site]\naoi = [0.0, 0.0, 200.0, 200.0]\n").site.aoi == (0.0, 0.0, 200.0, 200.0)


def test_the_config_figure_is_the_grid_the_model_allocates():
    for aoi, voxel in (((-10.0, -10.0, 10.0, 10.0), 0.25), ((0.0, 0.0, 123.4, 56.7), 0.3), ((-5.0, 0.0, 5.0, 1.0), 0.05)):
        grid = Grid.from_aoi(aoi, -1.0, 20.0, voxel)
        assert sitemodel_index_bytes(aoi, -1.0, 20.0, voxel) == grid.n_voxels * 8
        assert SiteModel.create(aoi, params_from_config(parse_config("").sitemodel).__class__(voxel_m=voxel)).nbytes >= grid.n_voxels * 8
    with pytest.raises(SiteModelError) as info:
        Grid.from_aoi((0.0, 0.0, 1000.0, 1000.0), -1.0, 20.0, 0.1)  # a config that skipped validation
    assert "limit" in str(info.value) and MAX_SITEMODEL_INDEX_BYTES == 1024 * 2**20


def test_load_model_with_another_grid_builds_no_index(tmp_path):
    path = tmp_path / "site.db"
    _saved_model(path)
    other = Grid.from_aoi((-20.0, -20.0, 20.0, 20.0), PARAMS.z_min, PARAMS.z_max, PARAMS.voxel_m)
    with Store.open(path) as s:
        assert load_model(s, expect=other) is None
        mine = Grid.from_aoi(AOI, PARAMS.z_min, PARAMS.z_max, PARAMS.voxel_m)
        assert load_model(s, expect=mine) is not None
