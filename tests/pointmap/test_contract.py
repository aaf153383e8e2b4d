"""Every way a file can miss pointmap/1 is reported as a ModelError naming the file and the mismatch."""

from __future__ import annotations

import pytest

from edgeagent.errors import ModelError
from edgeagent.pointmap.onnx_model import OnnxPointmap
from tests.fixtures.pointmap import save_pointmap_model

pytest.importorskip("onnx")


@pytest.mark.parametrize(
    ("opts", "message"),
    [
        ({"metadata": {"edgeagent.contract": None}}, "lacks 'edgeagent.contract'"),
        ({"metadata": {"license": None}}, "lacks 'license'"),
        ({"metadata": {"edgeagent.contract": "pointmap/0"}}, "edgeagent.contract='pointmap/0'"),
        ({"metadata": {"family": "croco"}}, "family='croco'"),
        ({"metadata": {"normalization": "imagenet"}}, "normalization='imagenet'"),
        ({"metadata": {"height": "big"}}, "height='big' is not an integer"),
        ({"metadata": {"height": "40"}}, "not multiples of patch_size"),
        ({"metadata": {"width": "64"}}, "input 'img1' has dim 3 = 48"),
        ({"drop_output": "conf_2"}, "output 'conf_2' is missing"),
        ({"drop_output": "pts3d_1"}, "output 'pts3d_1' is missing"),
        ({"drop_output": "enc_feat_2"}, "output 'enc_feat_2' is missing while 'enc_feat_1' is present"),
        ({"double_output": "pts3d_2"}, "output 'pts3d_2' has element type tensor\\(double\\)"),
        ({"conf_rank4": True}, "output 'conf_1' has rank 4"),
        ({"pts_channels": 4}, "output 'pts3d_1' has dim 3 = 4"),
        ({"extra_input": True}, "unexpected input 'focal'"),
    ],
)
def test_off_contract_variants(tmp_path, opts, message):
    path = save_pointmap_model(tmp_path / "bad.onnx", **opts)
    with pytest.raises(ModelError, match=message) as err:
        OnnxPointmap(path)
    assert str(path) in str(err.value)


def test_missing_file(tmp_path):
    with pytest.raises(ModelError, match="not found") as err:
        OnnxPointmap(tmp_path / "nope.onnx")
    assert "nope.onnx" in str(err.value)


def test_empty_truncated_and_not_onnx_files(tmp_path, tiny_pointmap_onnx):
    empty = tmp_path / "empty.onnx"
    empty.write_bytes(b"")
    truncated = tmp_path / "truncated.onnx"
    truncated.write_bytes(tiny_pointmap_onnx.read_bytes()[:200])
    text = tmp_path / "text.onnx"
    text.write_text("this is not a model\n")
    for path, message in ((empty, "empty"), (truncated, "cannot load"), (text, "cannot load")):
        with pytest.raises(ModelError, match=message) as err:
            OnnxPointmap(path)
        assert str(path) in str(err.value)
        assert err.value.exit_code == 2
