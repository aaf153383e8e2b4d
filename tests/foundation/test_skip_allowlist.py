"""The skip allow-list fails a run whose skips are not listed, and only then."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _run(tmp_path, body: str) -> subprocess.CompletedProcess:
    (tmp_path / "test_x.py").write_text("import pytest\n" + body)
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "tests.skip_allowlist", "-c", "/dev/null",
         "--rootdir", str(tmp_path), str(tmp_path / "test_x.py")],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )


def test_an_unlisted_skip_fails_the_run_and_is_named(tmp_path):
    done = _run(tmp_path, "def test_a():\n    pytest.skip('module not landed')\ndef test_b():\n    pass\n")
    assert done.returncode == 1, done.stdout
    assert "test_x.py::test_a: module not landed" in done.stdout


def test_a_listed_skip_keeps_the_run_green(tmp_path):
    done = _run(tmp_path, "def test_a():\n    pytest.skip('this kernel has no PR_SET_MDWE')\n")
    assert done.returncode == 0, done.stdout


def test_an_xfail_is_a_skip_too(tmp_path):
    done = _run(tmp_path, "@pytest.mark.xfail(reason='later')\ndef test_a():\n    assert 0\n")
    assert done.returncode == 1 and "xfail: later" in done.stdout
