"""End to end in a real CRS: ground control surveyed in ETRS89 / UTM 32N (EPSG:25832) -> `survey build --crs`
-> bundle (WKT + float64 origin) -> clouds in the database -> LAS whose CRS reads back as EPSG:25832 and
whose points are the simulator's truth in that CRS."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from edgeagent.config import CameraConfig, load_config
from edgeagent.export import export_site_cloud
from edgeagent.geometry import apply_transform, sim3_matrix, umeyama
from edgeagent.registration.result import RegistrationResult
from edgeagent.store import Store
from edgeagent.survey.bundle import ReferenceBundle
from edgeagent.survey.georef import read_centres_csv
from tests.tui.sample_db import write_config

laspy = pytest.importorskip("laspy")

#: Where the simulated site sits in EPSG:25832 (a site near Stuttgart): sim metres + this = ETRS89 / UTM 32N.
OFFSET = np.array([512345.678, 5403210.987, 245.25])


class _Truth:
    """The simulator's survey: GT poses, intrinsics and depth maps (site frame, metres)."""

    def __init__(self, site: Path):
        import pycolmap

        meta = json.loads((site / "sim.json").read_text())["survey"]
        self.rec = pycolmap.Reconstruction(str(site / meta["gt_dir"]))
        fx, fy, cx, cy = meta["params"]
        self.K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
        self.w, self.h = meta["width"], meta["height"]
        self.images = {im.name: im for im in self.rec.images.values()}
        self.depth = {n: np.load(site / meta["gt_dir"] / "depth" / f"{Path(n).stem}.npy") for n in self.images}

    def pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        m = np.asarray(self.images[name].cam_from_world().matrix())
        return m[:, :3], m[:, 3]

    def surface(self, name: str, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Site points seen at integer pixels (u, v) of survey image ``name`` (pixel-centre convention)."""
        z = self.depth[name][v, u].astype(np.float64)
        x = np.stack([(u + 0.5 - self.K[0, 2]) / self.K[0, 0] * z, (v + 0.5 - self.K[1, 2]) / self.K[1, 1] * z, z], axis=1)
        r, t = self.pose(name)
        return (x - t) @ r

    def observe(self, p: np.ndarray) -> list[tuple[str, float, float]]:
        """(image, u, v) of site point ``p`` in every survey image that sees it (depth test)."""
        out = []
        for n in sorted(self.images):
            r, t = self.pose(n)
            x = r @ p + t
            if x[2] <= 0:
                continue
            uc, vc = self.K[0, 0] * x[0] / x[2] + self.K[0, 2], self.K[1, 1] * x[1] / x[2] + self.K[1, 2]
            iu, iv = int(np.floor(uc)), int(np.floor(vc))
            if not (2 <= iu < self.w - 2 and 2 <= iv < self.h - 2):
                continue
            if abs(self.depth[n][iv, iu] - x[2]) < 0.01 * x[2]:
                out.append((n, uc - 0.5, vc - 0.5))
        return out


def _gcps(truth: _Truth, k: int, seed: int) -> tuple[dict[str, np.ndarray], list[tuple[str, str, float, float]]]:
    """``k`` ground control points on the true surface, spread over the site, each seen in >= 4 images."""
    rng = np.random.default_rng(seed)
    nadir = sorted(n for n in truth.images if "nadir" in n) or sorted(truth.images)
    pos, obs = {}, []
    tries = 0
    while len(pos) < k and tries < 2000:
        tries += 1
        n = nadir[tries % len(nadir)]
        u, v = rng.integers(40, truth.w - 40), rng.integers(40, truth.h - 40)
        p = truth.surface(n, np.array([u]), np.array([v]))[0]
        if any(np.linalg.norm(p[:2] - q[:2]) < 6.0 for q in pos.values()):
            continue
        seen = truth.observe(p)
        if len(seen) >= 4:
            g = f"G{len(pos)}"
            pos[g] = p
            obs += [(im, g, u_, v_) for im, u_, v_ in seen]
    assert len(pos) == k, f"only {len(pos)} GCPs found"
    return pos, obs


def _store_cloud(db: Path, name: str, xyz: np.ndarray, t: float) -> None:
    with Store.open(db) as store:
        store.upsert_camera(CameraConfig(name=name, url=f"rtsp://127.0.0.1:8554/{name}", mount="fixed"))
        result = RegistrationResult(
            status="ok", method="pnp", survey_image="nadir_000.jpg", world_from_camera=sim3_matrix(1.0, np.eye(3), np.zeros(3)),
            n_matches=500, n_pairs=300, n_inliers=250, inlier_ratio=0.83, inlier_rmse_m=0.05,
            camera_centre=np.zeros(3), camera_rotation=np.eye(3), timings_ms={"registration": 100.0},
            cloud_xyz=np.asarray(xyz, np.float32), cloud_rgb=np.full((len(xyz), 3), 200, np.uint8),
        )
        store.add_registration(name, result, time=t)


def test_gcps_in_epsg_25832_give_a_las_in_epsg_25832_at_the_truth(sim_tiny, reference_tiny_report, tmp_path):
    site = Path(sim_tiny)
    truth = _Truth(site)
    pos, obs = _gcps(truth, 8, seed=3)
    (tmp_path / "gcps.csv").write_text("name,x,y,z\n" + "".join(
        f"{g},{p[0] + OFFSET[0]:.4f},{p[1] + OFFSET[1]:.4f},{p[2] + OFFSET[2]:.4f}\n" for g, p in pos.items()))
    (tmp_path / "obs.csv").write_text("image,gcp,u,v\n" + "".join(f"{im},{g},{u:.3f},{v:.3f}\n" for im, g, u, v in obs))
    opts = reference_tiny_report["options"]
    ref = tmp_path / "ref"
    cmd = [sys.executable, "-m", "edgeagent", "survey", "build", "--images", str(site / "survey" / "images"),
           "--out", str(ref), "--georef", str(tmp_path / "gcps.csv"), "--gcp-observations", str(tmp_path / "obs.csv"),
           "--crs", "EPSG:25832", "--work", reference_tiny_report["work_dir"], "--describe", "none",
           "--max-features", str(opts["max_features"]), "--sift-first-octave", str(opts["sift_first_octave"]),
           "--json"]  # fmt: skip
    run = subprocess.run(cmd, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-3000:]
    report = json.loads(run.stdout)
    assert report["georeference"]["method"] == "gcp" and report["georeference"]["inliers"] == 8

    # The bundle: the CRS as a WKT, a float64 origin (the GCPs' rounded mean) and small site coordinates.
    b = ReferenceBundle.load(ref)
    import pyproj

    assert b.crs == "EPSG:25832" and pyproj.CRS.from_wkt(b.crs_wkt).to_epsg() == 25832
    gcp_25832 = np.array([p + OFFSET for p in pos.values()])
    np.testing.assert_array_equal(b.origin, np.round(gcp_25832.mean(axis=0)))
    # Registration (georeference) error: the bundle's cameras against the truth, in EPSG:25832.
    gt_centres = read_centres_csv(site / "survey" / "gt" / "centres.csv")
    names = b.image_names
    est = np.array([b.camera(n).centre for n in names]) + b.origin
    want = np.array([gt_centres[n] for n in names]) + OFFSET
    cam_err = np.linalg.norm(est - want, axis=1)
    # (measured: median 0.017 m, max 0.028 m; the GCP residuals 1.6 mm median)
    assert np.median(cam_err) < 0.05 and cam_err.max() < 0.08, cam_err

    # Two cameras' clouds of true surface points: one placed exactly in the bundle's frame (the export's own
    # error alone), one placed by the bundle's georeference (what a perfect registration against it stores).
    nadir = sorted(n for n in truth.images if "nadir" in n)[0]
    vv, uu = np.mgrid[20 : truth.h - 20 : 9, 20 : truth.w - 20 : 9]
    pts = truth.surface(nadir, uu.ravel(), vv.ravel())
    site_from_sim = umeyama(np.array([gt_centres[n] for n in names]), est - b.origin)
    db = tmp_path / "edgeagent.db"
    _store_cloud(db, "exact", pts + OFFSET - b.origin, 1_800_000_000.0)
    _store_cloud(db, "via-bundle", apply_transform(site_from_sim, pts), 1_800_000_001.0)
    cfg = load_config(write_config(tmp_path, db, reference=str(ref)))
    out = tmp_path / "site.las"
    result = export_site_cloud(cfg, out, max_age_s=0, clock=lambda: 1_800_000_002.0)
    assert result.origin.crs == "EPSG:25832"

    las = laspy.read(out)
    assert las.header.parse_crs().to_epsg() == 25832 and las.header.global_encoding.wkt
    xyz = np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)], axis=1)  # scale and offset applied
    ids = {v: k for k, v in result.camera_ids.items()}
    sid = np.asarray(las.point_source_id)
    exact, via = xyz[sid == ids["exact"]], xyz[sid == ids["via-bundle"]]
    want_pts = pts + OFFSET
    assert len(exact) == len(via) == len(pts)
    # <= 0.5 mm quantisation (+ the float32 storage of site coordinates under 100 m: < 8 um).
    assert np.abs(exact - want_pts).max() <= 0.0005 + 1e-5
    # Plus the registration error: the georeference's, at the ground (measured: median 0.012 m, max 0.026 m).
    err = np.linalg.norm(via - want_pts, axis=1)
    assert err.max() <= 0.001 + 0.08 and np.median(err) <= 0.001 + 0.04, (np.median(err), err.max())
