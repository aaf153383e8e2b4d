"""The plane sweep's per-plane step as one compiled pass (numba): window sums, NCC and the best-plane
bookkeeping of every pixel for one plane, given the sources already warped onto the reference.

What :func:`~edgeagent.densify.planesweep.plane_sweep` did for each plane and source in a chain of whole-image
OpenCV and numpy calls (three box filters, a dozen elementwise passes, masked copies: 19 passes over the
image's memory) is here one pass per band of rows that keeps its data in cache: running column sums of the
warped source ``s``, ``s^2`` and ``s * r`` over the window's rows (slid down one row at a time), window sums
of those along each row, the zero-mean NCC

    ncc = (E[s r] - E[s] E[r]) / ((sqrt(max(E[s^2] - E[s]^2, 0)) + 1e-6) * r_std)

(-1 where the source window leaves the source image), each source's own best plane, the mean of the best
``k`` sources (the plane's score), and the winner so far with its neighbours' scores for the sub-plane
parabola. The sums are int32 on the images quantised to :func:`levels` (16 steps per 8-bit grey level):
exact, so a running sum never drifts, where float32 running sums moved a low-texture window's variance
(the difference of two near-equal sums) enough to change depths; the NCC is float32 from them. Depths
agree with the float64 step to the quantisation's rounding (tests/densify/test_sweep_kernel.py; on
real frames 8-163 of 118-204 k pixels differ by more than 0.01 %, docs/densify.md).

Window edges: the reference's own border is reflected as ``cv2.BORDER_REFLECT`` (``fedcba|abcdef``); a source
window that leaves the source image scores -1 by the inside mask, as before.

The compiled code releases the GIL; the rows are cut into one band per core, each band on its own Python
thread (not numba's parallel loops, whose OpenMP workers spin-wait between launches and cost CPU time that
a loaded site PC does not have, and whose default threading layer refuses two launches at once from two
threads).
"""

from __future__ import annotations

import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np

__all__ = ["helper_cpu_s", "levels", "pad_source", "plane_step", "plane_step_warp", "quantise", "warm_up", "warp"]


