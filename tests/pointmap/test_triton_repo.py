"""``model triton-repo``: the written config.pbtxt parses as Triton's ModelConfig and names the contract's
tensors; the batched copy really batches (or the export is refused by name). The pytriton server cannot
load an onnxruntime-backend repository, so the repository is checked as text and through ONNX Runtime."""

from __future__ import annotations

import numpy as np
import pytest
from google.protobuf import text_format
from tritonclient.grpc import model_config_pb2

from edgeagent.errors import ModelError
from edgeagent.pointmap.onnx_model import open_session
from edgeagent.pointmap.triton_repo import write_triton_repo
from tests.fixtures.pointmap import save_pointmap_model


def _parse(path) -> model_config_pb2.ModelConfig:
    return text_format.Parse(path.read_text(), model_config_pb2.ModelConfig())


def test_batched_repo_config_names_the_contract_tensors(tmp_path):
    model = save_pointmap_model(tmp_path / "m.onnx", with_enc=False)  # a graph without batch-1 reshapes
    report = write_triton_repo(model, tmp_path / "repo", name="dust3r", max_batch=4, fp16=True, instances=2)
    cfg = _parse(tmp_path / "repo" / "dust3r" / "config.pbtxt")
    assert cfg.name == "dust3r" and cfg.backend == "onnxruntime" and cfg.max_batch_size == 4
    assert [(t.name, list(t.dims)) for t in cfg.input] == [("img1", [3, 32, 48]), ("img2", [3, 32, 48])]
    assert {t.name: list(t.dims) for t in cfg.output} == {"pts3d_1": [32, 48, 3], "pts3d_2": [32, 48, 3],
                                                         "conf_1": [32, 48], "conf_2": [32, 48]}
    assert all(t.data_type == model_config_pb2.TYPE_FP32 for t in [*cfg.input, *cfg.output])
    assert cfg.dynamic_batching.max_queue_delay_microseconds > 0
    assert cfg.instance_group[0].count == 2
    assert cfg.parameters["edgeagent.contract"].string_value == "pointmap/1"
    assert cfg.parameters["height"].string_value == "32" and cfg.parameters["width"].string_value == "48"
    trt = cfg.optimization.execution_accelerators.gpu_execution_accelerator[0]
    assert trt.name == "tensorrt" and trt.parameters["precision_mode"] == "FP16"
    # The copy takes a batch: row 0 of a batch of two equals that pair alone.
    s = open_session(report["onnx"], ("CPUExecutionProvider",))
    assert s.get_inputs()[0].shape[0] == "batch"
    x = np.random.default_rng(1).uniform(-1, 1, (2, 3, 32, 48)).astype(np.float32)
    both = s.run(["pts3d_1"], {"img1": x, "img2": x})[0]
    one = s.run(["pts3d_1"], {"img1": x[1:], "img2": x[1:]})[0]
    np.testing.assert_allclose(both[1:], one, rtol=1e-6)


def test_unbatched_repo_keeps_the_file_and_its_batch_dim(tmp_path):
    model = save_pointmap_model(tmp_path / "m.onnx")
    write_triton_repo(model, tmp_path / "repo", max_batch=0)
    cfg = _parse(tmp_path / "repo" / "pointmap" / "config.pbtxt")
    assert cfg.max_batch_size == 0 and not cfg.HasField("dynamic_batching")
    assert list(cfg.input[0].dims) == [1, 3, 32, 48]
    assert {t.name for t in cfg.output} >= {"enc_feat_1", "enc_feat_2"}
    assert not cfg.optimization.execution_accelerators.gpu_execution_accelerator
    assert (tmp_path / "repo" / "pointmap" / "1" / "model.onnx").read_bytes() == model.read_bytes()


def test_export_with_batch_one_baked_in_is_refused_by_name(tmp_path):
    model = save_pointmap_model(tmp_path / "m.onnx")  # its enc_feat reshape is [1, 3, N]
    with pytest.raises(ModelError, match="does not run a batch of 2") as info:
        write_triton_repo(model, tmp_path / "repo", max_batch=8)
    assert "--max-batch 0" in str(info.value)


def test_off_contract_file_refused(tmp_path):
    model = save_pointmap_model(tmp_path / "m.onnx", drop_output="conf_2")
    with pytest.raises(ModelError, match="output 'conf_2' is missing"):
        write_triton_repo(model, tmp_path / "repo")
