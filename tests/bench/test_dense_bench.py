"""bench dense on a bundle that is not georeferenced exactly: scored through the survey similarity.

A copy of the tiny site's bundle is moved by a known similarity (scale 1.05, 30 deg about z, 40 m off), as a
consumer-GPS bundle sits off the simulator's frame. The method runs in the moved frame (its depths 5 % long,
its cloud 40 m away); the bench must carry both back before it meets the GT: the same completeness and depth
error as the exact bundle, and a site cloud on the GT mesh, not 40 m off it.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow


def _moved_bundle(src: Path, dst: Path, m: np.ndarray) -> Path:
    import pycolmap

    from edgeagent.survey.checksums import seal
    from edgeagent.survey.georef_apply import apply_sim3

    shutil.copytree(src, dst)
    rec = pycolmap.Reconstruction(str(dst / "sparse"))
    apply_sim3(rec, m)
    rec.write_binary(str(dst / "sparse"))
    with np.load(dst / "features.npz") as z:
        parts = {k: z[k] for k in z.files}
    parts["points_xyz"] = parts["points_xyz"] @ m[:3, :3].T + m[:3, 3]
    np.savez(dst / "features.npz", **parts)
    doc = json.loads((dst / "reference.json").read_text())
    doc["georeference"] = {"method": "gps", "source": "test: moved by a known similarity"}
    (dst / "reference.json").write_text(json.dumps(doc))
    seal(dst)
    return dst


def _bench(sim: Path, ref: Path, out: Path) -> dict:
    from edgeagent.cli import main

    assert main(["bench", "dense", "--sim", str(sim), "--reference", str(ref), "--frames", "1", "--json", str(out)]) == 0
    return json.loads(out.read_text())


def test_moved_bundle_scores_as_the_exact_one(sim_tiny, reference_tiny, tmp_path):
    a = np.deg2rad(30.0)
    m = np.eye(4)
    m[:3, :3] = 1.05 * np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    m[:3, 3] = (40.0, -25.0, 3.0)
    moved = _moved_bundle(Path(reference_tiny), tmp_path / "moved", m)

    exact = _bench(Path(sim_tiny), Path(reference_tiny), tmp_path / "exact.json")
    off = _bench(Path(sim_tiny), moved, tmp_path / "moved.json")

    assert exact["georef"]["identity"] is True
    assert off["georef"]["identity"] is False
    assert exact["frames"] == off["frames"] == 1
    assert exact["completeness"] > 0.3
    # Unscaled, the moved bundle's depths would be 5 % long: a median relative error near 0.048.
    assert off["median_rel_err"] < 0.01
    assert off["completeness"] == pytest.approx(exact["completeness"], abs=0.05)
    # Not carried back, the cloud would lie about 47 m from the mesh.
    assert off["site_cloud"]["median_m"] < 0.5
    assert off["site_cloud"]["median_m"] == pytest.approx(exact["site_cloud"]["median_m"], abs=0.1)
    assert off["cpu_s"] > 0 and exact["cpu_s"] > 0


def test_profile_names_where_the_stereo_time_goes(sim_tiny, reference_tiny, tmp_path):
    from edgeagent.cli import main

    out = tmp_path / "p.json"
    assert main(["bench", "dense", "--sim", str(sim_tiny), "--reference", str(reference_tiny), "--frames", "1",
                 "--profile", "6", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    rows = doc["profile"]
    assert len(rows) == 6
    own = [r["own_s_per_frame"] for r in rows]
    assert own == sorted(own, reverse=True) and own[0] > 0
    # The calling thread's own time cannot exceed the process's CPU time for the frame.
    assert sum(own) <= doc["cpu_s"] * 1.05
    names = " ".join(r["function"] for r in rows)
    assert "warpPerspective" in names or "_band" in names  # the sweep's two big parts
