"""The compiled plane step against the same step written plainly with OpenCV box filters and numpy."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from edgeagent.densify.sweep_kernel import levels, plane_step, quantise


def _box(img, win):
    return cv2.boxFilter(img.astype(np.float64), cv2.CV_64F, (win, win), normalize=True, borderType=cv2.BORDER_REFLECT)


def _state(n_src, h, w):
    return {"best": np.full((h, w), -3.0, np.float32), "best_idx": np.full((h, w), -1.0, np.float32),
            "best_prev": np.full((h, w), np.nan, np.float32), "best_next": np.full((h, w), np.nan, np.float32),
            "best_src": np.full((n_src, h, w), -1.0, np.float32),
            "own_val": np.full((n_src, h, w), -2.0, np.float32), "own_idx": np.full((n_src, h, w), -1.0, np.float32)}


def _reference_sweep(planes, inside, r_img, win, k):
    """The plane sweep's bookkeeping, one whole-image numpy expression at a time (float64 window sums)."""
    n_src, h, w = planes[0].shape
    st = {key: v.astype(np.float64) for key, v in _state(n_src, h, w).items()}
    r_mean = _box(r_img, win)
    r_std = np.sqrt(np.maximum(_box(r_img * r_img, win) - r_mean ** 2, 0)) + 1e-6
    prev = np.full((h, w), np.nan)
    for i, warped in enumerate(planes):
        nccs = np.empty((n_src, h, w))
        for j in range(n_src):
            s = warped[j].astype(np.float64)
            m = _box(s, win)
            sd = np.sqrt(np.maximum(_box(s * s, win) - m * m, 0)) + 1e-6
            nccs[j] = np.where(inside[i][j] > 0, (_box(s * r_img, win) - m * r_mean) / (sd * r_std), -1.0)
            better = nccs[j] > st["own_val"][j]
            st["own_val"][j][better], st["own_idx"][j][better] = nccs[j][better], i
        score = np.sort(nccs, axis=0)[n_src - k:].mean(axis=0)
        st["best_next"][st["best_idx"] == i - 1] = score[st["best_idx"] == i - 1]
        up = score > st["best"]
        st["best"][up], st["best_idx"][up], st["best_prev"][up], st["best_next"][up] = score[up], i, prev[up], np.nan
        st["best_src"][:, up] = nccs[:, up]
        prev = score
    return st


