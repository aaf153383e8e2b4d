"""ONNX descriptor models and the pointmap-encoder adapter, with tiny real graphs in ONNX Runtime."""

from __future__ import annotations

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from edgeagent.errors import ModelError, RetrievalError
from edgeagent.retrieval.methods import make_descriptor
from edgeagent.retrieval.pointmap_encoder import pool_tokens


def _save(graph, path, meta=None):
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    for k, v in (meta or {}).items():
        model.metadata_props.append(onnx.StringStringEntryProto(key=k, value=v))
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def _pool_model(path, hw=(64, 96), nan=False, meta=None):
    """image [1,3,H,W] -> 4x4 average-pooled pixels flattened to [1, 48] (a real, if crude, descriptor)."""
    h, w = hw
    nodes = [
        helper.make_node("AveragePool", ["image"], ["p"], kernel_shape=[h // 4, w // 4], strides=[h // 4, w // 4]),
        helper.make_node("Flatten", ["p"], ["f"], axis=1),
    ]
    if nan:
        nodes.append(helper.make_node("Div", ["f", "f"], ["r"]))
        nodes.append(helper.make_node("Sub", ["r", "r"], ["z"]))
        nodes.append(helper.make_node("Div", ["z", "z"], ["desc"]))
    else:
        nodes.append(helper.make_node("Identity", ["f"], ["desc"]))
    g = helper.make_graph(
        nodes,
        "pool",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, h, w])],
        [helper.make_tensor_value_info("desc", TensorProto.FLOAT, [1, 48])],
    )
    return _save(g, path, meta)


def test_onnx_descriptor_unit_vector_and_distinguishes_images(tmp_path, lund_images):
    d = make_descriptor(str(_pool_model(tmp_path / "pool.onnx", meta={"normalization": "pm1"})))
    assert d.normalization == "pm1" and d.hw == (64, 96)
    imgs = list(lund_images.values())
    v = np.stack([d.describe(i) for i in imgs])
    assert v.shape == (len(imgs), 48) and np.allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-5)
    assert np.argmax(v @ v[2]) == 2
    assert d.dim == 48 and d.method.endswith("pool.onnx")


def test_onnx_nan_output_rejected(tmp_path, lund_images):
    d = make_descriptor(str(_pool_model(tmp_path / "nan.onnx", nan=True)))
    with pytest.raises(RetrievalError, match="NaN"):
        d.describe(next(iter(lund_images.values())))


def test_onnx_contract_errors(tmp_path):
    with pytest.raises(ModelError, match="not found"):
        make_descriptor(str(tmp_path / "missing.onnx"))
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"garbage")
    with pytest.raises(ModelError, match="bad.onnx"):
        make_descriptor(str(bad))
    with pytest.raises(ModelError, match="normalization"):
        make_descriptor(str(_pool_model(tmp_path / "m.onnx", meta={"normalization": "zscore"})))


def _encoder_model(path, hw=(64, 96)):
    """pointmap/1-shaped inputs img1, img2 -> enc_feat_1 [1, N, 3]: per-16x16-patch mean colour tokens."""
    h, w = hw
    n = (h // 16) * (w // 16)
    shape = helper.make_tensor("shape", TensorProto.INT64, [3], [1, 3, n])
    nodes = [
        helper.make_node("AveragePool", ["img1"], ["p"], kernel_shape=[16, 16], strides=[16, 16]),
        helper.make_node("Constant", [], ["s"], value=shape),
        helper.make_node("Reshape", ["p", "s"], ["r"]),
        helper.make_node("Transpose", ["r"], ["enc_feat_1"], perm=[0, 2, 1]),
        helper.make_node("Add", ["img1", "img2"], ["pts"]),
    ]
    g = helper.make_graph(
        nodes,
        "enc",
        [
            helper.make_tensor_value_info("img1", TensorProto.FLOAT, [1, 3, h, w]),
            helper.make_tensor_value_info("img2", TensorProto.FLOAT, [1, 3, h, w]),
        ],
        [
            helper.make_tensor_value_info("enc_feat_1", TensorProto.FLOAT, [1, n, 3]),
            helper.make_tensor_value_info("pts", TensorProto.FLOAT, [1, 3, h, w]),
        ],
    )
    return _save(g, path)


def test_pool_tokens_mean_sqrt_l2():
    tok = np.array([[[4.0, 0.0], [0.0, 0.0]]], np.float32)  # mean (2, 0) -> sqrt -> unit
    assert np.allclose(pool_tokens(tok), [1.0, 0.0])
    with pytest.raises(RetrievalError, match="tokens"):
        pool_tokens(np.zeros((2, 3, 4, 5)))
    with pytest.raises(RetrievalError, match="NaN"):
        pool_tokens(np.full((1, 4, 3), np.nan))


def test_pointmap_encoder_descriptor(tmp_path, lund_images):
    d = make_descriptor(f"pointmap-encoder:{_encoder_model(tmp_path / 'enc.onnx')}")
    v = d.describe(next(iter(lund_images.values())))
    assert v.shape == (3,) and abs(float(np.linalg.norm(v)) - 1.0) < 1e-5
    no_enc = _pool_model(tmp_path / "noenc.onnx")
    with pytest.raises(ModelError, match="enc_feat_1"):
        make_descriptor(f"pointmap-encoder:{no_enc}")
