"""The per-pair fast paths pinned to plain reference implementations on random data (same output).

The voxel means, the cloud from a pointmap and the reciprocal nearest-neighbour matching are written for
speed (one packed sort, np.take gathers, reverse queries only where the reciprocity test reads them);
each is compared here with the obvious loop or brute force it replaces.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from edgeagent import cloudops
from edgeagent.cloudops import crop_aoi, sight_points, voxel_downsample
from edgeagent.pointmap.base import ImageMapping, PairPointmaps
from edgeagent.pointmap.matching import confident_pixels, mutual_nn_matches
from edgeagent.registration.common import network_colours, pointmap_cloud, pointmap_cloud_and_sight


def voxel_means_reference(xyz: np.ndarray, rgb: np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Per voxel of the site grid (``floor(p / voxel_m)``, ascending index): a float64 sum of its points as
    given (float32 or float64) in input order / count, rounded to float32 (colours: to the nearest
    integer, clipped to 0-255)."""
    xyz = np.asarray(xyz)
    rgb = np.asarray(rgb).reshape(-1, 3)
    cell = np.floor(xyz.astype(np.float64) / voxel_m).astype(np.int64)
    cell -= cell.min(axis=0)
    dims = cell.max(axis=0) + 1
    groups: dict[int, list[int]] = {}
    for i, (a, b, c) in enumerate(cell.tolist()):
        groups.setdefault((a * int(dims[1]) + b) * int(dims[2]) + c, []).append(i)
    out_xyz, out_rgb = [], []
    for k in sorted(groups):
        acc = [0.0] * 6
        for i in groups[k]:
            for c in range(6):
                acc[c] += float(xyz[i, c]) if c < 3 else float(rgb[i, c - 3])
        mean = [a / len(groups[k]) for a in acc]
        out_xyz.append(mean[:3])
        out_rgb.append(mean[3:])
    return (np.array(out_xyz, np.float64).astype(np.float32),
            np.clip(np.rint(np.array(out_rgb, np.float64)), 0, 255).astype(np.uint8))


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("voxel_m", [0.05, 0.3, 2.0])
def test_voxel_downsample_equals_the_per_voxel_loop(seed, voxel_m):
    # Clustered points (some voxels with one point, some with many), site-like coordinates (tens of m).
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-40, 60, (300, 3))
    xyz = (centres[rng.integers(0, 300, 4000)] + rng.normal(0, 0.2, (4000, 3))).astype(np.float32)
    rgb = rng.integers(0, 256, (4000, 3)).astype(np.uint8)
    v, c = voxel_downsample(xyz, rgb, voxel_m)
    rv, rc = voxel_means_reference(xyz, rgb, voxel_m)
    assert v.dtype == np.float32 and c.dtype == np.uint8
    assert 1 < len(v) < len(xyz)
    np.testing.assert_array_equal(v, rv)
    np.testing.assert_array_equal(c, rc)


def test_voxel_downsample_float_colours_and_float64_points_as_the_loop():
    rng = np.random.default_rng(7)
    xyz = rng.uniform(0, 3, (500, 3))  # float64 in, float32 out
    rgb = rng.uniform(0, 255, (500, 3))
    v, c = voxel_downsample(xyz, rgb, 0.5)
    rv, rc = voxel_means_reference(xyz, rgb, 0.5)
    np.testing.assert_array_equal(v, rv)
    np.testing.assert_array_equal(c, rc)


@pytest.mark.parametrize("far", [5e3, 3e5])
def test_voxel_downsample_huge_extent_takes_the_lexicographic_sort_and_agrees(far):
    # An extent whose voxel count leaves no room for the packed row bits (5 km at 1 cm), or overflows an
    # int64 voxel index (300 km): the lexicographic branch, same result.
    rng = np.random.default_rng(3)
    xyz = np.concatenate([rng.uniform(0, 0.05, (300, 3)), [[far, far, far]]]).astype(np.float32)
    rgb = rng.integers(0, 256, (301, 3)).astype(np.uint8)
    _, dims = cloudops.voxel_cells(xyz, 0.01)
    assert dims[0] * dims[1] * dims[2] > 1 << 53
    v, c = voxel_downsample(xyz, rgb, 0.01)
    assert 1 < len(v) < 301
    assert v[-1].tolist() == [far] * 3  # the far voxel is last
    if far < 1e5:  # the reference's int64 index would overflow beyond
        rv, rc = voxel_means_reference(xyz, rgb, 0.01)
        np.testing.assert_array_equal(v, rv)
        np.testing.assert_array_equal(c, rc)


