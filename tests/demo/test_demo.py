"""`edgeagent demo` end to end, headless, on the tiny synthetic site.

The site and the bundle come from the session fixtures (placed where the demo caches them), so this
test exercises the rest for real: the loopback RTSP server, `edgeagent run` as a child process, the
status lines, the export and the error against ground truth.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.rtsp, pytest.mark.slow]


def _state_with_cached_site(tmp_path: Path, sim_tiny: Path, reference_tiny: Path) -> Path:
    state = tmp_path / "demo"
    state.mkdir()
    os.symlink(sim_tiny, state / "sim-tiny-0")
    os.symlink(reference_tiny, state / "reference-tiny-0")
    return state


@pytest.mark.parametrize("pointmap", ["none", "simulated"])
def test_headless_demo_registers_exports_and_leaves_nothing_running(tmp_path, sim_tiny, reference_tiny, pointmap):
    if pointmap == "simulated":  # the site and bundle where the demo caches its own
        state = _state_with_cached_site(tmp_path, sim_tiny, reference_tiny)
        site = ["--preset", "tiny"]
    else:  # a site made elsewhere, named by --sim and --reference
        state = tmp_path / "demo"
        site = ["--sim", str(sim_tiny), "--reference", str(reference_tiny)]
    proc = subprocess.run(
        [sys.executable, "-m", "edgeagent", "demo", "--headless", *site, "--minutes", "0.75",
         "--pointmap", pointmap, "--state-dir", str(state), "--json"],
        capture_output=True, text=True, timeout=400, stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout)
    assert summary["method"] == ("2dfm-ransac" if pointmap == "simulated" else "pnp")
    assert summary["registrations"]["jib"]["ok"] >= 1
    assert summary["export_points"] > 0 and Path(summary["export_path"]).is_file()
    err = summary["cloud_error_vs_gt_m"]
    # The registered cloud lies on the ground-truth surfaces (median distance well under a metre).
    assert err["median_m"] < 0.3
    # Status lines were printed while it ran, and the simulated model says so on every one.
    lines = [line for line in proc.stderr.splitlines() if line.startswith("demo") and "left |" in line]
    assert lines
    if pointmap == "simulated":
        assert all("[simulated pointmap]" in line for line in lines)
        assert "SIMULATED" in proc.stderr
    # The rendered config holds the stream password only with owner-only permissions.
    config = state / "run" / "demo.toml"
    assert (config.stat().st_mode & 0o077) == 0
    assert "demo-password" not in proc.stderr and "demo-password" not in (state / "run" / "agent.log").read_text()
    # Nothing it started is left: no daemon, no RTSP server, no ffmpeg pusher using this state dir.
    time.sleep(0.5)
    ps = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    assert str(config) not in ps
    assert str(state) not in ps


def test_demo_refuses_a_sim_or_reference_that_is_not_one(tmp_path, capsys):
    from edgeagent.cli import main

    assert main(["demo", "--headless", "--sim", str(tmp_path), "--state-dir", str(tmp_path / "s")]) == 1
    assert f"--sim {tmp_path}: no sim.json there" in capsys.readouterr().err
    assert main(["demo", "--headless", "--reference", str(tmp_path), "--state-dir", str(tmp_path / "s")]) == 2
    assert "--reference needs --sim" in capsys.readouterr().err
