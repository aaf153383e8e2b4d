"""Retriever on a hand-made bundle (real SIFT tie-point features) and ViewCache decisions."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.errors import RetrievalError
from edgeagent.retrieval.index import build_bundle_descriptors
from edgeagent.retrieval.retriever import (
    Candidate,
    Retriever,
    ViewCache,
    reretrieve_needed,
    top_k_cosine,
    view_change_needed,
)
from tests.retrieval.conftest import perturb, write_ref


@pytest.fixture(scope="module")
def ref(tmp_path_factory, lund_images):
    root = write_ref(tmp_path_factory.mktemp("ref") / "REF", lund_images, features=True)
    build_bundle_descriptors(root, progress=None)
    return root


def test_top_k_cosine_sorted_and_clipped():
    m = np.eye(4, dtype=np.float32)
    q = np.array([0.1, 0.9, 0.3, 0.0], np.float32)
    idx, s = top_k_cosine(m, q, 3)
    assert idx.tolist() == [1, 2, 0] and np.allclose(s, [0.9, 0.3, 0.1])
    idx, _ = top_k_cosine(m, q, 10)
    assert len(idx) == 4


def test_query_perturbed_frame_ranks_source_first_with_verification(ref, lund_images):
    r = Retriever(ref, top_k=3, rerank=True)
    for name, img in lund_images.items():
        c = r.query(perturb(img))
        assert len(c) == 3 and all(isinstance(x, Candidate) for x in c)
        assert c[0].name == name
        assert c[0].n_verified is not None and c[0].n_verified >= 30
        assert c[0].n_verified > c[1].n_verified


def test_query_without_rerank_leaves_counts_empty(ref, lund_images):
    r = Retriever(ref, top_k=2, rerank=False)
    c = r.query(lund_images["09.jpg"])
    assert [x.name for x in c][0] == "09.jpg" and c[0].n_verified is None
    assert c[0].score >= c[1].score


def test_rerank_promotes_the_geometrically_verified_image(ref, lund_images):
    # Descriptor ranking is bypassed: candidates come in the wrong order and verification must fix it.
    r = Retriever(ref, top_k=3)
    wrong = [Candidate("22.jpg", 5, 0.9), Candidate("16.jpg", 4, 0.8), Candidate("08.jpg", 2, 0.1)]
    out = r.verify(perturb(lund_images["08.jpg"]), wrong)
    assert out[0].name == "08.jpg"


def test_missing_descriptors_file(tmp_path, lund_images):
    root = write_ref(tmp_path / "REF", dict(list(lund_images.items())[:2]))
    with pytest.raises(RetrievalError, match="descriptors.npy"):
        Retriever(root)


def test_nan_row_in_bundle_rejected(tmp_path, lund_images):
    root = write_ref(tmp_path / "REF", dict(list(lund_images.items())[:3]))
    build_bundle_descriptors(root, progress=None)
    d = np.load(root / "descriptors.npy")
    d[1, 0] = np.nan
    np.save(root / "descriptors.npy", d)
    with pytest.raises(RetrievalError, match="NaN"):
        Retriever(root)


# -- ViewCache: pure decisions --------------------------------------------------------------------------


def test_reretrieve_needed_thresholds():
    assert not reretrieve_needed(0.50, 0.55, 0.85)
    assert reretrieve_needed(0.40, 0.55, 0.85)
    assert reretrieve_needed(float("nan"), 0.5, 0.85)
    assert reretrieve_needed(0.3, 0.0, 0.85)


def test_view_change_needed_thresholds():
    assert not view_change_needed(0.93, 0.85)
    assert view_change_needed(0.70, 0.85)
    assert view_change_needed(float("nan"), 0.85)
    assert not view_change_needed(0.1, 0.0)  # disabled


def test_view_cache_frame_change_alone_triggers():
    # The survey image is about equally similar before and after, but the frame itself changed: a pan
    # that keeps the same survey image in view still counts as a view change.
    db = np.stack([_unit(1, 0, 0, 0), _unit(0, 1, 0, 0)])
    vc = ViewCache(db, ["a", "b"], reretrieve_below=0.85, view_change_below=0.85)
    f0 = _unit(0.5, 0, 1, 0)
    vc.choose("ptz", "a", f0)
    d = vc.check("ptz", _unit(0.5, 0, 0, 1))
    assert d.similarity == pytest.approx(vc.similarity("ptz", f0))
    assert d.frame_similarity < 0.85 and d.retrieve and d.view_changed
    off = ViewCache(db, ["a", "b"], reretrieve_below=0.85, view_change_below=0.0)
    off.choose("ptz", "a", f0)
    assert not off.check("ptz", _unit(0.5, 0, 0, 1)).retrieve


def _unit(*v):
    a = np.asarray(v, np.float32)
    return a / np.linalg.norm(a)


def test_view_cache_first_frame_then_stable_then_moved():
    db = np.stack([_unit(1, 0, 0), _unit(0, 1, 0), _unit(0, 0, 1)])
    vc = ViewCache(db, ["a", "b", "c"], reretrieve_below=0.85)
    f0 = _unit(1, 0.2, 0)
    d = vc.check("cam1", f0)
    assert d.retrieve and not d.view_changed and d.cached is None
    s0 = vc.choose("cam1", "a", f0)
    assert s0 == pytest.approx(float(db[0] @ f0))
    # Nearly the same view: no retrieval.
    d = vc.check("cam1", _unit(1, 0.25, 0.05))
    assert not d.retrieve and not d.view_changed and d.cached == "a"
    # The camera panned towards "b": similarity to "a" fell well below 85 % of its baseline.
    d = vc.check("cam1", _unit(0.6, 1, 0))
    assert d.retrieve and d.view_changed and d.similarity < 0.85 * s0
    # Other cameras are independent.
    assert vc.check("cam2", f0).retrieve and vc.choice("cam2") is None
    vc.forget("cam1")
    assert vc.choice("cam1") is None


def test_view_cache_rejects_bad_threshold_and_unknown_image():
    db = np.stack([_unit(1, 0)])
    with pytest.raises(RetrievalError, match="reretrieve_below"):
        ViewCache(db, ["a"], reretrieve_below=1.5)
    with pytest.raises(RetrievalError, match="view_change_below"):
        ViewCache(db, ["a"], view_change_below=-1)
    with pytest.raises(RetrievalError, match="'zz'"):
        ViewCache(db, ["a"]).choose("cam", "zz", _unit(1, 0))
