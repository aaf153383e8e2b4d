"""`edgeagent model check`: the library report and the CLI's exit codes and messages."""

from __future__ import annotations

import json

import pytest

from edgeagent.cli import main
from edgeagent.errors import ModelError
from edgeagent.pointmap.check import check_model
from tests.fixtures.pointmap import TINY_H, TINY_W, save_pointmap_model

pytest.importorskip("onnx")


def test_report_of_a_conforming_model(tiny_pointmap_onnx):
    r = check_model(tiny_pointmap_onnx, providers=("CPUExecutionProvider",), runs=2)
    assert r["contract"] == "pointmap/1" and r["family"] == "dust3r"
    assert (r["height"], r["width"], r["patch_size"]) == (TINY_H, TINY_W, 16)
    assert r["providers"] == ["CPUExecutionProvider"]
    assert r["outputs"][:4] == ["pts3d_1", "pts3d_2", "conf_1", "conf_2"]
    assert r["optional_outputs"] == ["enc_feat_1", "enc_feat_2"]
    assert r["runs"] == 2 and r["time_per_pair_s"] > 0
    assert r["conf_range"][0] >= 1.0
    assert r["bytes"] == tiny_pointmap_onnx.stat().st_size


def test_cli_json(tiny_pointmap_onnx, capsys):
    assert (
        main(["model", "check", str(tiny_pointmap_onnx), "--json", "--providers", "CPUExecutionProvider"])
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["file"] == str(tiny_pointmap_onnx) and out["family"] == "dust3r"


def test_cli_human_text_goes_to_stderr(tiny_pointmap_onnx, capsys):
    assert main(["model", "check", str(tiny_pointmap_onnx)]) == 0
    cap = capsys.readouterr()
    assert cap.out == ""
    assert "pointmap/1 ok" in cap.err and "per pair" in cap.err


def test_nan_model_fails_the_check(tmp_path):
    path = save_pointmap_model(tmp_path / "nan.onnx", nan=True)
    with pytest.raises(ModelError, match="not finite"):
        check_model(path)


def _write(path, data: bytes):
    path.write_bytes(data)
    return path


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda d: d / "missing.onnx", "missing.onnx: model file not found"),
        (lambda d: _write(d / "junk.onnx", b"\x08\x01garbage"), "junk.onnx: cannot load"),
        (
            lambda d: save_pointmap_model(d / "noconf.onnx", drop_output="conf_1"),
            "noconf.onnx: output 'conf_1' is missing",
        ),
        (
            lambda d: save_pointmap_model(d / "nometa.onnx", metadata={"edgeagent.contract": None}),
            "nometa.onnx: metadata_props lacks 'edgeagent.contract'",
        ),
    ],
)
def test_cli_bad_models_exit_2_naming_file_and_mismatch(tmp_path, capsys, make, message):
    path = make(tmp_path)
    assert main(["model", "check", str(path), "--json"]) == 2
    cap = capsys.readouterr()
    assert message in cap.err
    assert cap.out == ""
