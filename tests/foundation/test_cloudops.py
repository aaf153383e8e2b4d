"""The one crop, voxel grid and PLY reader (edgeagent/cloudops.py, edgeagent/plyio.py) on hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.cloudops import crop_aoi, sight_points, voxel_downsample
from edgeagent.errors import BadInputError, ExportError, SimError
from edgeagent.plyio import read_ply, read_ply_fields


def test_the_voxel_grid_is_the_site_frames():
    # 0.5 m voxels: -0.1 is in voxel -1, 0.1 and 0.3 in voxel 0 (edges at multiples of 0.5 m from the
    # origin). A grid anchored at the cloud's minimum (-0.1) would put all three in one voxel.
    xyz = np.array([[-0.1, 0, 0], [0.1, 0, 0], [0.3, 0, 0]], np.float32)
    rgb = np.array([[0, 0, 0], [10, 10, 10], [20, 20, 20]], np.uint8)
    v, c = voxel_downsample(xyz, rgb, 0.5)
    np.testing.assert_allclose(v, [[-0.1, 0, 0], [0.2, 0, 0]], atol=1e-7)
    assert c.tolist() == [[0, 0, 0], [15, 15, 15]]


def test_a_point_elsewhere_does_not_move_the_voxels():
    rng = np.random.default_rng(0)
    xyz = rng.uniform(0, 4, (2000, 3)).astype(np.float32)
    rgb = rng.integers(0, 256, (2000, 3)).astype(np.uint8)
    alone, _ = voxel_downsample(xyz, rgb, 0.3)
    far = np.concatenate([xyz, [[-7.77, -3.31, -1.13]]]).astype(np.float32)
    with_far, _ = voxel_downsample(far, np.concatenate([rgb, [[0, 0, 0]]]).astype(np.uint8), 0.3)
    assert len(with_far) == len(alone) + 1
    np.testing.assert_array_equal(with_far[1:], alone)  # the far voxel sorts first


def test_voxel_size_is_checked_and_empty_clouds_pass():
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(BadInputError, match="finite positive"):
            voxel_downsample(np.zeros((3, 3), np.float32), np.zeros((3, 3), np.uint8), bad)
    v, c = voxel_downsample(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), 0.1)
    assert v.shape == (0, 3) and v.dtype == np.float32 and c.dtype == np.uint8


def test_weights_come_out_as_each_voxels_mean_and_a_wrong_count_is_named():
    from edgeagent.cloudops import voxel_downsample_weighted

    rng = np.random.default_rng(0)
    xyz = rng.uniform(0, 2, (500, 3)).astype(np.float32)
    rgb = rng.integers(0, 255, (500, 3)).astype(np.uint8)
    w = rng.choice([0.25, 1.0], 500)
    v, c, vw = voxel_downsample_weighted(xyz, rgb, w, 0.5)
    v0, c0 = voxel_downsample(xyz, rgb, 0.5)
    assert np.array_equal(v, v0) and np.array_equal(c, c0) and vw.dtype == np.float32
    cells = np.floor(xyz / 0.5).astype(int)
    for i in rng.choice(len(v), 10, replace=False):
        inside = (cells == np.floor(v[i] / 0.5).astype(int)).all(axis=1)
        assert vw[i] == pytest.approx(w[inside].mean(), abs=1e-6)
    assert voxel_downsample_weighted(xyz, rgb, None, 0.5)[2] is None
    with pytest.raises(BadInputError, match="500 points but 499 weights"):
        voxel_downsample_weighted(xyz, rgb, w[:-1], 0.5)


def test_sight_points_are_the_rest_downsampled_as_the_cloud_and_capped():
    rng = np.random.default_rng(1)
    xyz = rng.uniform(-20, 20, (5000, 3))
    xyz[:10] = np.nan
    outside = ~crop_aoi(xyz, (-10.0, -10.0, 10.0, 10.0))
    got = sight_points(xyz, outside, 2.0, 100_000)
    assert got.dtype == np.float32 and np.isfinite(got).all()
    assert not crop_aoi(got, (-10.0, -10.0, 10.0, 10.0)).any()  # none inside
    want, _ = voxel_downsample(xyz[outside & np.isfinite(xyz).all(axis=1)], np.zeros((int(outside.sum()) - 10, 3), np.uint8), 2.0)
    np.testing.assert_array_equal(got, want)
    capped = sight_points(xyz, outside, 2.0, 50, seed=3)
    assert len(capped) == 50 and np.isin(capped.view("V12"), want.view("V12")).all()
    np.testing.assert_array_equal(capped, sight_points(xyz, outside, 2.0, 50, seed=3))  # seeded
    assert sight_points(xyz, outside, 2.0, 0).shape == (0, 3)
    assert sight_points(xyz, np.zeros(len(xyz), bool), 2.0, 10).shape == (0, 3)


def test_crop_is_inclusive_and_empty_keeps_all():
    xyz = np.array([[0, 0, 0], [1, 1, 9], [1.01, 0, 0], [0, -0.01, 0]], np.float32)
    assert crop_aoi(xyz, (0, 0, 1, 1)).tolist() == [True, True, False, False]
    assert crop_aoi(xyz, ()).all()


def _ply(path, header_props, rec):
    head = ["ply", "format binary_little_endian 1.0", "comment hello world", f"element vertex {len(rec)}",
            *header_props, "end_header"]
    path.write_bytes(("\n".join(head) + "\n").encode() + rec.tobytes())


def test_ply_reader_reads_fields_and_comments(tmp_path):
    rec = np.zeros(2, [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")])
    rec["x"], rec["r"] = [1.5, -2.0], [7, 9]
    _ply(tmp_path / "a.ply", ["property float x", "property float y", "property float z",
                              "property uchar r", "property uchar g", "property uchar b"], rec)
    fields, comments = read_ply_fields(tmp_path / "a.ply")
    assert fields.dtype.names == ("x", "y", "z", "r", "g", "b") and comments == ["hello world"]
    xyz, rgb = read_ply(tmp_path / "a.ply")
    assert xyz[:, 0].tolist() == [1.5, -2.0] and rgb[:, 0].tolist() == [7, 9]


@pytest.mark.parametrize("error", [ExportError, SimError])
def test_ply_reader_raises_the_callers_error_naming_the_file(tmp_path, error):
    bad = tmp_path / "x.ply"
    bad.write_bytes(b"not a ply")
    with pytest.raises(error, match="x.ply: not a PLY file"):
        read_ply_fields(bad, error)
    with pytest.raises(error, match="missing.ply: cannot read"):
        read_ply_fields(tmp_path / "missing.ply", error)
    short = tmp_path / "short.ply"
    _ply(short, ["property float x"], np.zeros(1, [("x", "<f4")]))
    short.write_bytes(short.read_bytes().replace(b"vertex 1", b"vertex 5"))
    with pytest.raises(error, match="short.ply: shorter than its header's 5 vertices"):
        read_ply_fields(short, error)
    only_x = tmp_path / "only_x.ply"
    _ply(only_x, ["property float x"], np.zeros(1, [("x", "<f4")]))
    with pytest.raises(error, match="only_x.ply: no vertex property y, z, r, g, b"):
        read_ply(only_x, error)
