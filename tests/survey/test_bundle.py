"""ReferenceBundle reader and the atomic writer, on fabricated bundles (no SfM)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from edgeagent.errors import BundleError, SurveyError
from edgeagent.survey.bundle import ReferenceBundle, network_mapping_for, write_bundle
from edgeagent.survey.fabricate import fabricate_bundle


def _project(cam, xyz):
    x = xyz @ cam.cam_from_world[:, :3].T + cam.cam_from_world[:, 3]
    uv = x @ cam.K.T
    return uv[:, :2] / uv[:, 2:3]


def test_tie_points_project_onto_their_keypoints(fabricated_reference):
    b = ReferenceBundle.load(fabricated_reference)
    assert len(b) == 9 and b.image_names == sorted(b.image_names)
    assert b.crs == "local" and b.origin.tolist() == [0.0, 0.0, 0.0] and b.aoi == ()
    assert b.points_xyz.shape == (len(b.point_ids), 3) and b.points_xyz.dtype == np.float64
    assert b.points_rgb.dtype == np.uint8
    for name in b.image_names:
        kp = b.keypoints(name)
        tp = b.tie_points(name)
        cam = b.camera(name)
        assert kp.xy.dtype == np.float32 and kp.descriptors.shape == (len(kp.xy), 128)
        assert kp.descriptors.dtype == np.uint8 and kp.point3d_ids.dtype == np.int64
        assert 0 < len(tp.xy) == int((kp.point3d_ids >= 0).sum())
        assert np.abs(_project(cam, tp.xyz) - tp.xy).max() < 1e-3
        # The camera looks straight down from 40 m.
        assert cam.centre[2] == pytest.approx(40.0)
        assert cam.K[0, 0] == pytest.approx(700.0) and cam.K[0, 2] == pytest.approx(399.5)


def test_network_image_and_mapping(fabricated_reference):
    b = ReferenceBundle.load(fabricated_reference)
    name = b.image_names[0]
    img = b.network_image(name)
    m = b.network_mapping(name)
    assert img.shape == (384, 512, 3) and img.dtype == np.uint8
    assert (m.net_w, m.net_h, m.orig_w, m.orig_h) == (512, 384, 800, 600)
    assert m == network_mapping_for(800, 600)
    corner = m.to_network(np.array([[-0.5, -0.5], [799.5, 599.5]]))
    assert corner == pytest.approx(np.array([[-0.5, -0.5], [511.5, 383.5]]))


def test_descriptors_slot(fabricated_reference, tmp_path):
    ref = tmp_path / "ref"
    shutil.copytree(fabricated_reference, ref)
    assert ReferenceBundle.load(ref).descriptors is None
    d = np.random.default_rng(0).normal(size=(9, 16)).astype(np.float32)
    np.save(ref / "descriptors.npy", d / np.linalg.norm(d, axis=1, keepdims=True))
    got = ReferenceBundle.load(ref).descriptors
    assert got.shape == (9, 16) and np.allclose(np.linalg.norm(got, axis=1), 1.0)
    np.save(ref / "descriptors.npy", d[:5])
    with pytest.raises(SurveyError, match=r"descriptors\.npy: shape \(5, 16\) does not match 9 images"):
        ReferenceBundle.load(ref)


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda r: (r / "reference.json").unlink(), r"reference\.json: missing"),
        (lambda r: (r / "reference.json").write_text("{not json"), r"reference\.json: unreadable manifest"),
        (lambda r: (r / "sparse" / "points3D.bin").unlink(), r"points3D\.bin: missing"),
        (lambda r: (r / "features.npz").write_bytes(b"garbage"), r"features\.npz: cannot read features"),
        (lambda r: (r / "sparse" / "images.bin").write_bytes(b"\x00" * 5), r"sparse/images\.bin: truncated"),
    ],
)
def test_damaged_bundles_name_the_file(fabricated_reference, tmp_path, damage, message):
    ref = tmp_path / "ref"
    shutil.copytree(fabricated_reference, ref)
    # Sealed: the checksums name the damaged file first (exit 2).
    sealed = tmp_path / "sealed"
    shutil.copytree(fabricated_reference, sealed)
    damage(sealed)
    with pytest.raises(BundleError, match=message.split(":")[0]):
        ReferenceBundle.load(sealed)
    # A bundle written before checksums: the loader's own checks say what is wrong.
    (ref / "checksums.json").unlink()
    damage(ref)
    with pytest.raises(BundleError, match=message):
        ReferenceBundle.load(ref)


def test_unknown_image_and_format(fabricated_reference, tmp_path):
    b = ReferenceBundle.load(fabricated_reference)
    with pytest.raises(SurveyError, match="no survey image named 'nope.jpg'"):
        b.camera("nope.jpg")
    ref = tmp_path / "ref"
    shutil.copytree(fabricated_reference, ref)
    (ref / "checksums.json").unlink()  # the loader's own check, not the checksums'
    doc = json.loads((ref / "reference.json").read_text())
    doc["format"] = "edgeagent-reference/99"
    (ref / "reference.json").write_text(json.dumps(doc))
    with pytest.raises(SurveyError, match="format is 'edgeagent-reference/99'"):
        ReferenceBundle.load(ref)
    with pytest.raises(SurveyError, match="not a folder"):
        ReferenceBundle.load(tmp_path / "absent")


def test_writer_is_atomic(fabricated_reference, tmp_path):
    import pycolmap

    b = ReferenceBundle.load(fabricated_reference)
    src_images = fabricated_reference.with_name(fabricated_reference.name + ".src")
    rec = pycolmap.Reconstruction()
    rec.read_binary(str(fabricated_reference / "sparse"))
    feats = {n: (b.keypoints(n).xy, b.keypoints(n).descriptors) for n in b.image_names}
    out = tmp_path / "out"
    bad = dict(feats)
    bad.pop(b.image_names[4])
    with pytest.raises(SurveyError, match=f"no features for registered image {b.image_names[4]}"):
        write_bundle(out, rec, bad, src_images, {})
    assert list(tmp_path.iterdir()) == []  # no REF, no temporary folder left behind
    write_bundle(out, rec, feats, src_images, {"georeference": {"method": "test"}})
    again = ReferenceBundle.load(out)
    assert again.image_names == b.image_names and again.manifest["georeference"]["method"] == "test"
    with pytest.raises(SurveyError, match="already exists"):
        write_bundle(out, rec, feats, src_images, {})
    # An overwrite that fails keeps the old bundle intact.
    with pytest.raises(SurveyError):
        write_bundle(out, rec, bad, src_images, {}, overwrite=True)
    assert ReferenceBundle.load(out).manifest["georeference"]["method"] == "test"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_fabricated_bundle_is_deterministic(tmp_path):
    a = fabricate_bundle(tmp_path / "a", n_images=4, keypoints_per_image=300, n_points=800, width=400, height=300, focal=350.0)
    c = fabricate_bundle(tmp_path / "c", n_images=4, keypoints_per_image=300, n_points=800, width=400, height=300, focal=350.0)
    ba, bc = ReferenceBundle.load(a), ReferenceBundle.load(c)
    n = ba.image_names[2]
    assert np.array_equal(ba.keypoints(n).descriptors, bc.keypoints(n).descriptors)
    assert np.array_equal(ba.points_xyz, bc.points_xyz)


def test_describe_cli_fills_the_descriptor_slot(fabricated_reference, tmp_path):
    import subprocess
    import sys

    ref = tmp_path / "ref"
    shutil.copytree(fabricated_reference, ref)
    r = subprocess.run([sys.executable, "-m", "edgeagent", "survey", "describe", str(ref), "--method", "vlad"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    b = ReferenceBundle.load(ref)
    assert b.descriptors.shape[0] == 9 and np.allclose(np.linalg.norm(b.descriptors, axis=1), 1.0, atol=1e-4)
    assert b.manifest["descriptor"]["method"] == "vlad"
    r = subprocess.run([sys.executable, "-m", "edgeagent", "survey", "describe", str(tmp_path / "nope")],
                       capture_output=True, text=True)
    assert r.returncode == 1 and "nope: not a reference bundle" in r.stderr