def _cloud_reference(pts, conf, thr, frame_rgb, frame_map, transform, aoi, voxel_m, keep=None):
    """pointmap_cloud written with boolean masks and a matrix product, before the voxel step."""
    mask = (conf > thr) & np.isfinite(pts).all(axis=-1)
    if keep is not None:
        mask &= keep
    p = pts[mask].astype(np.float32)
    xyz = cv2.transform(p.reshape(-1, 1, 3), np.asarray(transform[:3], np.float64)).reshape(-1, 3)
    inside = crop_aoi(xyz, aoi)
    rgb = network_colours(frame_rgb, frame_map)[mask][inside]
    return voxel_means_reference(xyz[inside], rgb, voxel_m)


@pytest.mark.parametrize("seed", range(3))
def test_pointmap_cloud_equals_the_masked_reference(seed):
    rng = np.random.default_rng(seed)
    h, w = 24, 32
    pts = rng.uniform(-5, 5, (h, w, 3)).astype(np.float32)
    pts[..., 2] += 20
    pts[rng.random((h, w)) < 0.05] = np.nan
    conf = rng.uniform(1, 6, (h, w)).astype(np.float32)
    keep = rng.random((h, w)) < 0.9
    m = ImageMapping(orig_w=80, orig_h=48, net_w=w, net_h=h, scale=0.5, crop_x=4, crop_y=0)
    frame = rng.integers(0, 256, (48, 80, 3)).astype(np.uint8)
    t = np.eye(4)
    t[:3, :3] = cv2.Rodrigues(rng.normal(0, 1, 3))[0] * 1.7
    t[:3, 3] = rng.normal(0, 10, 3)
    # An area of interest that cuts the cloud (about a third of it outside).
    c = cv2.transform(np.nan_to_num(pts).reshape(-1, 1, 3), t[:3]).reshape(-1, 3)
    lo, hi = np.percentile(c[:, :2], [20, 100], axis=0)
    aoi = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
    xyz, rgb = pointmap_cloud(pts, conf, 3.0, frame, m, t, aoi=aoi, voxel_m=0.5, keep=keep)
    rx, rc = _cloud_reference(pts, conf, 3.0, frame, m, t, aoi, 0.5, keep)
    assert 10 < len(xyz) < (conf > 3.0).sum()
    np.testing.assert_array_equal(xyz, rx)
    np.testing.assert_array_equal(rgb, rc)
    # The same cloud with its sight points: the confident kept points the AOI crop left out.
    xyz2, rgb2, sight = pointmap_cloud_and_sight(pts, conf, 3.0, frame, m, t, aoi=aoi, voxel_m=0.5, keep=keep,
                                                 sight_max_points=10_000)
    np.testing.assert_array_equal(xyz2, xyz)
    np.testing.assert_array_equal(rgb2, rgb)
    sel = (conf > 3.0) & keep & np.isfinite(pts).all(axis=-1)
    every = cv2.transform(pts[sel].reshape(-1, 1, 3), t[:3]).reshape(-1, 3)
    out = ~crop_aoi(every, aoi)
    assert out.sum() > 10 and len(sight) > 10
    np.testing.assert_array_equal(sight, sight_points(every, out, 0.5, 10_000))


