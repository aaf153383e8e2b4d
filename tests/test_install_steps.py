"""docs/service.md's install steps, run as written into a temporary root (scripts/check_install_steps.py)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SCRIPT = REPO / "scripts" / "check_install_steps.py"

pytestmark = pytest.mark.skipif(os.geteuid() != 0, reason="chown to root needs root (the steps run with sudo)")


def _run(docs: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), "--docs", str(docs)], capture_output=True, text=True, timeout=300)


def test_the_documented_install_steps_leave_a_config_the_service_can_read():
    r = _run(REPO / "docs" / "service.md")
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.rstrip().endswith("install steps: ok")
    assert "systemd-analyze verify" in r.stdout  # the unit itself was checked, not only written
    leftover = subprocess.run(["getent", "passwd"], capture_output=True, text=True).stdout
    assert "eatest" not in leftover  # the throw-away user is gone


def test_steps_that_leave_the_config_folder_missing_fail_by_name(tmp_path):
    """The docs before issue 32: `install -m 640 ... /etc/edgeagent/site.toml` with no folder to put it in."""
    docs = (REPO / "docs" / "service.md").read_text().replace("--create-user\n", "--create-user --no-config-dir\n", 1)
    assert "--no-config-dir\n" in docs
    (tmp_path / "service.md").write_text(docs)
    r = _run(tmp_path / "service.md")
    assert r.returncode == 1 and "install steps: FAILED" in r.stdout
    assert "FAILED (exit 1)" in r.stdout and "site.toml" in r.stdout
