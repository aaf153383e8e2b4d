"""Ground-truth consistency: depth maps, cameras and the dense cloud agree (within 2 cm)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from edgeagent.sim.cloud import read_ply
from edgeagent.sim.colmap_text import read_model


@pytest.fixture(scope="module")
def cloud(sim_tiny: Path):
    pts, nrm, rgb = read_ply(sim_tiny / "gt" / "cloud_0.ply")
    return pts.astype(np.float64), nrm.astype(np.float64), rgb, cKDTree(pts)


def _views(sim_tiny: Path):
    """(K, pose, depth) of the first crane frame and two survey images (one orbit, one nadir)."""
    meta = json.loads((sim_tiny / "sim.json").read_text())
    cam = meta["cameras"][0]
    cams, images = read_model(sim_tiny / cam["gt_dir"])
    out = [(cams[1], images[0], np.load(sim_tiny / cam["gt_dir"] / "depth" / f"{Path(images[0].name).stem}.npy"))]
    scams, simages = read_model(sim_tiny / "survey" / "gt")
    for im in (simages[0], simages[-1]):
        out.append((scams[1], im, np.load(sim_tiny / "survey" / "gt" / "depth" / f"{Path(im.name).stem}.npy")))
    return out


def _backproject(K, im, depth, n: int, seed: int = 0) -> np.ndarray:
    """Site-frame points of ``n`` random hit pixels of a GT depth map."""
    h, w = depth.shape
    assert (w, h) == (K.width, K.height)
    rng = np.random.default_rng(seed)
    iy, ix = rng.integers(0, h, n), rng.integers(0, w, n)
    d = depth[iy, ix].astype(np.float64)
    keep = d > 0
    iy, ix, d = iy[keep], ix[keep], d[keep]
    xc = K.backproject(ix + 0.5, iy + 0.5, d)
    return (xc - im.pose.t) @ im.pose.R  # R^T (x - t)


def test_cloud_is_dense_and_coloured(sim_tiny: Path, cloud):
    pts, nrm, rgb, tree = cloud
    meta = json.loads((sim_tiny / "sim.json").read_text())
    spacing = meta["stages"][0]["spacing_m"]
    assert len(pts) == meta["stages"][0]["points"]
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-5)
    assert rgb.std() > 10
    # At least one point per 2 cm^2: count ground samples in 2 m x 2 m cells; fully covered cells have
    # 200 cm x 200 cm / 2 cm^2 = 20000 points or more.
    ground = np.nonzero((pts[:, 2] == 0.0) & (nrm[:, 2] > 0.5))[0]
    cell = np.floor(pts[ground, :2] / 2.0).astype(np.int64)
    keys, inverse, counts = np.unique(cell, axis=0, return_inverse=True, return_counts=True)
    assert counts.max() >= 200.0 * 200.0 / 2.0
    patch = ground[inverse.ravel() == np.argmax(counts)]
    # ... on a regular grid: every sample's nearest neighbour is one grid step away.
    d, _ = cKDTree(pts[patch]).query(pts[patch], k=2)
    assert d[:, 1].max() <= spacing + 1e-4


@pytest.mark.parametrize("which", [0, 1, 2], ids=["crane-frame", "survey-orbit", "survey-nadir"])
def test_back_projected_depth_lands_on_the_cloud(sim_tiny: Path, cloud, which):
    pts, nrm, _, tree = cloud
    meta = json.loads((sim_tiny / "sim.json").read_text())
    spacing = meta["stages"][0]["spacing_m"]
    xw = _backproject(*_views(sim_tiny)[which], 4000)
    # Inside the sampled area only (the cloud covers the site, not the fields beyond the hoarding).
    inside = (np.abs(xw[:, 0]) <= 40) & (np.abs(xw[:, 1]) <= 30)
    xw = xw[inside]
    assert len(xw) > 1000
    dist, j = tree.query(xw)
    if which > 0:
        # The cloud covers what the crane cameras see; a survey view sees more. Compare where it overlaps
        # (pixels a few grid steps from a sample: an edge of the covered area is no error of the cloud).
        covered = dist < 3 * spacing
        assert covered.mean() > 0.2
        xw, dist, j = xw[covered], dist[covered], j[covered]
    plane = np.abs(np.sum((xw - pts[j]) * nrm[j], axis=1))
    # Every back-projected pixel is within 2 cm of the cloud's surface, and near a sample of it.
    assert np.quantile(plane, 0.99) < 0.02
    assert np.median(dist) < spacing
    assert np.quantile(dist, 0.99) < 1.5 * spacing


def test_cloud_covers_every_crane_frame(sim_tiny: Path, cloud):
    """Whatever a crane camera sees inside the site has cloud samples next to it, in every frame."""
    pts, _, _, tree = cloud
    meta = json.loads((sim_tiny / "sim.json").read_text())
    spacing = meta["stages"][0]["spacing_m"]
    cam = meta["cameras"][0]
    cams, images = read_model(sim_tiny / cam["gt_dir"])
    for im in images:
        depth = np.load(sim_tiny / cam["gt_dir"] / "depth" / f"{Path(im.name).stem}.npy")
        xw = _backproject(cams[1], im, depth, 3000, seed=im.image_id)
        xw = xw[(np.abs(xw[:, 0]) <= 40) & (np.abs(xw[:, 1]) <= 30)]
        dist, _ = tree.query(xw)
        assert dist.max() < 1.5 * spacing, im.name


def test_cloud_projected_into_a_frame_agrees_with_its_depth(sim_tiny: Path, cloud):
    pts, _, _, _ = cloud
    K, im, depth = _views(sim_tiny)[0]
    xc = pts @ im.pose.R.T + im.pose.t
    z = xc[:, 2]
    front = z > 0.5
    u, v = K.project(xc[front]).T
    zf = z[front]
    ix, iy = np.floor(u).astype(int), np.floor(v).astype(int)
    ok = (ix >= 1) & (iy >= 1) & (ix < K.width - 1) & (iy < K.height - 1)
    ix, iy, zf, u, v = ix[ok], iy[ok], zf[ok], u[ok], v[ok]
    assert len(zf) > 10000
    d = depth[iy, ix].astype(np.float64)
    # Visible cloud points (not behind something): the depth map sees them at their depth.
    visible = np.abs(d - zf) < 0.02
    assert visible.mean() > 0.3
    # No cloud point floats in front of the rendered surface, beyond depth-edge pixels.
    in_front = zf < d - 0.05
    edge = cv2.dilate((cv2.Laplacian(np.log(np.maximum(depth, 1e-3)), cv2.CV_32F) ** 2 > 1e-4).astype(np.uint8),
                      np.ones((3, 3), np.uint8))[iy, ix].astype(bool)  # fmt: skip
    assert (in_front & ~edge).mean() < 0.002
