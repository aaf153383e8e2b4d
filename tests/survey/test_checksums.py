"""The bundle's checksums and the bounded-memory walk of its COLMAP binaries."""

from __future__ import annotations

import struct

import pytest

from edgeagent.errors import BundleError
from edgeagent.survey.checksums import CHECKSUMS, check_colmap_binary, seal, verify
from edgeagent.survey.fabricate import fabricate_bundle


@pytest.fixture
def ref(tmp_path):
    root = fabricate_bundle(tmp_path / "REF", n_images=4, keypoints_per_image=120, n_points=300, width=320, height=240)
    seal(root)
    return root


def test_a_sealed_bundle_verifies_with_every_file_listed(ref):
    report = verify(ref)
    files = sorted(p.relative_to(ref).as_posix() for p in ref.rglob("*") if p.is_file() and p.name != CHECKSUMS)
    assert report.sealed and report.hashed and report.files == len(files) >= 9
    counts = [check_colmap_binary(ref / "sparse" / n) for n in ("cameras.bin", "images.bin", "points3D.bin")]
    assert counts[0] == 1 and counts[1] == 4 and counts[2] > 0


def _every_file(ref):
    return sorted(p for p in ref.rglob("*") if p.is_file() and p.name != CHECKSUMS)


def test_truncating_any_file_is_named(ref):
    for p in _every_file(ref):
        data = p.read_bytes()
        p.write_bytes(data[: len(data) // 2])
        with pytest.raises(BundleError, match=str(p)):
            verify(ref, hashes=False)
        p.write_bytes(data)
    verify(ref)


def test_a_flipped_byte_fails_the_hash_and_names_the_file(ref):
    p = ref / "features.npz"
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0xFF
    p.write_bytes(bytes(data))
    verify(ref, hashes=False)  # same size: only the hash can tell
    with pytest.raises(BundleError, match="features.npz: SHA-256 differs"):
        verify(ref)


def test_a_missing_file_is_named(ref):
    (ref / "sparse" / "images.bin").unlink()
    with pytest.raises(BundleError, match="images.bin: missing"):
        verify(ref)


@pytest.mark.parametrize("name", ["cameras.bin", "images.bin", "points3D.bin"])
@pytest.mark.parametrize("keep", [0, 4, 10, -1])
def test_truncated_colmap_binaries_fail_the_walk_without_checksums(ref, name, keep):
    (ref / CHECKSUMS).unlink()
    p = ref / "sparse" / name
    data = p.read_bytes()
    p.write_bytes(data[:keep] if keep >= 0 else data[:-1])
    with pytest.raises(BundleError, match=name):
        verify(ref, hashes=False)


def test_a_huge_declared_count_is_refused_before_anything_is_allocated(ref):
    p = ref / "sparse" / "points3D.bin"
    data = p.read_bytes()
    p.write_bytes(struct.pack("<Q", 10**12) + data[8:])
    with pytest.raises(BundleError, match="declares 1000000000000 3D points"):
        check_colmap_binary(p)


def test_an_unsealed_bundle_is_checked_and_says_so(ref):
    (ref / CHECKSUMS).unlink()
    report = verify(ref)
    assert not report.sealed and "checksums.json missing" in report.notes[0]
