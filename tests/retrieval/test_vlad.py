"""VLAD over RootSIFT on real photos: self-retrieval under perturbation, norms, state round trip."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.errors import RetrievalError
from edgeagent.retrieval.base import check_descriptor
from edgeagent.retrieval.vlad import VladDescriptor, rootsift, vlad_encode
from tests.retrieval.conftest import perturb


def test_rootsift_rows_are_unit_and_nonnegative():
    d = np.abs(np.random.default_rng(0).standard_normal((5, 128))).astype(np.float32) * 100
    r = rootsift(d)
    assert np.allclose(np.linalg.norm(r, axis=1), 1.0, atol=1e-5)
    assert (r >= 0).all()


def test_vlad_encode_hand_computed():
    centres = np.array([[0.0, 0.0], [10.0, 0.0]], np.float32)
    desc = np.array([[1.0, 0.0], [0.0, 2.0], [12.0, 0.0]], np.float32)
    # centre 0 gets residuals (1,0)+(0,2) = (1,2); centre 1 gets (2,0); intra-L2 then signed sqrt.
    r0 = np.array([1.0, 2.0]) / np.sqrt(5.0)
    expect = np.sqrt(np.r_[r0, [1.0, 0.0]])
    assert np.allclose(vlad_encode(desc, centres), expect, atol=1e-6)


def test_descriptors_unit_norm_and_dim(trained_vlad, lund_images):
    for img in lund_images.values():
        v = trained_vlad.describe(img)
        assert v.dtype == np.float32 and v.shape == (32 * 128,)
        assert abs(float(np.linalg.norm(v)) - 1.0) < 1e-5


def test_perturbed_copy_retrieves_itself_at_rank_1(trained_vlad, lund_images):
    names = list(lund_images)
    db = np.stack([trained_vlad.describe(lund_images[n]) for n in names])
    for i, n in enumerate(names):
        assert int(np.argmax(db @ trained_vlad.describe(lund_images[n]))) == i
        q = trained_vlad.describe(perturb(lund_images[n]))
        s = db @ q
        assert int(np.argmax(s)) == i, f"{n}: perturbed copy ranked {names[int(np.argmax(s))]} first ({s.round(3)})"


def test_save_load_round_trip(trained_vlad, lund_images, tmp_path):
    info = trained_vlad.save(tmp_path)
    assert info["state"] == "retrieval/codebook.npz"
    again = VladDescriptor.load(tmp_path)
    img = next(iter(lund_images.values()))
    assert np.array_equal(again.describe(img), trained_vlad.describe(img))
    assert again.params == trained_vlad.params


def test_pca_whitening_gives_unit_vectors_of_reduced_dim(lund_images):
    v = VladDescriptor(k=16, pca_dim=4)
    v.train(list(lund_images.values()))
    d = v.describe(next(iter(lund_images.values())))
    assert d.shape == (4,) and abs(float(np.linalg.norm(d)) - 1.0) < 1e-5


def test_empty_survey_is_an_error():
    with pytest.raises(RetrievalError, match="empty survey"):
        VladDescriptor().train([])


def test_a_hazed_copy_is_equalised_and_retrieves_itself_and_a_clear_image_is_described_as_it_is(trained_vlad, lund_images):
    """Fog scales every contrast by its transmission: SIFT's absolute threshold then finds almost nothing.
    The VLAD's SIFT equalises such an image (registration.contrast = "auto"'s rule) and leaves others."""
    import cv2

    from edgeagent.retrieval.vlad import sift_features

    names = list(lund_images)
    db = np.stack([trained_vlad.describe(lund_images[n]) for n in names])
    for i, n in enumerate(names):
        img = lund_images[n]
        grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        small = cv2.resize(grey, None, fx=512 / max(grey.shape), fy=512 / max(grey.shape), interpolation=cv2.INTER_AREA)
        plain = cv2.SIFT_create(nfeatures=1500).detect(small, None)
        assert len(sift_features(img, 512, 1500)[0]) == len(plain)  # a clear image: SIFT as it always was
        haze = np.clip(img.astype(np.float32) * 0.2 + 0.8 * 200.0, 0, 255).astype(np.uint8)  # a fifth of its contrast
        hazed = cv2.resize(cv2.cvtColor(haze, cv2.COLOR_RGB2GRAY), small.shape[::-1], interpolation=cv2.INTER_AREA)
        assert len(cv2.SIFT_create(nfeatures=1500).detect(hazed, None)) < 0.1 * len(plain)
        assert len(sift_features(haze, 512, 1500)[0]) > 0.4 * len(plain)
        assert int(np.argmax(db @ trained_vlad.describe(haze))) == i, n


def test_featureless_image_is_an_error(trained_vlad):
    with pytest.raises(RetrievalError, match="no SIFT features"):
        trained_vlad.describe(np.full((200, 300, 3), 128, np.uint8))


def test_untrained_descriptor_is_an_error(lund_images):
    with pytest.raises(RetrievalError, match="not trained"):
        VladDescriptor().describe(next(iter(lund_images.values())))


def test_nan_descriptor_rejected():
    v = np.ones(8, np.float32)
    v[3] = np.nan
    with pytest.raises(RetrievalError, match="NaN"):
        check_descriptor(v, "frame cam1")
    with pytest.raises(RetrievalError, match="all zeros"):
        check_descriptor(np.zeros(8), "frame cam1")


def test_corrupt_codebook_names_the_file(tmp_path):
    (tmp_path / "codebook.npz").write_bytes(b"not a zip")
    with pytest.raises(RetrievalError, match="codebook.npz"):
        VladDescriptor.load(tmp_path)
