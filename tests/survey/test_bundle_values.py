"""A bundle damaged and then re-sealed (its checksums match) is still refused: the values in every COLMAP
binary (rigs.bin and frames.bin included), the features' 3D points and the global descriptors are checked by
`survey verify` and at every load, each problem named (file, record, value) with exit 2."""

from __future__ import annotations

import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from edgeagent.errors import BundleError
from edgeagent.survey.bundle import ReferenceBundle
from edgeagent.survey.checksums import check_colmap_binary, seal, verify
from edgeagent.survey.fabricate import fabricate_bundle

ROOT = Path(__file__).resolve().parents[2]
NAN, INF = float("nan"), float("inf")


@pytest.fixture
def ref(tmp_path):
    root = fabricate_bundle(tmp_path / "REF", n_images=4, keypoints_per_image=120, n_points=300, width=320, height=240,
                            focal=300.0)
    seal(root)
    return root


def _poke(path: Path, offset: int, fmt: str, *values) -> None:
    data = bytearray(path.read_bytes())
    struct.pack_into("<" + fmt, data, offset, *values)
    path.write_bytes(bytes(data))


def _cli_verify(ref: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "edgeagent", "survey", "verify", str(ref)], capture_output=True,
                          text=True, timeout=120, cwd=ROOT)


# (file under sparse/, byte offset of the value, struct format, value, what the message names)
RECORDS = [
    ("points3D.bin", 8 + 8, "d", NAN, "3D point 1: coordinates [nan"),
    ("points3D.bin", 8 + 8 + 16, "d", INF, "3D point 1: coordinates"),
    ("points3D.bin", 8 + 8, "d", 3.0e300, "farther than 1e+06 m"),
    ("points3D.bin", 8 + 8 + 24 + 3, "d", NAN, "reprojection error nan"),
    ("cameras.bin", 8 + 24, "d", -300.0, "focal length -300 px"),
    ("cameras.bin", 8 + 24, "d", 1.0e200, "focal length 1e+200 px"),
    ("cameras.bin", 8 + 24 + 8, "d", -160.0, "principal point (-160, 120)"),
    ("cameras.bin", 8 + 24 + 8, "d", NAN, "are not finite"),
    ("cameras.bin", 8 + 8, "Q", 0, "the image size is not plausible"),
    ("images.bin", 8 + 4, "d", 7.0, "image 1: rotation [7"),
    ("images.bin", 8 + 4 + 32, "d", NAN, "image 1: translation [nan"),
    ("frames.bin", 8 + 8, "d", NAN, "frame 1: rotation [nan"),
    ("frames.bin", 8 + 8 + 32 + 8, "d", -2.0e7, "frame 1: translation"),
    ("rigs.bin", 8 + 4, "I", 0, "rig 1 declares 0 sensors"),
]


@pytest.mark.parametrize(("name", "offset", "fmt", "value", "named"), RECORDS,
                         ids=[f"{r[0]}-{r[4][:24]}" for r in RECORDS])
def test_a_resealed_bad_value_is_refused_by_verify_and_load(ref, name, offset, fmt, value, named):
    path = ref / "sparse" / name
    assert path.is_file()
    verify(ref)  # good before
    _poke(path, offset, fmt, value)
    seal(ref)  # the damage re-sealed: the checksums cannot tell
    with pytest.raises(BundleError) as info:
        check_colmap_binary(path)
    assert str(path) in str(info.value) and named in str(info.value), str(info.value)
    with pytest.raises(BundleError, match=name):
        ReferenceBundle.load(ref)  # at load too, before pycolmap reads it
    proc = _cli_verify(ref)
    assert proc.returncode == 2 and name in proc.stderr and named in proc.stderr, proc.stderr


def test_a_rig_sensor_pose_is_checked(ref):
    path = ref / "sparse" / "rigs.bin"
    # one rig, camera 1 its reference sensor, camera 2 at a pose whose quaternion is NaN
    path.write_bytes(struct.pack("<QIIiI", 1, 1, 2, 1, 1) + struct.pack("<iIB", 1, 2, 1)
                     + struct.pack("<7d", NAN, 0, 0, 0, 0.1, 0, 0))
    with pytest.raises(BundleError, match=r"rigs.bin: rig 1 sensor 2: rotation \[nan"):
        check_colmap_binary(path)
    path.write_bytes(struct.pack("<QIIiI", 1, 1, 2, 1, 1) + struct.pack("<iIB", 1, 2, 1)
                     + struct.pack("<7d", 1, 0, 0, 0, 0.1, 0, 0))
    assert check_colmap_binary(path) == 1


def _rewrite_npz(path: Path, **changes) -> None:
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(changes)
    np.savez(path, **arrays)


def test_non_finite_feature_points_are_refused(ref):
    fpath = ref / "features.npz"
    with np.load(fpath) as z:
        xyz = np.array(z["points_xyz"])
    xyz[7, 2] = NAN
    _rewrite_npz(fpath, points_xyz=xyz)
    seal(ref)
    with pytest.raises(BundleError, match=r"features.npz: points_xyz rows \[7\] are not finite"):
        ReferenceBundle.load(ref)
    assert _cli_verify(ref).returncode == 2


def test_flipped_descriptors_exit_2(ref, tmp_path):
    d = np.random.default_rng(0).normal(size=(4, 64)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    np.save(ref / "descriptors.npy", d)
    seal(ref)
    assert ReferenceBundle.load(ref).descriptors is not None
    d[2, 5] = np.float32("nan")  # a flipped exponent: what a bit flip in the array does
    np.save(ref / "descriptors.npy", d)
    seal(ref)
    with pytest.raises(BundleError, match=r"descriptors.npy: rows \[2\] hold NaN"):
        ReferenceBundle.load(ref)
    assert _cli_verify(ref).returncode == 2
    # and `edgeagent run` on it: exit 2 (bad input) naming the file, not 1
    state = tmp_path / "state"
    state.mkdir()
    cfg = tmp_path / "site.toml"
    cfg.write_text(f'[site]\nstate_dir = "{state}"\nreference = "{ref}"\n[pointmap]\nmodel = "none"\n'
                   '[registration]\nmethod = "pnp"\n')
    proc = subprocess.run([sys.executable, "-m", "edgeagent", "run", "--config", str(cfg)], capture_output=True,
                          text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 2 and "descriptors.npy" in proc.stderr, proc.stderr[-2000:]
    # a header flipped so that numpy cannot parse it: exit 2 as well
    data = bytearray((ref / "descriptors.npy").read_bytes())
    data[20] ^= 0xFF
    (ref / "descriptors.npy").write_bytes(bytes(data))
    seal(ref)
    proc = _cli_verify(ref)
    assert proc.returncode == 2 and "descriptors.npy" in proc.stderr, proc.stderr
