"""Export parity: tiny randomly initialised upstream DUSt3R models, exported by our script, run in ONNX
Runtime, agree with upstream's own torch forward to <= 1e-4.

Skipped, with the reason, where torch or the upstream classes (mini-dust3r) are not importable.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest

from edgeagent.errors import ModelError

pytestmark = pytest.mark.torch

torch = pytest.importorskip(
    "torch", reason="torch is not installed (scripts/setup.sh installs the CPU build)"
)
pytest.importorskip("onnx", reason="onnx is not installed")

from edgeagent.pointmap.export import export_checkpoint, import_upstream, parse_model_args  # noqa: E402
from edgeagent.pointmap.onnx_model import OnnxPointmap  # noqa: E402


@pytest.fixture(scope="module")
def upstream():
    try:
        return import_upstream()
    except ModelError as exc:
        pytest.skip(f"upstream DUSt3R classes not importable: {exc}")


def _kwargs(head: str) -> dict:
    # Checkpoints are saved with ManyAR_PatchEmbed and landscape_only=True: the reference runs exactly that.
    return dict(
        img_size=(64, 64),
        patch_embed_cls="ManyAR_PatchEmbed",
        pos_embed="RoPE100",
        head_type=head,
        output_mode="pts3d",
        depth_mode=("exp", -math.inf, math.inf),
        conf_mode=("exp", 1, math.inf),
        enc_embed_dim=32,
        enc_depth=2,
        enc_num_heads=2,
        dec_embed_dim=32,
        dec_depth=10 if head == "dpt" else 2,  # upstream's DPT head needs > 9 decoder blocks
        dec_num_heads=2,
    )


def _random_model(upstream, head: str):
    torch.manual_seed(0)
    net = upstream.AsymmetricCroCo3DStereo(**_kwargs(head)).eval()
    # A fresh model's two decoders are identical copies; perturb one so a swapped decoder would show.
    with torch.no_grad():
        for p in net.dec_blocks2.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return net


def _args_string(kwargs: dict) -> str:
    return "AsymmetricCroCo3DStereo(" + ", ".join(f"{k}={v!r}" for k, v in kwargs.items()) + ")"


def _save_pth(path, net, kwargs):
    torch.save({"args": argparse.Namespace(model=_args_string(kwargs)), "model": net.state_dict()}, str(path))
    return path


def _save_hf(folder, net, kwargs):
    from safetensors.torch import save_file

    folder.mkdir()
    (folder / "config.json").write_text(json.dumps(kwargs))
    save_file(
        {k: v.clone().contiguous() for k, v in net.state_dict().items()}, str(folder / "model.safetensors")
    )
    return folder


def _torch_reference(net, x1, x2):
    """Upstream's own forward on dict views, as its inference code calls it."""
    h, w = x1.shape[-2:]
    shape = torch.tensor([[h, w]])
    with torch.no_grad():
        r1, r2 = net(
            {"img": x1, "true_shape": shape, "instance": ["0"]},
            {"img": x2, "true_shape": shape, "instance": ["1"]},
        )
    return [r1["pts3d"], r2["pts3d_in_other_view"], r1["conf"], r2["conf"]]


