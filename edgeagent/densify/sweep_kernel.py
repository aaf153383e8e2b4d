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

:func:`far_side` is the edge rule's pass after the sweep (``planesweep``'s ``edge_rule = "colour"``): per pixel of
the edge band, the mean colours of the farther and of the same-surface pixels around it.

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

__all__ = ["far_side", "helper_cpu_s", "levels", "plane_step", "quantise", "warm_up"]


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


@numba.njit(**_JIT)
def _band(r0, r1, i, k, half, lv_int, warped, inside, r_q, r_mean, r_std,
          best, best_idx, best_prev, best_next, best_src, own_val, own_idx, score_prev, score):
    """Rows ``r0 .. r1 - 1`` of plane ``i``'s step (see :func:`plane_step`)."""
    n_src, h, w = warped.shape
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
    qs = np.empty(w, np.int32)
    ncc = np.empty((n_src, w), np.float32)
    t1 = np.empty(w, np.float32)
    t2 = np.empty(w, np.float32)
    improved = np.empty(w, np.uint8)
    top = np.empty(n_src, np.float32)
    lv = np.float32(lv_int)  # a warped sample in [0, 1] -> its quantised value
    half_step = np.float32(0.5)
    for j in range(n_src):
        cj0, cj1, cj2 = c0[j], c1[j], c2[j]
        for dr in range(-half, half + 1):
            rr = _reflect(r0 + dr, h)
            ws, rs = warped[j, rr], r_q[rr]
            for x in range(w):
                sv = np.int32(ws[x] * lv + half_step)
                cj0[x] += sv
                cj1[x] += sv * sv
                cj2[x] += sv * rs[x]
    for r in range(r0, r1):
        if r > r0:  # slide the column sums down one row
            ra, rs_ = _reflect(r + half, h), _reflect(r - half - 1, h)
            ima, ims = r_q[ra], r_q[rs_]
            for j in range(n_src):
                wa, ws = warped[j, ra], warped[j, rs_]
                cj0, cj1, cj2 = c0[j], c1[j], c2[j]
                for x in range(w):
                    qa[x] = np.int32(wa[x] * lv + half_step)
                    qs[x] = np.int32(ws[x] * lv + half_step)
                for x in range(w):
                    sa, ss = qa[x], qs[x]
                    cj0[x] += sa - ss
                    cj1[x] += sa * sa - ss * ss
                    cj2[x] += sa * ima[x] - ss * ims[x]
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


@numba.njit(**_JIT)
def _far_side(inv, cand, colour, radius, jump, out):
    h, w = inv.shape
    nc = colour.shape[2]
    near_sum = np.empty(nc, np.float32)
    far_sum = np.empty(nc, np.float32)
    for y in range(h):
        for x in range(w):
            if not cand[y, x]:
                continue
            ip = inv[y, x]
            near_sum[:] = 0.0
            far_sum[:] = 0.0
            n_near = 0
            n_far = 0
            for yy in range(max(0, y - radius), min(h, y + radius + 1)):
                for xx in range(max(0, x - radius), min(w, x + radius + 1)):
                    iq = inv[yy, xx]
                    if (yy == y and xx == x) or not iq < np.inf:  # itself, or a small hole (no vote)
                        continue
                    if ip - iq > jump:  # farther (0: a hole of the far side)
                        n_far += 1
                        for c in range(nc):
                            far_sum[c] += colour[yy, xx, c]
                    elif iq > 0.0 and abs(iq - ip) <= jump:  # the same surface
                        n_near += 1
                        for c in range(nc):
                            near_sum[c] += colour[yy, xx, c]
            if n_far == 0:
                continue
            d_far = 0.0
            d_near = 0.0
            for c in range(nc):
                a = colour[y, x, c] - far_sum[c] / n_far
                d_far += a * a
                if n_near > 0:
                    b = colour[y, x, c] - near_sum[c] / n_near
                    d_near += b * b
            out[y, x] = n_near == 0 or d_far < d_near


def far_side(inv: np.ndarray, candidates: np.ndarray, colour: np.ndarray, radius: int, jump: float) -> np.ndarray:
    """Which ``candidates`` (H, W) bool look like the far side of their edge: a pixel whose colour
    (``colour``: (H, W, C) float32) is nearer the mean colour of the pixels within ``radius`` (a square) that
    are farther than it by more than ``jump`` in inverse depth (``inv``: (H, W) float32, 1/m; 0 for a hole
    counted as far, inf for one that casts no vote) than the mean colour of those on its own surface
    (within ``jump``), or that has no pixel of its own surface there. Candidates with nothing farther
    around are not."""
    out = np.zeros(inv.shape, np.bool_)
    _far_side(np.ascontiguousarray(inv, np.float32), np.ascontiguousarray(candidates, np.bool_),
              np.ascontiguousarray(colour, np.float32), int(radius), np.float32(jump), out)
    return out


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
    h = warped.shape[1]
    n = max(1, min(workers or _WORKERS, h))
    n_lv = levels(2 * half + 1)
    args = (i, k, half, n_lv, warped, inside, r_q, r_mean, r_std, state["best"], state["best_idx"], state["best_prev"],
            state["best_next"], state["best_src"], state["own_val"], state["own_idx"], prev_score, score)
    if n == 1:
        _band(0, h, *args)
        return
    cuts = [b * h // n for b in range(n + 1)]
    pool = _POOL.get(n - 1)
    futures = [pool.submit(_timed_band, cuts[b], cuts[b + 1], *args) for b in range(1, n)]
    _band(cuts[0], cuts[1], *args)
    _POOL.cpu_s += sum(f.result() for f in futures)


def warm_up() -> None:
    """Compile (or load from numba's cache, ``NUMBA_CACHE_DIR``) the kernels on a tiny input, so a daemon's
    first dense frame does not pay for it (about 4 s to compile, 0.5 s from the cache). Raises
    ``PermissionError`` where the process may not map executable memory (systemd's
    ``MemoryDenyWriteExecute=yes``, an SELinux ``execmem`` denial): a JIT cannot run there."""
    s, h, w = 2, 4, 5
    f = np.zeros((h, w), np.float32)
    state = {"best": np.full((h, w), -3.0, np.float32), "best_idx": np.full((h, w), -1.0, np.float32),
             "best_prev": f.copy(), "best_next": f.copy(), "best_src": np.zeros((s, h, w), np.float32),
             "own_val": np.full((s, h, w), -2.0, np.float32), "own_idx": np.zeros((s, h, w), np.float32)}
    plane_step(0, 1, 1, np.zeros((s, h, w), np.float32), np.ones((s, h, w), np.uint8), np.zeros((h, w), np.int32),
               f, f + 1.0, state, f.copy(), f.copy())
    far_side(f + 1.0, np.ones((h, w), np.bool_), np.zeros((h, w, 3), np.float32), 1, 0.1)
