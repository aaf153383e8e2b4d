"""`edgeagent bench pointmap` runs and writes its figures (no timing assertions: figures are printed)."""

from __future__ import annotations

import json

from edgeagent.cli import main


def test_bench_without_full_size_models_writes_json(tmp_path, capsys):
    out = tmp_path / "pointmap.json"
    assert main(["bench", "pointmap", "--archs", "", "--runs", "1", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["matching"]["size"] == "512x384" and report["matching"]["matches"] > 1000
    assert report["matching"]["s"] > 0 and report["preprocess"]["to"] == "512x384"
    assert report["full_size"] == []
    assert "mutual-NN matching" in capsys.readouterr().err


def test_unknown_architecture_is_bad_input(capsys):
    assert main(["bench", "pointmap", "--archs", "1024-vit", "--runs", "1"]) == 2
    assert "unknown architecture '1024-vit'" in capsys.readouterr().err
