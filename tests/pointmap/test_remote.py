"""The pointmap network on a real Triton server (tests/fixtures/triton.py, 127.0.0.1 only): the same
outputs as the local ONNX Runtime session, the contract checked from the server's metadata at start-up,
the server away told apart from a model failure, credentials masked."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.config import PointmapConfig, parse_config, server_url_problem
from edgeagent.errors import ConfigError, ModelError, PointmapUnavailable
from edgeagent.pointmap.base import load_pointmap_source
from edgeagent.pointmap.onnx_model import OnnxPointmap
from edgeagent.pointmap.remote import RemotePointmap, classify, parse_server_url
from tests.fixtures.triton import free_port, start_triton


@pytest.mark.parametrize("protocol", ["grpc", "http"])
def test_outputs_equal_the_local_session(triton_server, triton_model, rgb_pair, protocol):
    remote = load_pointmap_source(PointmapConfig(model=triton_server.url(protocol), timeout_s=30))
    assert isinstance(remote, RemotePointmap)
    local = OnnxPointmap(triton_model, providers=("CPUExecutionProvider",))
    assert remote.info.outputs == local.info.outputs
    assert (remote.info.height, remote.info.width) == (local.info.height, local.info.width)
    frame, survey = rgb_pair
    a, b = remote.infer(frame, survey), local.infer(frame, survey)
    for name in ("pts_frame", "pts_survey", "conf_frame", "conf_survey", "enc_frame", "enc_survey"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-6, atol=1e-6, err_msg=name)
    assert a.frame_map == b.frame_map and a.survey_map == b.survey_map
    assert a.source == f"triton:{protocol}://127.0.0.1:{triton_server.grpc_port if protocol == 'grpc' else triton_server.http_port}/pointmap"
    h = remote.health()
    assert h["state"] == "up" and h["ok"] == 1 and h["errors"]["refused"] == 0 and h["latency_p50_ms"] > 0


@pytest.mark.parametrize(("option", "needle"), [
    ("--rename-output=conf_2=confidence_2", "output 'conf_2' is missing"),
    ("--output-shape=pts3d_1=32,40,3", "output 'pts3d_1' has dim 2 = 40"),
])
def test_contract_mismatch_refused_at_start_up(triton_model, tmp_path, option, needle):
    server = start_triton(triton_model, tmp_path, option)
    try:
        with pytest.raises(ModelError, match=needle) as info:
            load_pointmap_source(PointmapConfig(model=server.url("grpc"), timeout_s=30))
        assert server.url("grpc") in str(info.value)
        assert not isinstance(info.value, PointmapUnavailable)
    finally:
        server.stop()


def test_server_away_is_unavailable_not_a_model_error(rgb_pair):
    port = free_port()  # nothing listens there
    cfg = PointmapConfig(model=f"grpc://127.0.0.1:{port}/pointmap", timeout_s=2)
    with pytest.raises(PointmapUnavailable) as info:
        RemotePointmap(parse_server_url(cfg.model), timeout_s=2)
    assert info.value.kind == "refused"
    src = load_pointmap_source(cfg)  # the daemon starts; frames fall back until the server answers
    with pytest.raises(PointmapUnavailable):
        src.infer(*rgb_pair)
    h = src.health()
    assert h["state"] == "down" and h["down_since"] is not None and h["errors"]["refused"] >= 2


def test_unknown_model_counts_as_unloaded(triton_server):
    url = f"grpc://127.0.0.1:{triton_server.grpc_port}/no_such_model"
    with pytest.raises(PointmapUnavailable) as info:
        RemotePointmap(parse_server_url(url), timeout_s=10)
    assert info.value.kind == "unloaded"


def test_model_check_times_one_pair_on_the_server(triton_server):
    from edgeagent.pointmap.check import check_model

    report = check_model(triton_server.url("http"))
    assert report["server"] == triton_server.url("http")
    assert report["contract"] == "pointmap/1" and report["height"] == 32 and report["width"] == 48
    assert report["time_per_pair_s"] > 0 and report["conf_range"][0] >= 1.0


def test_urls_parse_and_bad_ones_are_named():
    s = parse_server_url("grpcs://user:s3cret@gpu.example:9001/dust3r/versions/2")
    assert (s.protocol, s.host, s.port, s.model, s.version, s.tls) == ("grpc", "gpu.example", 9001, "dust3r", "2", True)
    assert "s3cret" not in s.label and "s3cret" not in repr(s)
    assert parse_server_url("http://h/m").port == 8000 and parse_server_url("grpc://h/m").port == 8001
    assert "no model name" in server_url_problem("grpc://h:8001/")
    assert "versions/N" in server_url_problem("grpc://h:8001/m/v/2")
    assert "unsupported scheme" in server_url_problem("ftp://h/m")
    with pytest.raises(ConfigError) as info:
        parse_config('[pointmap]\nmodel = "http://u:hunter2@h:8000/"\n')
    assert "pointmap.model: no model name" in str(info.value) and "hunter2" not in str(info.value)


def test_token_and_password_never_shown():
    cfg = parse_config('[pointmap]\nmodel = "https://u:hunter2@127.0.0.1:8000/m"\ntoken = "tok-abcdef"\n')
    assert "hunter2" not in repr(cfg.pointmap) and "tok-abcdef" not in repr(cfg.pointmap)
    assert "hunter2" not in cfg.pointmap.masked_model
    port = free_port()
    src = RemotePointmap(parse_server_url(f"http://u:hunter2@127.0.0.1:{port}/m"), token="tok-abcdef", require=False)
    assert "hunter2" not in src.name and "hunter2" not in str(src.health())
    assert src._headers["authorization"].startswith("Basic ")


def test_classify():
    assert classify(TimeoutError()) == "timeout"
    assert classify(ConnectionRefusedError()) == "refused"
    assert classify(RuntimeError("Request for unknown model: 'x' is not found")) == "unloaded"
    assert classify(RuntimeError("[500] internal")) == "server_error"


def test_bench_server_reports_pairs_latency_and_the_servers_batches(triton_server):
    from edgeagent.bench.pointmap_server import bench_server

    r = bench_server(triton_server.url("grpc"), 3, 1.0)
    assert r["pairs"] > 0 and all(n > 0 for n in r["per_camera_pairs"]) and not r["errors"]
    assert r["latency_p50_ms"] <= r["latency_p95_ms"]
    # The server's own statistics: every execution it ran in that second, by batch size.
    assert r["server_batch_sizes"] and sum(int(b) * n for b, n in r["server_batch_sizes"].items()) >= r["pairs"]


def test_doctor_checks_the_server_model(triton_server, tmp_path):
    from edgeagent.doctor import _config_checks

    good = parse_config(f'[pointmap]\nmodel = "{triton_server.url("grpc")}"\n')
    check = next(c for c in _config_checks(good) if c.what == "pointmap server")
    assert check.ok and "answers" in check.detail
    away = parse_config(f'[pointmap]\nmodel = "grpc://127.0.0.1:{free_port()}/pointmap"\ntimeout_s = 2\n')
    check = next(c for c in _config_checks(away) if c.what == "pointmap server")
    assert not check.ok and "does not answer" in check.detail