def levels(window: int) -> int:
    """Grey levels of the quantised images the window sums run on, for a ``window`` px square: a multiple
    of 255, so an image that came from 8 bits (``to_grey``) is exact, as many as int32 sums allow (the
    largest, ``window^2 * levels^2``, under 2^31), at most 16 steps per 8-bit level: 4080 up to an 11 px
    window (a bilinear sample kept to 1/16 of a level), 1275 at 31 px."""
    top = int(np.sqrt((2**31 - 1) / (window * window)))
    return int(min(16, max(1, top // 255)) * 255)


@numba.njit(cache=True, inline="always")
def _reflect(i: int, n: int) -> int:
    """``cv2.BORDER_REFLECT`` index (the edge pixel repeated): -1 -> 0, -2 -> 1, n -> n - 1; clamped into
    the image when a window is wider than it (the kernel has no bounds checks)."""
    if i < 0:
        i = -i - 1
    if i >= n:
        i = 2 * n - i - 1
    return min(max(i, 0), n - 1)


_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}  # numpy's errors: no zero-division branch


@numba.njit(**_JIT)
def _window_sum7(col, pad, out):
    """:func:`_window_sum` for the default 7 px window, with constant offsets so that it vectorises (about
    a third of the time of the general one)."""
    w = col.shape[0]
    pad[0], pad[1], pad[2] = col[2], col[1], col[0]
    pad[w + 3], pad[w + 4], pad[w + 5] = col[w - 1], col[w - 2], col[w - 3]
    for x in range(w):
        pad[3 + x] = col[x]
    for x in range(w):
        out[x] = pad[x] + pad[x + 1] + pad[x + 2] + pad[x + 3] + pad[x + 4] + pad[x + 5] + pad[x + 6]


@numba.njit(**_JIT)
def _window_sum(col, pad, out, half):
    """``out[x]`` = the sum of ``col`` over ``x - half .. x + half``, ``col`` reflected at both ends
    (``cv2.BORDER_REFLECT``); ``pad``: scratch of at least ``len(col) + 2 * half``."""
    if half == 3 and col.shape[0] >= 3:
        _window_sum7(col, pad, out)
        return
    w = col.shape[0]
    for t in range(-half, w + half):
        pad[t + half] = col[_reflect(t, w)]
    for x in range(w):
        out[x] = pad[x]
    for d in range(1, 2 * half + 1):
        for x in range(w):
            out[x] += pad[x + d]


def pad_source(img: np.ndarray, shape: tuple[int, int] | None = None) -> np.ndarray:
    """(H, W) float in [0, 1] -> float32 with a border of zeros one pixel wide (the warp's
    ``BORDER_CONSTANT`` 0: a sample within a pixel of the edge blends with it), at least ``shape``
    (its rows and columns beyond the image are zero too, so sources of several sizes share one array)."""
    h, w = img.shape
    ph, pw = (h, w) if shape is None else (max(h, shape[0]), max(w, shape[1]))
    out = np.zeros((ph + 2, pw + 2), np.float32)
    out[1:h + 1, 1:w + 1] = img
    return out


@numba.njit(**_JIT)
def _warp_row(src, sh, sw, hm, r, x0, x1, out, idx, fu, fv, ok, scale):
    """``out[x0:x1]`` = the bilinear sample of source pixel ``H (x, r, 1)`` for each reference column ``x``
    (``hm``: the 3x3 homography ``H``, reference -> source pixels, as 9 float64), 0 where that lies a pixel
    or more outside the source or behind its camera; ``src``: the source padded by :func:`pad_source`
    (``sh`` x ``sw`` inside). Two loops, both vectorised: the coordinates (float32, one division per
    pixel), then the four taps (AVX2 gathers). ``idx``, ``fu``, ``fv``, ``ok``: scratch of the row's width."""
    zero = np.float32(0.0)
    one = np.float32(1.0)
    fsw, fsh = np.float32(sw), np.float32(sh)
    fsw1, fsh1 = fsw + one, fsh + one
    h00, h01, h02 = np.float32(hm[0]), np.float32(hm[1]), np.float32(hm[2])
    h10, h11, h12 = np.float32(hm[3]), np.float32(hm[4]), np.float32(hm[5])
    h20, h21, h22 = np.float32(hm[6]), np.float32(hm[7]), np.float32(hm[8])
    fr = np.float32(r)
    xr, yr, wr = h01 * fr + h02, h11 * fr + h12, h21 * fr + h22
    pw = src.shape[1]
    for x in range(x0, x1):
        fx = np.float32(x)
        wd = wr + h20 * fx
        iw = one / wd
        u = (xr + h00 * fx) * iw + one  # in the padded source
        v = (yr + h10 * fx) * iw + one
        inside = (wd > zero) & (u > zero) & (u < fsw1) & (v > zero) & (v < fsh1)
        u = u if u > zero else zero  # NaN -> 0: the index stays in the array whatever H gives
        u = u if u < fsw1 else fsw
        v = v if v > zero else zero
        v = v if v < fsh1 else fsh
        iu, iv = np.int32(u), np.int32(v)  # floor (u, v >= 0): at most sw, sh, so the taps + 1 stay in the pad
        idx[x] = iv * pw + iu
        fu[x] = u - np.float32(iu)
        fv[x] = v - np.float32(iv)
        ok[x] = scale if inside else zero
    flat = src.ravel()
    for x in range(x0, x1):
        p = idx[x]
        a, b = np.float32(flat[p]), np.float32(flat[p + 1])
        c, d = np.float32(flat[p + pw]), np.float32(flat[p + pw + 1])
        gu, gv = fu[x], fv[x]
        top = a + (b - a) * gu
        bot = c + (d - c) * gu
        out[x] = (top + (bot - top) * gv) * ok[x]


@numba.njit(**_JIT)
def _warp_rows(src, sh, sw, hm, r0, r1, out, scale):
    w = out.shape[1]
    idx = np.empty(w, np.int32)
    fu = np.empty(w, np.float32)
    fv = np.empty(w, np.float32)
    ok = np.empty(w, np.float32)
    for r in range(r0, r1):
        _warp_row(src, sh, sw, hm, r, 0, w, out[r], idx, fu, fv, ok, scale)


def warp(src: np.ndarray, H: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``src`` (H, W) float in [0, 1] warped onto a ``size`` = (width, height) image: reference pixel
    ``(x, y)`` takes the bilinear sample at ``H (x, y, 1)`` (``H``: reference -> source pixels, OpenCV's
    ``WARP_INVERSE_MAP``), 0 where that is a pixel or more outside ``src`` (``BORDER_CONSTANT`` 0). What
    the fused sweep step samples (:func:`plane_step_warp`), one image at a time; float32."""
    w, h = size
    out = np.empty((h, w), np.float32)
    sh, sw = src.shape
    _warp_rows(pad_source(src), sh, sw, np.ascontiguousarray(H, np.float64).ravel(), 0, h, out, np.float32(1.0))
    return out


@numba.njit(**_JIT)
def _source_row(fused, j, rr, lv, half_step, warped, srcs, sizes, hs, boxes, out, row, idx, fu, fv, ok):
    """Source ``j``'s row ``rr`` on this plane, quantised (``int32(value * lv + 0.5)``) into ``out``: from
    ``warped`` or, ``fused``, warped here from ``srcs`` over its box (0 outside it)."""
    w = out.shape[0]
    if not fused:
        ws = warped[j, rr]
        for x in range(w):
            out[x] = np.int32(ws[x] * lv + half_step)
        return
    x0, y0, x1, y1 = boxes[j, 0], boxes[j, 1], boxes[j, 2], boxes[j, 3]
    if rr < y0 or rr >= y1 or x1 <= x0:
        for x in range(w):
            out[x] = 0
        return
    _warp_row(srcs[j], sizes[j, 0], sizes[j, 1], hs[j], rr, x0, x1, row, idx, fu, fv, ok, np.float32(1.0))
    for x in range(x0):
        out[x] = 0
    for x in range(x0, x1):
        out[x] = np.int32(row[x] * lv + half_step)
    for x in range(x1, w):
        out[x] = 0


@numba.njit(**_JIT)
def _band(r0, r1, i, k, half, lv_int, fused, warped, srcs, sizes, hs, boxes, inside, r_q, r_mean, r_std,
          best, best_idx, best_prev, best_next, best_src, own_val, own_idx, score_prev, score):
    """Rows ``r0 .. r1 - 1`` of plane ``i``'s step (see :func:`plane_step`; ``fused``: the sources are
    warped here, :func:`plane_step_warp`)."""
    n_src, h, w = inside.shape
    win = 2 * half + 1
    n_px = win * win
    s1 = np.float32(1.0 / (n_px * lv_int))  # integer sums -> window means
    s2 = np.float32(1.0 / (n_px * lv_int * lv_int))
    fi = np.float32(i)
    zero = np.float32(0.0)
    one = np.float32(1.0)
    nan = np.float32(np.nan)
    eps = np.float32(1e-6)
    # Column sums over the window's rows (s, s^2, s*r), slid down one row at a time, and the window sums,
    # in int32 on values quantised to 1/levels: exact, so a running sum never drifts (a low-texture
    # window's variance is the difference of two near-equal sums), and 8 lanes wide.
    c0 = np.zeros((n_src, w), np.int32)
    c1 = np.zeros((n_src, w), np.int32)
    c2 = np.zeros((n_src, w), np.int32)
    pad = np.empty(w + win, np.int32)
    a0 = np.empty(w, np.int32)
    a1 = np.empty(w, np.int32)
    a2 = np.empty(w, np.int32)
    qa = np.empty(w, np.int32)
    ncc = np.empty((n_src, w), np.float32)
    t1 = np.empty(w, np.float32)
    t2 = np.empty(w, np.float32)
    improved = np.empty(w, np.uint8)
    top = np.empty(n_src, np.float32)
    lv = np.float32(lv_int)  # a warped sample in [0, 1] -> its quantised value
    half_step = np.float32(0.5)
    # The window's rows of each source, quantised, in a ring: row p in slot (p - r0 + half) % win, so the
    # row that leaves the window (p - win) is in the slot the entering one (p) takes; each row is read or
    # warped once.
    ring = np.empty((n_src, win, w), np.int32)
    row = np.empty(w, np.float32)
    idx = np.empty(w, np.int32)
    fu = np.empty(w, np.float32)
    fv = np.empty(w, np.float32)
    ok = np.empty(w, np.float32)
    for j in range(n_src):
        cj0, cj1, cj2 = c0[j], c1[j], c2[j]
        for dr in range(-half, half + 1):
            rr = _reflect(r0 + dr, h)
            qv, rs = ring[j, dr + half], r_q[rr]
            _source_row(fused, j, rr, lv, half_step, warped, srcs, sizes, hs, boxes, qv, row, idx, fu, fv, ok)
            for x in range(w):
                sv = qv[x]
                cj0[x] += sv
                cj1[x] += sv * sv
                cj2[x] += sv * rs[x]
    for r in range(r0, r1):
        if r > r0:  # slide the column sums down one row
            ra, rs_ = _reflect(r + half, h), _reflect(r - half - 1, h)
            ima, ims = r_q[ra], r_q[rs_]
            slot = (r - r0 + 2 * half) % win
            for j in range(n_src):
                _source_row(fused, j, ra, lv, half_step, warped, srcs, sizes, hs, boxes, qa, row, idx, fu, fv, ok)
                qs = ring[j, slot]
                cj0, cj1, cj2 = c0[j], c1[j], c2[j]
                for x in range(w):
                    sa, ss = qa[x], qs[x]
                    cj0[x] += sa - ss
                    cj1[x] += sa * sa - ss * ss
                    cj2[x] += sa * ima[x] - ss * ims[x]
                    qs[x] = sa
        rm, rsd = r_mean[r], r_std[r]
        for x in range(w):
            t1[x] = np.float32(-2.0)  # below any NCC (-1 outside a source): the first source always enters
            t2[x] = np.float32(-2.0)
        for j in range(n_src):
            _window_sum(c0[j], pad, a0, half)
            _window_sum(c1[j], pad, a1, half)
            _window_sum(c2[j], pad, a2, half)
            nj, ins, ov, oi = ncc[j], inside[j, r], own_val[j, r], own_idx[j, r]
            for x in range(w):
                m = np.float32(a0[x]) * s1
                var = np.float32(a1[x]) * s2 - m * m
                var = var if var > zero else zero
                v = (np.float32(a2[x]) * s2 - m * rm[x]) / ((np.sqrt(var) + eps) * rsd[x])
                v = v if ins[x] != 0 else np.float32(-1.0)
                nj[x] = v
                # each source's own best plane; a blend, not a branch, so the loop vectorises (both finite)
                o = ov[x]
                up = one if v > o else zero
                ov[x] = o + up * (v - o)
                oi[x] = oi[x] + up * (fi - oi[x])
                # the best two so far: t2 = max(t2, min(t1, v)), t1 = max(t1, v)
                a = t1[x]
                lo = v if v < a else a
                b2 = t2[x]
                t2[x] = lo if lo > b2 else b2
                t1[x] = v if v > a else a
        # The plane's score: the mean of the best k sources' NCC.
        sr = score[r]
        if k == 1:
            for x in range(w):
                sr[x] = t1[x]
        elif k == 2:
            for x in range(w):
                sr[x] = (t1[x] + t2[x]) * np.float32(0.5)
        else:  # k rounds of selection per pixel (n_src is a handful)
            for x in range(w):
                for j in range(n_src):
                    top[j] = ncc[j, x]
                tot = np.float32(0.0)
                for t in range(k):
                    m_at = t
                    for j in range(t + 1, n_src):
                        if top[j] > top[m_at]:
                            m_at = j
                    hi = top[m_at]
                    top[m_at] = top[t]
                    top[t] = hi
                    tot += hi
                sr[x] = tot / np.float32(k)
        # The winner so far, and its neighbours' scores for the parabola. Every value is loaded before the
        # selects (a load inside one arm of a select keeps the loop from vectorising).
        br, bir, bpr, bnr, pr = best[r], best_idx[r], best_prev[r], best_next[r], score_prev[r]
        for x in range(w):
            sc, b, bi, bp, bn, p = sr[x], br[x], bir[x], bpr[x], bnr[x], pr[x]
            bn = sc if bi == fi - one else bn  # the plane after the best is its "next"
            better = sc > b
            improved[x] = 1 if better else 0
            br[x] = sc if better else b
            bir[x] = fi if better else bi
            bpr[x] = p if better else bp
            bnr[x] = nan if better else bn
        for j in range(n_src):
            nj, bs = ncc[j], best_src[j, r]
            for x in range(w):
                a, b = nj[x], bs[x]
                bs[x] = a if improved[x] != 0 else b


#: Threads a sweep uses: every core (the kernel releases the GIL), at most 8.
_WORKERS = max(1, min(8, os.cpu_count() or 1))


class _Pool(threading.local):
    """One small thread pool per calling thread, made by it: its workers inherit that thread's scheduling
    priority (the daemon's dense thread runs niced, docs/densify.md), two densifying threads never wait on
    each other's pool, and the CPU time its workers spend is the caller's to count (:func:`helper_cpu_s`)."""

    executor: ThreadPoolExecutor | None = None
    cpu_s: float = 0.0

    def get(self, n: int) -> ThreadPoolExecutor:
        if self.executor is None:
            self.executor = ThreadPoolExecutor(max_workers=n, thread_name_prefix="edgeagent-sweep")
        return self.executor


_POOL = _Pool()


def helper_cpu_s() -> float:
    """CPU seconds the calling thread's sweep workers have spent so far (its own thread time leaves them
    out): the daemon adds them to a dense frame's ``densify_cpu``."""
    return _POOL.cpu_s


def _timed_band(*args) -> float:
    t0 = time.thread_time()
    _band(*args)
    return time.thread_time() - t0


def quantise(img: np.ndarray, n_levels: int) -> np.ndarray:
    """(H, W) float in [0, 1] -> int32 in 0 .. ``n_levels`` (nearest)."""
    return np.rint(np.clip(img, 0.0, 1.0) * n_levels).astype(np.int32)


_NO_WARPED = np.zeros((0, 1, 1), np.float32)
_NO_SRCS = np.zeros((0, 1, 1), np.float32)
_NO_SIZES = np.zeros((0, 2), np.int64)
_NO_HS = np.zeros((0, 9), np.float64)
_NO_BOXES = np.zeros((0, 4), np.int64)


def plane_step(i: int, k: int, half: int, warped: np.ndarray, inside: np.ndarray, r_q: np.ndarray,
               r_mean: np.ndarray, r_std: np.ndarray, state: dict[str, np.ndarray], prev_score: np.ndarray,
               score: np.ndarray, *, workers: int | None = None) -> None:
    """Plane ``i``'s step (module docstring), in place on ``state`` (``best``, ``best_idx``, ``best_prev``,
    ``best_next``: (H, W); ``best_src``, ``own_val``, ``own_idx``: (S, H, W); all float32, ``best`` and
    ``own_val`` finite, below -1 before the first plane) and ``score`` (this plane's aggregated NCC, (H, W)
    float32). ``warped`` (S, H, W) float32 in [0, 1]: the sources on this plane; ``inside`` (S, H, W) uint8: 1 where a source window lies inside its image; ``r_q`` (H, W)
    int32: the reference, quantised to :func:`levels` of the window (:func:`quantise`); ``r_mean``,
    ``r_std`` (H, W) float32: its window mean and std (+1e-6) on ``r_q / levels``; ``prev_score``: the previous plane's ``score`` (NaN for the first);
    ``k``: sources averaged (1 <= k <= S); ``half``: half the window. The rows are cut into one band per
    worker (``workers``: every core by default), each run on its own thread."""
    _run(False, (warped, _NO_SRCS, _NO_SIZES, _NO_HS, _NO_BOXES), i, k, half, inside, r_q, r_mean, r_std, state,
         prev_score, score, workers)


def plane_step_warp(i: int, k: int, half: int, srcs: np.ndarray, sizes: np.ndarray, hs: np.ndarray,
                    boxes: np.ndarray, inside: np.ndarray, r_q: np.ndarray, r_mean: np.ndarray, r_std: np.ndarray,
                    state: dict[str, np.ndarray], prev_score: np.ndarray, score: np.ndarray, *,
                    workers: int | None = None) -> None:
    """:func:`plane_step` with the warps done in the pass: each band warps the rows its window reaches as
    it slides (each row once per band; a band's first rows are also warped by the band above, 2 x half
    rows per cut), on the band's thread, not OpenCV's. ``srcs`` (S, Hs + 2, Ws + 2) float32: the sources
    padded by :func:`pad_source` to the largest's size; ``sizes`` (S, 2) int64: each one's (height, width);
    ``hs`` (S, 9) float64: this plane's homographies, reference -> source pixels (:func:`warp`); ``boxes``
    (S, 4) int64: ``(x0, y0, x1, y1)``, exclusive ends, the reference pixels each source is warped over (0
    elsewhere: what no inside pixel's window reads). The same result as :func:`plane_step` on the
    :func:`warp` of each source masked to its box, to the bit."""
    _run(True, (_NO_WARPED, srcs, sizes, hs, boxes), i, k, half, inside, r_q, r_mean, r_std, state, prev_score,
         score, workers)


def _run(fused, sources, i, k, half, inside, r_q, r_mean, r_std, state, prev_score, score, workers) -> None:
    h = inside.shape[1]
    n = max(1, min(workers or _WORKERS, h))
    n_lv = levels(2 * half + 1)
    args = (i, k, half, n_lv, fused, *sources, inside, r_q, r_mean, r_std, state["best"], state["best_idx"],
            state["best_prev"], state["best_next"], state["best_src"], state["own_val"], state["own_idx"],
            prev_score, score)
    if n == 1:
        _band(0, h, *args)
        return
    cuts = [b * h // n for b in range(n + 1)]
    pool = _POOL.get(n - 1)
    futures = [pool.submit(_timed_band, cuts[b], cuts[b + 1], *args) for b in range(1, n)]
    _band(cuts[0], cuts[1], *args)
    _POOL.cpu_s += sum(f.result() for f in futures)


def warm_up() -> None:
    """Compile (or load from numba's cache, ``NUMBA_CACHE_DIR``) the kernel on a tiny input, so a daemon's
    first dense frame does not pay for it (both steps and the warp; about 4 s to compile, 0.5 s from the cache). Raises
    ``PermissionError`` where the process may not map executable memory (systemd's
    ``MemoryDenyWriteExecute=yes``, an SELinux ``execmem`` denial): a JIT cannot run there."""
    s, h, w = 2, 4, 5
    f = np.zeros((h, w), np.float32)
    state = {"best": np.full((h, w), -3.0, np.float32), "best_idx": np.full((h, w), -1.0, np.float32),
             "best_prev": f.copy(), "best_next": f.copy(), "best_src": np.zeros((s, h, w), np.float32),
             "own_val": np.full((s, h, w), -2.0, np.float32), "own_idx": np.zeros((s, h, w), np.float32)}
    plane_step(0, 1, 1, np.zeros((s, h, w), np.float32), np.ones((s, h, w), np.uint8), np.zeros((h, w), np.int32),
               f, f + 1.0, state, f.copy(), f.copy())
    srcs = np.stack([pad_source(f)] * s)
    hs = np.tile(np.eye(3).ravel(), (s, 1))
    boxes = np.tile(np.array([0, 0, w, h], np.int64), (s, 1))
    sizes = np.tile(np.array([h, w], np.int64), (s, 1))
    plane_step_warp(0, 1, 1, srcs, sizes, hs, boxes, np.ones((s, h, w), np.uint8), np.zeros((h, w), np.int32),
                    f, f + 1.0, state, f.copy(), f.copy())
    warp(f, np.eye(3), (w, h))