def _scene(rng, n_src, h, w, n_planes):
    """A textured reference, sources that match it shifted by a plane-dependent amount, random inside masks."""
    base = cv2.GaussianBlur(rng.random((h + 8, w + 8)).astype(np.float32), (0, 0), 1.2)
    base = (base - base.min()) / (base.max() - base.min())
    r_img = np.rint(base[4:4 + h, 4:4 + w] * 255) / 255.0
    planes, inside = [], []
    for i in range(n_planes):
        shift = i - n_planes // 2
        warped = np.empty((n_src, h, w), np.float32)
        for j in range(n_src):
            dx = shift + j - 1
            img = base[4:4 + h, 4 + dx // 2:4 + dx // 2 + w] if 0 <= 4 + dx // 2 <= 8 else base[:h, :w]
            warped[j] = np.clip(img + rng.normal(0, 0.02, (h, w)), 0, 1)
        planes.append(warped)
        inside.append((rng.random((n_src, h, w)) > 0.05).astype(np.uint8))
    return r_img.astype(np.float32), planes, inside


@pytest.mark.parametrize(("win", "k", "n_src"), [(7, 2, 4), (7, 1, 3), (5, 3, 4), (9, 2, 2)])
def test_the_kernel_gives_the_plain_steps_result(win, k, n_src):
    rng = np.random.default_rng(win * 10 + k)
    h, w, n_planes = 37, 53, 7
    r_img, planes, inside = _scene(rng, n_src, h, w, n_planes)
    want = _reference_sweep(planes, inside, r_img, win, k)

    n_lv = levels(win)
    r_q = quantise(r_img, n_lv)
    r_f = r_q.astype(np.float32) / n_lv
    r_mean = _box(r_f, win).astype(np.float32)
    r_std = (np.sqrt(np.maximum(_box(r_f * r_f, win) - r_mean.astype(np.float64) ** 2, 0)) + 1e-6).astype(np.float32)
    got = _state(n_src, h, w)
    prev, score = np.full((h, w), np.nan, np.float32), np.empty((h, w), np.float32)
    for i in range(n_planes):
        plane_step(i, k, win // 2, planes[i], inside[i], r_q, r_mean, r_std, got, prev, score, workers=3)
        prev, score = score, prev

    # Plane indices: equal but where two planes score alike within the 1/levels quantisation's rounding.
    same = got["best_idx"] == want["best_idx"]
    assert same.mean() > 0.995
    np.testing.assert_allclose(got["best"], want["best"], atol=2e-3)
    np.testing.assert_allclose(got["best_src"][:, same], want["best_src"][:, same], atol=2e-3)
    for key in ("best_prev", "best_next"):
        g, e = got[key][same], want[key][same]
        assert np.array_equal(np.isnan(g), np.isnan(e)), key
        np.testing.assert_allclose(g[~np.isnan(g)], e[~np.isnan(e)], atol=2e-3)
    assert (got["own_idx"] == want["own_idx"]).mean() > 0.995
    np.testing.assert_allclose(got["own_val"], want["own_val"], atol=2e-3)
    assert np.all(got["best_idx"] >= 0)  # every pixel has a winner: the first plane always beats the start


def test_bands_do_not_change_the_result():
    """One band or several (one thread each): the same numbers, to the bit (the band edges are exact sums)."""
    rng = np.random.default_rng(3)
    h, w, n_src = 41, 29, 3
    r_img, planes, inside = _scene(rng, n_src, h, w, 5)
    r_q = quantise(r_img, levels(7))
    r_mean = np.full((h, w), 0.5, np.float32)
    r_std = np.full((h, w), 0.2, np.float32)
    runs = []
    for workers in (1, 4):
        st = _state(n_src, h, w)
        prev, score = np.full((h, w), np.nan, np.float32), np.empty((h, w), np.float32)
        for i in range(5):
            plane_step(i, 2, 3, planes[i], inside[i], r_q, r_mean, r_std, st, prev, score, workers=workers)
            prev, score = score, prev
        runs.append(st)
    for key in runs[0]:
        assert np.array_equal(runs[0][key], runs[1][key], equal_nan=True), key


def test_levels_keep_the_integer_sums_inside_int32():
    for win in range(3, 33, 2):
        n = levels(win)
        assert n % 255 == 0 and 255 <= n <= 4080
        assert win * win * n * n < 2**31
    assert levels(7) == 4080
    img = np.arange(256, dtype=np.float32) / 255.0
    assert np.array_equal(quantise(img, levels(7)), np.arange(256) * 16)  # 8-bit images are exact


def test_an_image_narrower_than_the_window_stays_inside_its_arrays():
    """3 x 2 pixels under a 7 px window: reflection alone would index outside; the kernel clamps."""
    h, w, n_src = 3, 2, 2
    st = _state(n_src, h, w)
    warped = np.full((n_src, h, w), 0.5, np.float32)
    r_q = quantise(np.array([[0.1, 0.9], [0.5, 0.2], [0.7, 0.3]], np.float32), levels(7))
    ones = np.ones((h, w), np.float32)
    plane_step(0, 2, 3, warped, np.ones((n_src, h, w), np.uint8), r_q, ones * 0.4, ones * 0.3, st,
               np.full((h, w), np.nan, np.float32), np.empty((h, w), np.float32))
    assert np.all(np.isfinite(st["best"])) and np.all(st["best_idx"] == 0)

