"""Redaction is linear in the text's length: an unbounded scheme pattern made it quadratic in a long word
(3 s for 40 000 characters; a 70 000-character camera name stalled the heartbeat for 42 s). Each text here
runs in a child with a deadline some hundred times what the linear code needs on a loaded machine, and far
below what the quadratic code took (about 160 s for the first)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
N = 300_000

TEXTS = {
    "word-then-at": f"'ab' * {N // 2} + '@'",
    "word-then-url": f"'ab' * {N // 2} + '://u:p@h/x'",
    "many-schemes": f"'x://' * {N // 4}",
}


@pytest.mark.parametrize("name", sorted(TEXTS))
def test_redact_finishes_on_a_long_word(name):
    code = (f"from edgeagent.redact import redact\ntext = {TEXTS[name]}\nout = redact(text)\n"
            "print(len(out), out[-12:])")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stderr


def test_a_long_prefix_still_masks_the_password():
    from edgeagent.redact import redact

    text = "a" * 100 + "rtsp://admin:hunter2@10.0.0.1/live"
    assert "hunter2" not in redact(text) and redact(text).endswith("rtsp://admin:***@10.0.0.1/live")