def _assert_parity(onnx_path, net, h, w, seed=0):
    gen = torch.Generator().manual_seed(seed)
    x1 = torch.rand(1, 3, h, w, generator=gen) * 2 - 1
    x2 = torch.rand(1, 3, h, w, generator=gen) * 2 - 1
    model = OnnxPointmap(onnx_path, providers=("CPUExecutionProvider",))
    out = model.run_tensors(x1.numpy(), x2.numpy())
    ref = _torch_reference(net, x1, x2)
    for name, r in zip(("pts3d_1", "pts3d_2", "conf_1", "conf_2"), ref, strict=True):
        assert out[name].shape == tuple(r.shape), name
        np.testing.assert_allclose(out[name], r.numpy(), rtol=1e-4, atol=1e-4, err_msg=name)
    # The perturbed second decoder must give a different view-2 pointmap.
    assert np.abs(out["pts3d_1"] - out["pts3d_2"]).max() > 1e-2
    assert out["enc_feat_1"].shape == (1, (h // 16) * (w // 16), 32)
    return model


@pytest.mark.parametrize(("h", "w"), [(32, 48), (48, 64)])
def test_linear_head_parity_from_pth(upstream, tmp_path, h, w):
    net = _random_model(upstream, "linear")
    ckpt = _save_pth(tmp_path / "tiny.pth", net, _kwargs("linear"))
    report = export_checkpoint(ckpt, tmp_path / "tiny.onnx", height=h, width=w)
    assert report["metadata"]["edgeagent.contract"] == "pointmap/1" and report["opset"] >= 17
    assert report["metadata"]["checkpoint"] == "tiny.pth" and "CC BY-NC-SA" in report["metadata"]["license"]
    model = _assert_parity(tmp_path / "tiny.onnx", net, h, w)
    assert (model.info.height, model.info.width) == (h, w)


# One size only: the DPT head's 256-channel convolutions make this the slowest test (~30 s here).
@pytest.mark.parametrize(("h", "w"), [(32, 48)])
def test_dpt_head_parity_from_hf_folder(upstream, tmp_path, h, w):
    net = _random_model(upstream, "dpt")
    folder = _save_hf(tmp_path / "hf", net, _kwargs("dpt"))
    export_checkpoint(folder, tmp_path / "dpt.onnx", height=h, width=w, opset=18)
    _assert_parity(tmp_path / "dpt.onnx", net, h, w, seed=1)


def test_external_data_export(upstream, tmp_path):
    net = _random_model(upstream, "linear")
    ckpt = _save_pth(tmp_path / "tiny.pth", net, _kwargs("linear"))
    report = export_checkpoint(ckpt, tmp_path / "ext.onnx", height=32, width=48, external_data=True)
    assert report["external_data"] == str(tmp_path / "ext.onnx.data")
    assert (tmp_path / "ext.onnx.data").stat().st_size > 0.9 * report["weight_bytes"]
    _assert_parity(tmp_path / "ext.onnx", net, 32, 48)


def test_fp16_export_keeps_float32_interface_and_heads(upstream, tmp_path):
    import onnx

    net = _random_model(upstream, "linear")
    ckpt = _save_pth(tmp_path / "tiny.pth", net, _kwargs("linear"))
    report = export_checkpoint(ckpt, tmp_path / "fp16.onnx", height=32, width=48, fp16=True, verify=False)
    assert report["metadata"]["precision"] == "fp16 (heads fp32)"
    m = onnx.load(str(tmp_path / "fp16.onnx"))
    f32, f16 = onnx.TensorProto.FLOAT, onnx.TensorProto.FLOAT16
    assert all(v.type.tensor_type.elem_type == f32 for v in [*m.graph.input, *m.graph.output])
    init = {t.name: (t.data_type, tuple(t.dims)) for t in m.graph.initializer}
    # The linear heads project dec_embed_dim=32 to (3 + 1) * 16 * 16 = 1024 values per token.
    heads = [n for n, (_, dims) in init.items() if "downstream_head" in n or dims == (32, 1024)]
    body = [n for n in init if "enc_blocks" in n]
    assert len(heads) == 4 and all(init[n][0] == f32 for n in heads)
    assert body and all(init[n][0] == f16 for n in body)
    # ONNX Runtime runs it; fp16 body, so only a loose agreement with the fp32 reference.
    gen = torch.Generator().manual_seed(0)
    x1, x2 = (torch.rand(1, 3, 32, 48, generator=gen) * 2 - 1 for _ in range(2))
    out = OnnxPointmap(tmp_path / "fp16.onnx").run_tensors(x1.numpy(), x2.numpy())
    ref = _torch_reference(net, x1, x2)
    np.testing.assert_allclose(out["pts3d_1"], ref[0].numpy(), rtol=5e-2, atol=5e-2)


def test_args_model_is_parsed_without_eval(tmp_path):
    name, kw = parse_model_args("AsymmetricCroCo3DStereo(img_size=(512, 512), depth_mode=('exp', -inf, inf))")
    assert name == "AsymmetricCroCo3DStereo" and kw["depth_mode"] == ("exp", -math.inf, math.inf)
    with pytest.raises(ModelError, match="cannot parse args.model"):
        parse_model_args("AsymmetricCroCo3DStereo(img_size=__import__('os').getcwd())")


def test_bad_checkpoints_are_model_errors(upstream, tmp_path):
    with pytest.raises(ModelError, match="checkpoint not found"):
        export_checkpoint(tmp_path / "none.pth", tmp_path / "x.onnx")
    bad = tmp_path / "bad.pth"
    torch.save({"model": {}}, str(bad))
    with pytest.raises(ModelError, match="bad.pth: expected a DUSt3R checkpoint"):
        export_checkpoint(bad, tmp_path / "x.onnx")
    net = _random_model(upstream, "linear")
    state = {k: v for k, v in net.state_dict().items() if not k.startswith("downstream_head2")}
    partial = tmp_path / "partial.pth"
    torch.save(
        {"args": argparse.Namespace(model=_args_string(_kwargs("linear"))), "model": state}, str(partial)
    )
    with pytest.raises(ModelError, match="partial.pth: weights missing for downstream_head2"):
        export_checkpoint(partial, tmp_path / "x.onnx")
    (tmp_path / "hf").mkdir()
    with pytest.raises(ModelError, match="needs config.json"):
        export_checkpoint(tmp_path / "hf", tmp_path / "x.onnx")


def test_split_export_parity_and_survey_cache(upstream, tmp_path):
    from edgeagent.pointmap.check import check_model
    from edgeagent.pointmap.onnx_model import SplitOnnxPointmap, open_pointmap_model

    net = _random_model(upstream, "linear")
    ckpt = _save_pth(tmp_path / "tiny.pth", net, _kwargs("linear"))
    report = export_checkpoint(ckpt, tmp_path / "split", height=32, width=48, split=True)
    assert report["decoder"]["onnx"] == str(tmp_path / "split" / "decoder.onnx")
    model = open_pointmap_model(tmp_path / "split" / "decoder.onnx", providers=("CPUExecutionProvider",))
    assert isinstance(model, SplitOnnxPointmap)
    gen = torch.Generator().manual_seed(3)
    x1, x2 = (torch.rand(1, 3, 32, 48, generator=gen) * 2 - 1 for _ in range(2))
    out = model.run_tensors(x1.numpy(), x2.numpy())
    for name, r in zip(
        ("pts3d_1", "pts3d_2", "conf_1", "conf_2"), _torch_reference(net, x1, x2), strict=True
    ):
        np.testing.assert_allclose(out[name], r.numpy(), rtol=1e-4, atol=1e-4, err_msg=name)
    # Frames paired with the same survey image reuse its encoding: 2 encoder passes, then 1 per frame.
    rng = np.random.default_rng(0)
    frame, survey = (rng.integers(0, 256, (64, 96, 3), dtype=np.uint8) for _ in range(2))
    model.encoder_runs = 0
    a = model.infer(frame, survey, survey_name="s1.jpg")
    b = model.infer(frame, survey, survey_name="s1.jpg")
    assert model.encoder_runs == 3
    np.testing.assert_array_equal(a.pts_survey, b.pts_survey)
    assert a.enc_survey.shape == (6, 32)
    r = check_model(tmp_path / "split" / "decoder.onnx", providers=("CPUExecutionProvider",))
    assert r["split"] and r["time_per_pair_cached_survey_s"] > 0
    with pytest.raises(ModelError, match="encoder.onnx: this is a split model's encoder"):
        open_pointmap_model(tmp_path / "split" / "encoder.onnx")
    (tmp_path / "split" / "encoder.onnx").unlink()
    with pytest.raises(ModelError, match="encoder.onnx: model file not found"):
        open_pointmap_model(tmp_path / "split" / "decoder.onnx")