def _mutual_nn_reference(pm: PairPointmaps, thr: float, max_points, seed: int):
    """Brute force: every distance between the two views' confident (subsampled) points, argmin both ways."""
    rng = np.random.default_rng(seed)
    i1 = confident_pixels(pm.conf_frame, thr, max_points, rng)
    i2 = confident_pixels(pm.conf_survey, thr, max_points, rng)
    p1 = pm.pts_frame.reshape(-1, 3)[i1].astype(np.float64)
    p2 = pm.pts_survey.reshape(-1, 3)[i2].astype(np.float64)
    d = ((p1[:, None, :] - p2[None, :, :]) ** 2).sum(-1)
    nn12, nn21 = d.argmin(1), d.argmin(0)
    a = [k for k in range(len(p1)) if nn21[nn12[k]] == k]
    w = pm.pts_frame.shape[1]
    uv1 = np.array([[f % w, f // w] for f in i1[a]], np.float64).reshape(-1, 2)
    uv2 = np.array([[f % w, f // w] for f in i2[nn12[a]]], np.float64).reshape(-1, 2)
    return uv1, uv2


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("max_points", [None, 400])
def test_mutual_nn_matches_equal_brute_force(seed, max_points):
    # View 2 a coarser, noisier copy of view 1 (many view-1 points share one nearest view-2 point, as on a
    # frame/survey pair), plus random points and low-confidence pixels on both sides.
    rng = np.random.default_rng(seed)
    h, w = 30, 40
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    z = 10 + np.sin(uu / 6) + 0.05 * vv
    p1 = np.stack([(uu - w / 2) * z / 30, (vv - h / 2) * z / 30, z], -1)
    p2 = np.round(p1 * 2) / 2 + rng.normal(0, 0.05, p1.shape)
    p2[rng.random((h, w)) < 0.1] = rng.uniform(-10, 20, (1, 3))
    c1 = rng.uniform(1, 5, (h, w)).astype(np.float32)
    c2 = rng.uniform(1, 5, (h, w)).astype(np.float32)
    m = ImageMapping(orig_w=w, orig_h=h, net_w=w, net_h=h, scale=1.0)
    pm = PairPointmaps(p1.astype(np.float32), p2.astype(np.float32), c1, c2, m, m, "test")
    uv1, uv2 = mutual_nn_matches(pm, 2.0, max_points=max_points, seed=seed)
    r1, r2 = _mutual_nn_reference(pm, 2.0, max_points, seed)
    assert len(r1) > 50
    np.testing.assert_array_equal(uv1, r1)
    np.testing.assert_array_equal(uv2, r2)


def test_row_norms_equal_numpy_norm_bit_for_bit():
    from edgeagent.registration.dfm_ransac import _row_norms

    rng = np.random.default_rng(5)
    for n in (1, 7, 1000, 20000):
        d = rng.normal(0, 30, (n, 3)) * rng.uniform(1e-3, 1e3, (n, 1))
        np.testing.assert_array_equal(_row_norms(d), np.linalg.norm(d, axis=1))


def test_cloud_colours_from_the_network_image_equal_a_fresh_resize():
    # The pair's frame_net_rgb (the network's input, from preprocessing) gives the colours a resize of
    # the original frame gives: the same pixels, without the second resize. A wrong shape is not used.
    from edgeagent.pointmap.preprocess import preprocess_pair_images

    rng = np.random.default_rng(11)
    frame = cv2.GaussianBlur(rng.integers(0, 256, (270, 480, 3)).astype(np.uint8), (5, 5), 0)
    survey = rng.integers(0, 256, (300, 400, 3)).astype(np.uint8)
    _, _, m, _, net = preprocess_pair_images(frame, survey, 128, (64, 96))
    np.testing.assert_array_equal(net, network_colours(frame, m))
    h, w = m.net_h, m.net_w
    pts = np.concatenate([rng.uniform(-5, 5, (h, w, 2)), rng.uniform(10, 20, (h, w, 1))], -1).astype(np.float32)
    conf = rng.uniform(1, 6, (h, w)).astype(np.float32)
    base = pointmap_cloud(pts, conf, 3.0, frame, m, np.eye(4), voxel_m=0.2)
    for given in (net, net[:-1]):
        out = pointmap_cloud(pts, conf, 3.0, frame, m, np.eye(4), voxel_m=0.2, net_rgb=given)
        np.testing.assert_array_equal(out[0], base[0])
        np.testing.assert_array_equal(out[1], base[1])
    grey = pointmap_cloud(pts, conf, 3.0, None, m, np.eye(4), voxel_m=0.2, net_rgb=net)[1]
    assert (grey == 128).all()  # no frame: grey, as before
