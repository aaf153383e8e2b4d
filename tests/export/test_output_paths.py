"""Every output path of `edgeagent export` is checked before anything is written: a bad --preview used to
fail after the cloud file was already written. Real exports from a real sample database."""

from __future__ import annotations

import pytest

from edgeagent.cli import main
from edgeagent.config import load_config
from tests.tui.sample_db import make_sample_db, write_config


@pytest.fixture
def cfg(tmp_path):
    sample = make_sample_db(tmp_path / "edgeagent.db")
    return load_config(write_config(tmp_path, sample.path))


def _written(tmp_path) -> list[str]:
    return sorted(p.name for p in tmp_path.rglob("*") if p.is_file() and not p.name.startswith("edgeagent.db")
                  and p.suffix != ".toml")


@pytest.mark.parametrize(("preview", "rc", "named"), [
    ("/proc/edgeagent-preview.png", 1, "cannot write here"),  # a folder nothing can be written in (as root too)
    ("{tmp}/missing/site.png", 2, "folder does not exist"),
    ("{tmp}/site.ply", 2, "is the --out file itself"),
    ("{tmp}/preview.jpg", 2, "ending in .png"),
    ("{tmp}/folder.png", 2, "is a folder"),
    ("{tmp}/old.png", 2, "file exists; use --force"),
])
def test_a_bad_preview_path_is_refused_before_the_cloud_is_written(cfg, tmp_path, capsys, preview, rc, named):
    (tmp_path / "folder.png").mkdir()
    (tmp_path / "old.png").write_bytes(b"an earlier preview")
    before = _written(tmp_path)
    preview = preview.format(tmp=tmp_path)
    assert main(["export", "--config", cfg.source, "--out", str(tmp_path / "site.ply"), "--preview", preview]) == rc
    err = capsys.readouterr().err
    assert named in err and preview in err, err
    assert _written(tmp_path) == before  # no cloud, no temp file
    assert (tmp_path / "old.png").read_bytes() == b"an earlier preview"


def test_a_folder_out_cannot_write_in_is_refused_up_front(cfg, capsys):
    assert main(["export", "--config", cfg.source, "--out", "/proc/edgeagent-site.ply"]) == 1
    assert "/proc: cannot write here (--out /proc/edgeagent-site.ply)" in capsys.readouterr().err


def test_good_paths_still_export_with_parents_and_force(cfg, tmp_path, capsys):
    out, png = tmp_path / "a" / "site.ply", tmp_path / "b" / "site.png"
    assert main(["export", "--config", cfg.source, "--out", str(out), "--preview", str(png), "--parents"]) == 0, \
        capsys.readouterr().err
    assert out.stat().st_size > 0 and png.stat().st_size > 0
    assert main(["export", "--config", cfg.source, "--out", str(out), "--preview", str(png)]) == 2
    assert main(["export", "--config", cfg.source, "--out", str(out), "--preview", str(png), "--force"]) == 0
