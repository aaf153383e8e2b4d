"""build_bundle_descriptors on hand-made bundle folders."""

from __future__ import annotations

import json

import numpy as np
import pytest

from edgeagent.errors import RetrievalError
from edgeagent.retrieval.index import build_bundle_descriptors
from edgeagent.retrieval.methods import load_descriptor, make_descriptor
from tests.retrieval.conftest import write_ref


def test_writes_descriptors_state_and_manifest(tmp_path, lund_images):
    ref = write_ref(tmp_path / "REF", lund_images)
    before = json.loads((ref / "reference.json").read_text())
    build_bundle_descriptors(ref, "vlad", progress=None)
    d = np.load(ref / "descriptors.npy")
    assert d.dtype == np.float32 and d.shape == (len(lund_images), 32 * 128)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-5)
    assert (ref / "retrieval" / "codebook.npz").is_file()
    doc = json.loads((ref / "reference.json").read_text())
    assert doc["descriptor"]["method"] == "vlad"
    assert doc["descriptor"]["dim"] == 32 * 128
    assert doc["descriptor"]["trained_on"] == len(lund_images)
    assert doc["images"] == before["images"]
    assert not list(ref.glob(".*tmp*"))
    # Rows follow reference.json order: each survey image is its own nearest row.
    desc = load_descriptor(ref)
    for i, e in enumerate(doc["images"]):
        assert int(np.argmax(d @ desc.describe(lund_images[e["name"]]))) == i


def test_default_image_path_is_images_stem_jpg(tmp_path, lund_images):
    ref = write_ref(tmp_path / "REF", dict(list(lund_images.items())[:3]))
    doc = json.loads((ref / "reference.json").read_text())
    doc["images"] = [{"name": e["name"]} for e in doc["images"]]
    (ref / "reference.json").write_text(json.dumps(doc))
    build_bundle_descriptors(ref, progress=None)
    assert np.load(ref / "descriptors.npy").shape[0] == 3


def test_empty_survey(tmp_path):
    (tmp_path / "reference.json").write_text(json.dumps({"images": []}))
    with pytest.raises(RetrievalError, match="empty survey"):
        build_bundle_descriptors(tmp_path, progress=None)


def test_unreadable_image_names_the_file(tmp_path, lund_images):
    ref = write_ref(tmp_path / "REF", dict(list(lund_images.items())[:3]))
    bad = ref / "images" / "02.jpg"
    bad.write_bytes(b"\xff\xd8 truncated")
    with pytest.raises(RetrievalError, match=r"images/02\.jpg"):
        build_bundle_descriptors(ref, progress=None)
    assert not (ref / "descriptors.npy").exists()


def test_missing_manifest(tmp_path):
    with pytest.raises(RetrievalError, match="reference.json"):
        build_bundle_descriptors(tmp_path, progress=None)


def test_unknown_method(tmp_path):
    with pytest.raises(RetrievalError, match="unknown"):
        make_descriptor("netvlad")
    with pytest.raises(RetrievalError, match="pointmap model"):
        make_descriptor("pointmap-encoder")
