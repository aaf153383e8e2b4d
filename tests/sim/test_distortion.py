"""Radial lens distortion of the simulator's cameras: the model, the renderer's rays, a distorted site."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from edgeagent.errors import SimError
from edgeagent.sim.render import Intrinsics, Pose, Renderer, distort, fold_radius, look_at, undistort

# -- the model (pure functions) ------------------------------------------------------------------------


def test_distort_hand_case():
    # r^2 = 0.25 for both points: factor 1 + k1 r^2 + k2 r^4 = 1 - 0.025 + 0.000625.
    xy = np.array([[0.5, 0.0], [0.3, 0.4], [0.0, 0.0]])
    np.testing.assert_allclose(distort(xy, (-0.1, 0.0)), [[0.4875, 0.0], [0.2925, 0.39], [0.0, 0.0]], rtol=1e-15)
    np.testing.assert_allclose(distort(xy, (-0.1, 0.01))[1], [0.3 * 0.975625, 0.4 * 0.975625], rtol=1e-15)
    np.testing.assert_allclose(undistort([[0.4875, 0.0]], (-0.1, 0.0)), [[0.5, 0.0]], atol=1e-15)


@pytest.mark.parametrize("k", [(-0.15, 0.0), (-0.2, 0.0), (0.1, 0.0), (-0.1, 0.02), (0.05, -0.01)])
def test_undistort_round_trip_over_the_image(k):
    K = Intrinsics.from_hfov(960, 540, 68.0, *k)
    jj, ii = np.meshgrid(np.linspace(0, K.width, 481), np.linspace(0, K.height, 271))  # corners included
    xd = np.stack([(jj - K.cx) / K.fx, (ii - K.cy) / K.fy], axis=-1)
    xu = undistort(xd, k)
    assert np.abs(distort(xu, k) - xd).max() < 1e-10
    assert np.abs(undistort(distort(xu, k), k) - xu).max() < 1e-10
    # Barrel (k1 < 0): the true direction is farther out than where the pixel sits.
    r_d, r_u = np.hypot(*xd[0, 0]), np.hypot(*xu[0, 0])
    assert (r_u > r_d) == (k[0] < 0)


def test_fold_radius():
    r, rd = fold_radius((-0.15, 0.0))
    assert r == pytest.approx(1 / np.sqrt(0.45)) and rd == pytest.approx(r * 2 / 3)
    assert fold_radius((0.1, 0.0)) == (np.inf, np.inf)
    r, rd = fold_radius((0.05, -0.01))  # d r_d/d r = 1 + 0.15 s - 0.05 s^2 = 0 at s = (0.15 + sqrt(0.2225)) / 0.1
    assert r**2 == pytest.approx((0.15 + np.sqrt(0.2225)) / 0.1)
    assert 1 + 3 * 0.05 * r**2 - 5 * 0.01 * r**4 == pytest.approx(0.0, abs=1e-12)


def test_intrinsics_reject_a_distortion_that_folds_inside_the_image():
    Intrinsics.from_hfov(960, 540, 68.0, k1=-0.2)
    with pytest.raises(ValueError, match="folds back inside the image"):
        Intrinsics.from_hfov(960, 540, 68.0, k1=-0.25)


def test_backproject_and_project_hand_case():
    K = Intrinsics(100, 100, 100.0, 100.0, 50.0, 50.0, k1=-0.1)
    # Undistorted x = 0.5 is distorted to 0.4875: pixel u = 100 * 0.4875 + 50.
    np.testing.assert_allclose(K.backproject(98.75, 50.0, 2.0), [1.0, 0.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(K.project(np.array([1.0, 0.0, 2.0])), [98.75, 50.0], atol=1e-12)
    pin = Intrinsics(100, 100, 100.0, 100.0, 50.0, 50.0)
    np.testing.assert_allclose(pin.backproject(np.array([98.75]), 50.0, 2.0), [[0.975, 0.0, 2.0]], atol=1e-12)
    # Behind the camera, and beyond the fold (where the polynomial maps points back inwards): no pixel.
    assert np.isnan(K.project(np.array([[0.0, 0.0, -1.0], [10.0, 0.0, 1.0]]))).all()


# -- the renderer ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def two_renders():
    """One small crane-like view (320x180) of the seed-0 site, pinhole and with k1 = -0.15."""
    from edgeagent.sim.poses import building_centre
    from edgeagent.sim.scene import build_site
    from edgeagent.sim.textures import TextureBank

    rend = Renderer(build_site(0), 0, TextureBank(0), np.array([0.3, -0.4, 0.8]), shadows=False)
    centre = np.array([24 + 16 * np.cos(np.radians(142)), -20 + 16 * np.sin(np.radians(142)), 30.2])
    pose = Pose.from_centre(look_at(centre, building_centre()), centre)
    k_pin = Intrinsics.from_hfov(320, 180, 68.0)
    k_dist = Intrinsics.from_hfov(320, 180, 68.0, k1=-0.15)
    return rend, pose, (k_pin, rend.render(k_pin, pose)), (k_dist, rend.render(k_dist, pose))


def _world_points(K: Intrinsics, pose: Pose, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ii, jj = np.nonzero(depth > 0)
    xc = K.backproject(jj + 0.5, ii + 0.5, depth[ii, jj].astype(np.float64))
    return (xc - pose.t) @ pose.R, np.stack([ii, jj], 1)


def test_back_projected_distorted_depth_lands_on_the_scene(two_renders):
    rend, pose, _, (k_dist, res) = two_renders
    xw, _ = _world_points(k_dist, pose, res.depth)
    assert len(xw) == k_dist.width * k_dist.height  # the crane view sees no sky
    # A ray from the centre towards each point hits the scene exactly there (t = 1 along centre -> point).
    c = pose.centre
    t, _, _ = rend.cast(np.broadcast_to(c, xw.shape).astype(np.float32), (xw - c).astype(np.float32))
    miss_m = np.abs(t - 1.0) * np.linalg.norm(xw - c, axis=1)
    assert np.quantile(miss_m, 0.99) < 1e-3 and np.median(miss_m) < 2e-4


def test_the_distorted_image_is_the_pinhole_one_through_distort(two_renders):
    _, pose, (k_pin, pin), (k_dist, dist) = two_renders
    xw, ij = _world_points(k_dist, pose, dist.depth)
    # The same world points in the pinhole render: its (fractional) pixel and its depth there. On a plane
    # 1/z is affine in pixel coordinates, so bilinear interpolation of 1/z is exact where the four
    # neighbours lie on one plane (same box, zero second difference).
    uv = k_pin.project(xw @ pose.R.T + pose.t) - 0.5
    j0, i0 = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    ok = (j0 >= 0) & (i0 >= 0) & (j0 < k_pin.width - 1) & (i0 < k_pin.height - 1)
    uv, j0, i0, xw, ij = uv[ok], j0[ok], i0[ok], xw[ok], ij[ok]
    assert ok.mean() > 0.85  # barrel: the distorted view sees beyond the pinhole's borders
    inv = 1.0 / pin.depth.astype(np.float64)
    a, b, c_, d = inv[i0, j0], inv[i0, j0 + 1], inv[i0 + 1, j0], inv[i0 + 1, j0 + 1]
    box = pin.box
    plane = (np.abs(a + d - b - c_) < 1e-7) & (box[i0, j0] == box[i0, j0 + 1]) & (box[i0, j0] == box[i0 + 1, j0])
    plane &= box[i0, j0] == box[i0 + 1, j0 + 1]
    assert plane.mean() > 0.8
    fu, fv = uv[:, 0] - j0, uv[:, 1] - i0
    z_pin = 1.0 / ((a * (1 - fu) + b * fu) * (1 - fv) + (c_ * (1 - fu) + d * fu) * fv)
    x_pin = k_pin.backproject(uv[:, 0] + 0.5, uv[:, 1] + 0.5, z_pin)
    x_dist = xw @ pose.R.T + pose.t
    err = np.linalg.norm(x_pin - x_dist, axis=1)[plane]
    assert np.quantile(err, 0.99) < 1e-3, np.quantile(err, [0.5, 0.99])
    # ... and the pixel mapping is distort(): pinhole pixel -> normalised -> distorted -> the distorted pixel.
    xn = (uv + 0.5 - [k_pin.cx, k_pin.cy]) / [k_pin.fx, k_pin.fy]
    mapped = distort(xn, k_dist.dist) * [k_dist.fx, k_dist.fy] + [k_dist.cx, k_dist.cy] - 0.5
    np.testing.assert_allclose(mapped[plane], ij[plane][:, ::-1], atol=1e-3)
    # A straight line is curved: at the corners the pinhole and distorted images differ by many pixels.
    assert np.abs(uv - ij[:, ::-1]).max() > 10, np.abs(uv - ij[:, ::-1]).max()
    # Depth stays z-depth along the camera axis: the image centre is the same in both.
    assert dist.depth[90, 160] == pytest.approx(pin.depth[90, 160], abs=1e-4)


# -- a distorted site ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sim_distorted(tmp_path_factory) -> Path:
    from edgeagent.sim import generate

    return generate(tmp_path_factory.mktemp("sim_dist") / "site", "tiny", seed=0, progress=False, distortion=-0.1)


def test_distorted_site_records_the_camera_model(sim_distorted: Path):
    from edgeagent.sim.colmap_text import read_model

    meta = json.loads((sim_distorted / "sim.json").read_text())
    cam = meta["cameras"][0]
    assert cam["model"] == "SIMPLE_RADIAL" and cam["params"][3] == -0.1
    assert cam["distortion"] == {"k1": -0.1, "k2": 0.0}
    assert meta["survey"]["model"] == "PINHOLE"
    k = read_model(sim_distorted / cam["gt_dir"])[0][1]
    f, cx, cy, k1 = cam["params"]
    assert (k.fx, k.fy, k.cx, k.cy, k.k1, k.k2) == pytest.approx((f, f, cx, cy, k1, 0.0), rel=1e-9)
    assert (sim_distorted / cam["gt_dir"] / "cameras.txt").read_text().splitlines()[-1].split()[1] == "SIMPLE_RADIAL"


@pytest.fixture(scope="module")
def distorted_cloud(sim_distorted: Path):
    from scipy.spatial import cKDTree

    from edgeagent.sim.cloud import read_ply

    pts, nrm, _ = read_ply(sim_distorted / "gt" / "cloud_0.ply")
    pts, nrm = pts.astype(np.float64), nrm.astype(np.float64)

    def plane_distance(xw: np.ndarray) -> np.ndarray:
        """Point-to-plane distance (m) to the GT cloud of site-frame points inside the hoarding."""
        xw = xw[(np.abs(xw[:, 0]) <= 40) & (np.abs(xw[:, 1]) <= 30)]
        assert len(xw) > 1000
        _, j = tree.query(xw)
        return np.abs(np.sum((xw - pts[j]) * nrm[j], axis=1))

    tree = cKDTree(pts)
    return plane_distance


def test_distorted_site_depth_back_projects_onto_the_gt_cloud(sim_distorted: Path, distorted_cloud):
    from edgeagent.sim.colmap_text import read_model

    cam = json.loads((sim_distorted / "sim.json").read_text())["cameras"][0]
    cams, images = read_model(sim_distorted / cam["gt_dir"])
    for im in (images[0], images[-1]):
        k = cams[im.camera_id]
        depth = np.load(sim_distorted / cam["gt_dir"] / "depth" / f"{Path(im.name).stem}.npy")
        xw, _ = _world_points(k, im.pose, depth)
        # As on a pinhole site (tests/sim/test_ground_truth.py); the pinhole part alone is off by decimetres.
        assert np.quantile(distorted_cloud(xw), 0.99) < 0.02
        pin = Intrinsics(k.width, k.height, k.fx, k.fy, k.cx, k.cy)
        assert np.quantile(distorted_cloud(_world_points(pin, im.pose, depth)[0]), 0.9) > 0.1


def test_distorted_site_pointmap_truth_lies_on_the_gt_surface(sim_distorted: Path, distorted_cloud):
    import cv2

    from edgeagent.sim import SimulatedPointmap

    cam = json.loads((sim_distorted / "sim.json").read_text())["cameras"][0]
    model = SimulatedPointmap(sim_distorted)
    frame = cv2.cvtColor(cv2.imread(str(sim_distorted / cam["frames_dir"] / "000000.png")), cv2.COLOR_BGR2RGB)
    survey = cv2.cvtColor(cv2.imread(str(sim_distorted / "survey" / "images" / "orbit30_000.jpg")), cv2.COLOR_BGR2RGB)
    _, truth = model.infer_with_truth(frame, survey, survey_name="orbit30_000.jpg")
    assert truth.frame_camera.k1 == -0.1 and truth.survey_camera.k1 == 0.0
    cfw = truth.frame_cam_from_world
    plane = distorted_cloud((truth.gt_frame[truth.valid_frame].astype(np.float64) - cfw[:, 3]) @ cfw[:, :3])
    # The network pixels' nearest-GT-pixel depth at the exact ray: off by at most half a pixel's depth
    # change on oblique surfaces, as on a pinhole site; an un-undistorted ray would be off by decimetres.
    assert np.quantile(plane, 0.9) < 0.02, np.quantile(plane, [0.5, 0.9, 0.99])


def test_generate_rejects_a_folding_distortion(tmp_path: Path):
    from edgeagent.sim import generate

    with pytest.raises(SimError, match="distortion -0.3: .*folds back"):
        generate(tmp_path / "site", "tiny", distortion=-0.3, progress=False)
    assert not (tmp_path / "site").exists()


def test_cli_distortion_flag_is_checked_before_rendering(tmp_path: Path, capsys):
    from edgeagent.cli import main

    rc = main(["sim", "generate", "--out", str(tmp_path / "site"), "--preset", "tiny", "--distortion", "-0.3"])
    assert rc != 0
    assert "distortion -0.3" in capsys.readouterr().err
    assert not (tmp_path / "site").exists()
