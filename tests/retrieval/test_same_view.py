"""ViewCache.same_view: a frame that shows the view last described needs no descriptor (pure numpy)."""

from __future__ import annotations

import numpy as np

from edgeagent.retrieval.retriever import ViewCache, view_thumbnail


def _scene(shift_px: int = 0, noise: float = 0.0, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(0)
    base = rng.integers(0, 255, (27, 48), dtype=np.uint8)
    big = np.kron(base, np.ones((40, 40), np.uint8))  # 1080 x 1920, blocks of 40 px
    img = np.roll(big, shift_px, axis=1).astype(np.float32)
    img += np.random.default_rng(seed).normal(0, noise, img.shape)
    return np.repeat(np.clip(img, 0, 255).astype(np.uint8)[..., None], 3, axis=2)


def test_same_view_under_noise_not_after_a_pan_and_only_with_a_cached_choice():
    cache = ViewCache(np.eye(2, dtype=np.float32), ["a", "b"])
    first = view_thumbnail(_scene())
    assert first.shape == (64 * 36,) and abs(float(np.linalg.norm(first)) - 1.0) < 1e-4
    cache.remember_view("cam", first)
    assert not cache.same_view("cam", first)  # no survey image chosen yet: must retrieve
    cache.choose("cam", "a", np.array([1.0, 0.0], np.float32))
    assert cache.same_view("cam", view_thumbnail(_scene(noise=6.0, seed=1)))  # sensor noise: same view
    assert not cache.same_view("cam", view_thumbnail(_scene(shift_px=96)))  # a 3 degree pan at 1920 px
    cache.forget("cam")  # a failed registration: describe and retrieve again
    cache.choose("cam", "a", np.array([1.0, 0.0], np.float32))
    assert not cache.same_view("cam", first)


def test_a_blank_frame_has_a_zero_thumbnail_and_never_matches():
    cache = ViewCache(np.eye(2, dtype=np.float32), ["a", "b"])
    blank = view_thumbnail(np.full((540, 960, 3), 128, np.uint8))
    assert not blank.any()
    cache.choose("cam", "a", np.array([1.0, 0.0], np.float32))
    cache.remember_view("cam", blank)
    assert not cache.same_view("cam", blank)
