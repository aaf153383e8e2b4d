"""The ONNX Runtime pointmap source on the tiny onnx.helper graph: contract checks, plumbing, factory."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest

from edgeagent.config import PointmapConfig
from edgeagent.errors import ModelError
from edgeagent.pointmap.base import PointmapSource, load_pointmap_source
from edgeagent.pointmap.matching import mutual_nn_matches
from edgeagent.pointmap.onnx_model import OnnxPointmap, _keep_more_confident
from edgeagent.pointmap.preprocess import preprocess_image
from tests.fixtures.pointmap import TINY_H, TINY_W, save_pointmap_model

pytest.importorskip("onnx")


def test_loads_validates_and_logs_the_provider(tiny_pointmap_onnx, caplog):
    with caplog.at_level(logging.INFO, logger="edgeagent.pointmap"):
        caplog.handler.setLevel(logging.INFO)
        logging.getLogger("edgeagent").propagate = True
        try:
            m = OnnxPointmap(
                tiny_pointmap_onnx, providers=("NoSuchExecutionProvider", "CPUExecutionProvider")
            )
        finally:
            logging.getLogger("edgeagent").propagate = False
    assert isinstance(m, PointmapSource)
    assert m.providers[0] == "CPUExecutionProvider"
    assert (m.info.family, m.info.height, m.info.width, m.info.patch_size) == ("dust3r", TINY_H, TINY_W, 16)
    assert m.info.outputs == ("pts3d_1", "pts3d_2", "conf_1", "conf_2", "enc_feat_1", "enc_feat_2")
    assert m.name == "onnx:tiny_pointmap.onnx"
    assert "CPUExecutionProvider" in caplog.text


def test_infer_outputs_follow_the_preprocessed_pixels(tiny_pointmap_onnx, rgb_pair):
    frame, survey = rgb_pair
    m = OnnxPointmap(tiny_pointmap_onnx, intra_op_threads=1)
    pm = m.infer(frame, survey)
    assert pm.pts_frame.shape == pm.pts_survey.shape == (TINY_H, TINY_W, 3)
    assert pm.conf_frame.shape == (TINY_H, TINY_W) and pm.conf_frame.dtype == np.float32
    assert pm.enc_frame.shape == ((TINY_H // 16) * (TINY_W // 16), 3)
    assert pm.finite() and not pm.simulated and pm.source == "onnx:tiny_pointmap.onnx"
    # The graph's pts3d is the normalised input pixel + (0, 0, 2): the runtime fed exactly the
    # upstream-preprocessed survey image as img2.
    x2, m2 = preprocess_image(survey, 48, (TINY_H, TINY_W))
    np.testing.assert_allclose(pm.pts_survey, x2[0].transpose(1, 2, 0) + [0, 0, 2], atol=1e-6)
    assert pm.survey_map == m2
    assert (pm.conf_frame >= 1).all()
    # The frame's network image is kept (the cloud's colours): the pixels img1 was made of.
    x1, m1 = preprocess_image(frame, 48, (TINY_H, TINY_W))
    np.testing.assert_allclose(pm.frame_net_rgb / 127.5 - 1.0, x1[0].transpose(1, 2, 0), atol=1e-6)
    assert pm.frame_net_rgb.dtype == np.uint8 and pm.frame_map == m1


def test_identical_images_match_pixel_for_pixel(tmp_path):
    # A smooth ramp, so every pixel's normalised RGB (its 3D point) is unique.
    path = save_pointmap_model(tmp_path / "m.onnx")
    v, u = np.mgrid[0:64, 0:96]
    img = np.stack([u * 2, v * 3, (u + v) % 256], axis=-1).astype(np.uint8)
    pm = OnnxPointmap(path).infer(img, img.copy())
    uv1, uv2 = mutual_nn_matches(pm, conf_threshold=1.0, max_points=None)
    assert len(uv1) > 0.5 * TINY_H * TINY_W
    np.testing.assert_array_equal(uv1, uv2)
    np.testing.assert_allclose(pm.frame_map.to_original(uv1), pm.survey_map.to_original(uv2))


def test_nan_output_is_detectable(tmp_path, rgb_pair):
    pm = OnnxPointmap(save_pointmap_model(tmp_path / "nan.onnx", nan=True)).infer(*rgb_pair)
    assert not pm.finite()


def test_external_data_model_loads(tmp_path, rgb_pair):
    path = save_pointmap_model(tmp_path / "ext.onnx", external_data=True)
    assert (tmp_path / "ext.onnx.data").is_file()
    assert OnnxPointmap(path).infer(*rgb_pair).finite()


def test_missing_external_data_is_a_model_error(tmp_path):
    path = save_pointmap_model(tmp_path / "ext.onnx", external_data=True)
    (tmp_path / "ext.onnx.data").unlink()
    with pytest.raises(ModelError, match="ext.onnx"):
        OnnxPointmap(path)


def test_mast3r_descriptors_are_returned(tmp_path, rgb_pair):
    pm = OnnxPointmap(save_pointmap_model(tmp_path / "mast3r.onnx", with_desc=True)).infer(*rgb_pair)
    assert pm.desc_frame.shape == (TINY_H, TINY_W, 3)
    np.testing.assert_allclose(np.linalg.norm(pm.desc_frame, axis=-1), 1.0, atol=1e-5)


def test_symmetric_run_on_identical_images_keeps_the_forward_geometry(tiny_pointmap_onnx):
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (64, 96, 3), dtype=np.uint8)
    a = OnnxPointmap(tiny_pointmap_onnx).infer(img, img)
    b = OnnxPointmap(tiny_pointmap_onnx, symmetric=True).infer(img, img)
    np.testing.assert_allclose(a.pts_frame, b.pts_frame, atol=1e-6)


def test_symmetric_merge_brings_the_reverse_run_into_the_frame_camera():
    # The reverse run is the forward geometry seen from a camera rotated 90 deg about z, scaled by 2,
    # with higher confidence: the merge must keep it, expressed in the frame camera's coordinates.
    rng = np.random.default_rng(2)
    p1 = rng.normal(size=(1, 4, 5, 3)).astype(np.float32) + [0, 0, 5]
    p2 = rng.normal(size=(1, 4, 5, 3)).astype(np.float32) + [0, 0, 5]
    r = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], np.float32)
    c = np.ones((1, 4, 5), np.float32)
    fwd = {"pts3d_1": p1, "pts3d_2": p2, "conf_1": c * 2, "conf_2": c * 2}
    bwd = {"pts3d_1": 2 * p2 @ r.T, "pts3d_2": 2 * p1 @ r.T, "conf_1": c * 3, "conf_2": c * 3}
    out = _keep_more_confident(fwd, bwd)
    np.testing.assert_allclose(out["pts3d_1"], p1, atol=1e-4)
    np.testing.assert_allclose(out["pts3d_2"], p2, atol=1e-4)
    assert float(out["conf_1"].mean()) == 3.0
    assert _keep_more_confident(bwd, fwd) is bwd


def test_factory_none_onnx_and_bad_path(tiny_pointmap_onnx, tmp_path):
    assert load_pointmap_source(PointmapConfig(model="none")) is None
    src = load_pointmap_source(
        PointmapConfig(model=str(tiny_pointmap_onnx), providers=("CPUExecutionProvider",), symmetric=True)
    )
    assert isinstance(src, OnnxPointmap) and src.symmetric
    with pytest.raises(ModelError, match="missing.onnx"):
        load_pointmap_source(dataclasses.replace(PointmapConfig(), model=str(tmp_path / "missing.onnx")))


def test_no_available_provider_is_a_model_error(tiny_pointmap_onnx):
    with pytest.raises(ModelError, match="providers"):
        OnnxPointmap(tiny_pointmap_onnx, providers=("NoSuchExecutionProvider",))


def test_224_model_takes_the_centre_square_of_the_short_side(tmp_path):
    path = save_pointmap_model(tmp_path / "m224.onnx", h=224, w=224)
    m = OnnxPointmap(path)
    assert m.resize_size == 224
    pm = m.infer(np.zeros((1080, 1920, 3), np.uint8), np.zeros((480, 640, 3), np.uint8))
    fm = pm.frame_map
    assert (fm.net_w, fm.net_h) == (224, 224)
    assert round(1080 * fm.scale) == 224 and fm.crop_y == 0 and fm.crop_x == round(1920 * fm.scale) // 2 - 112
    # The frame's centre pixel maps to the network image's centre.
    np.testing.assert_allclose(fm.to_network(np.array([[959.5, 539.5]])), [[111.5, 111.5]], atol=0.6)


def test_factory_simulated_goes_to_the_simulator(tmp_path):
    # The simulated model itself is tested by the sim area; here only the dispatch and its error.
    from edgeagent.errors import SimError

    with pytest.raises(SimError, match="sim.json"):
        load_pointmap_source(PointmapConfig(model="simulated", sim_dir=str(tmp_path / "nosite")))
