"""The camera thumbnail: made from a frame (pure), written by the Store (one row per camera, replaced),
read back by the read-only StoreReader; and the dashboard's series reads."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from edgeagent.config import CameraConfig
from edgeagent.registration.result import RegistrationResult
from edgeagent.store import Store, StoreReader
from edgeagent.store.thumbs import THUMB_MAX_SIDE, make_thumbnail, project_points

#: A camera at (0, 0, 0) looking along site +x, level (OpenCV axes: x right, y down, z forward).
LOOK_X = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _pose(centre=(0.0, 0.0, 0.0), scale: float = 1.0) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = scale * LOOK_X
    m[:3, 3] = centre
    return m


def _frame(h: int = 720, w: int = 1280) -> np.ndarray:
    img = np.zeros((h, w, 3), np.uint8)
    img[:, : w // 2] = (200, 30, 30)  # left half red, right half blue
    img[:, w // 2 :] = (30, 30, 200)
    return img


def _result(xyz, focal: float | None = 1000.0, status: str = "ok", m=None) -> RegistrationResult:
    xyz = np.asarray(xyz, np.float32).reshape(-1, 3)
    return RegistrationResult(status=status, method="pnp", world_from_camera=_pose() if m is None else m,
                              cloud_xyz=xyz, cloud_rgb=np.zeros((len(xyz), 3), np.uint8),
                              extras={} if focal is None else {"focal_px": focal})


def test_project_points_by_hand():
    # 10 m ahead on the axis: the image centre; 1 m to the left (site +y) at 10 m: 100 px left of it.
    uv = project_points(np.array([[10.0, 0.0, 0.0], [10.0, 1.0, 0.0], [-5.0, 0.0, 0.0]]), _pose(), 1000.0, 1280, 720)
    np.testing.assert_allclose(uv, [[639.5, 359.5], [539.5, 359.5]])  # the point behind is dropped
    # A Sim3 (pointmap units): the scale does not move a pixel.
    uv2 = project_points(np.array([[10.0, 1.0, 0.0]]), _pose(scale=3.0), 1000.0, 1280, 720)
    np.testing.assert_allclose(uv2, [[539.5, 359.5]])


def test_make_thumbnail_is_small_jpeg_with_points_scaled():
    th = make_thumbnail(_frame(), _result([[10.0, 0.0, 0.0], [10.0, 1.0, 0.0]]))
    assert (th.width, th.height) == (THUMB_MAX_SIDE, 180)
    img = cv2.imdecode(np.frombuffer(th.jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (180, THUMB_MAX_SIDE, 3)
    assert img[90, 40, 2] > 150 and img[90, 280, 0] > 150  # BGR: red on the left, blue on the right
    assert len(th.jpeg) < 20_000
    np.testing.assert_allclose(th.points, [(159.9, 89.9), (134.9, 89.9)], atol=0.11)


def test_no_points_without_focal_length_or_when_not_ok():
    assert make_thumbnail(_frame(), _result([[10.0, 0.0, 0.0]], focal=None)).points is None
    rejected = RegistrationResult(status="rejected", method="pnp", reason="too few inliers")
    assert make_thumbnail(_frame(), rejected).points is None
    assert make_thumbnail(_frame(), None).points is None
    with pytest.raises(ValueError, match=r"expected an \(H, W, 3\) image, got shape \(4, 4\)"):
        make_thumbnail(np.zeros((4, 4), np.uint8))


def test_store_keeps_one_thumbnail_per_camera_and_the_reader_reads_it(tmp_path):
    db = tmp_path / "t.db"
    with Store.open(db) as s:
        for name in ("a", "b"):
            s.upsert_camera(CameraConfig(name=name, url="rtsp://192.0.2.1/s"))
        for i in range(5):
            res = _result([[10.0, 0.0, 0.0]])
            rid = s.add_registration("a", res, time=100.0 + i)
            s.put_thumbnail("a", rid, res.status, make_thumbnail(_frame(), res), time=100.0 + i)
        s.put_thumbnail("b", None, "failed", make_thumbnail(_frame(240, 320)), time=50.0)
        assert s.query("SELECT count(*) AS n FROM thumbnails")[0]["n"] == 2
    with StoreReader(db) as r:
        a = r.thumbnail("a")
        assert (a.registration_id, a.time, a.status, a.width, a.height) == (rid, 104.0, "ok", 320, 180)
        np.testing.assert_allclose(a.points, [(159.9, 89.9)], atol=0.11)
        assert cv2.imdecode(np.frombuffer(a.jpeg, np.uint8), cv2.IMREAD_COLOR).shape == (180, 320, 3)
        b = r.thumbnail("b")
        assert (b.status, b.points, b.width, b.height) == ("failed", None, 320, 240)
        assert r.thumbnail("nobody") is None


def test_metric_series_buckets_keep_the_worst_and_the_drift(tmp_path):
    db = tmp_path / "t.db"
    with Store.open(db) as s:
        s.upsert_camera(CameraConfig(name="a", url="rtsp://192.0.2.1/s"))
        for i in range(100):  # one per 10 s; the camera moves 1 cm per registration along y
            m = _pose(centre=(0.0, 0.01 * i, 0.0))
            res = RegistrationResult(status="ok", method="pnp", world_from_camera=m, n_inliers=200 - i,
                                     inlier_rmse_m=0.05 + 0.001 * i)
            s.add_registration("a", res, time=1000.0 + 10 * i)
        s.add_registration("a", RegistrationResult(status="rejected", method="pnp", n_inliers=3), time=1995.0)
    with StoreReader(db) as r:
        full = r.metric_series("a", 1000.0, 2000.0, max_points=1000)
        assert len(full.time) == 101 and full.n_ok[-1] == 0 and full.drift_m[-1] is None
        assert full.drift_m[0] == pytest.approx(0.0) and full.drift_m[99] == pytest.approx(0.99)
        coarse = r.metric_series("a", 1000.0, 2000.0, max_points=10)  # 100 s buckets, 10 registrations each
        assert len(coarse.time) == 10 and coarse.bucket_s == 100.0
        assert coarse.inliers[0] == 191 and coarse.rmse_m[0] == pytest.approx(0.059)
        assert coarse.inliers[-1] == 3  # the rejected one is the worst of the last bucket
        assert coarse.drift_m[-1] == pytest.approx(0.99)  # the newest ok one of the bucket
        per_hour = r.registrations_per_hour(0.0, 4000.0)
        assert per_hour == {"ok": {0.0: 100}, "rejected": {0.0: 1}}
