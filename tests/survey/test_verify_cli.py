"""Fault injection on a real bundle through the CLI: each file truncated in turn is named, exit 2,
quickly and in bounded memory (a truncated points3D.bin used to take 89 s and 16.9 GB)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap

import pytest

from edgeagent.survey.checksums import CHECKSUMS

# Runs the command in a child and reports its wall time and the child's peak RSS (ru_maxrss, kB).
_MEASURE = textwrap.dedent("""
    import json, resource, subprocess, sys, time
    t0 = time.monotonic()
    p = subprocess.run(sys.argv[1:], capture_output=True, text=True)
    print(json.dumps({"rc": p.returncode, "err": p.stderr, "out": p.stdout, "s": time.monotonic() - t0,
                      "rss_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}))
""")


def _run(*args):
    done = subprocess.run([sys.executable, "-c", _MEASURE, sys.executable, "-m", "edgeagent", *args],
                          capture_output=True, text=True, timeout=120)
    return json.loads(done.stdout)


@pytest.fixture
def ref(reference_tiny, tmp_path):
    copy = tmp_path / "REF"
    shutil.copytree(reference_tiny, copy)
    return copy


def test_a_built_bundle_is_sealed_and_verifies(ref):
    assert (ref / CHECKSUMS).is_file()
    r = _run("survey", "verify", str(ref), "--json")
    assert r["rc"] == 0, r["err"]
    doc = json.loads(r["out"])
    assert doc["sealed"] and doc["files"] >= 10


def test_each_truncated_file_is_named_with_exit_2_fast_and_small(ref):
    files = sorted(p for p in ref.rglob("*") if p.is_file() and p.name != CHECKSUMS)
    important = [p for p in files if p.parent.name == "sparse" or p.suffix in (".npz", ".npy", ".json")]
    images = [p for p in files if p not in important][:2]
    for path in important + images:
        data = path.read_bytes()
        path.write_bytes(data[: max(1, len(data) // 3)])
        for cmd in (["survey", "verify", str(ref)], ["survey", "info", str(ref)]):
            r = _run(*cmd)
            assert r["rc"] == 2, (cmd, path, r["err"])
            assert str(path) in r["err"], (cmd, path, r["err"])
            assert r["s"] < 5.0 and r["rss_mb"] < 500, (cmd, path, r["s"], r["rss_mb"])
        path.write_bytes(data)
    assert _run("survey", "verify", str(ref))["rc"] == 0


def test_truncated_colmap_binaries_of_an_unsealed_bundle_are_caught_before_pycolmap(ref):
    (ref / CHECKSUMS).unlink()
    for name in ("cameras.bin", "points3D.bin"):
        path = ref / "sparse" / name
        data = path.read_bytes()
        path.write_bytes(data[: 10 if name == "cameras.bin" else len(data) // 2])
        r = _run("survey", "info", str(ref))
        assert r["rc"] == 2 and str(path) in r["err"] and r["rss_mb"] < 500, r
        path.write_bytes(data)
    r = _run("survey", "verify", str(ref), "--seal")
    assert r["rc"] == 0 and (ref / CHECKSUMS).is_file()
