"""FFmpeg's own stderr lines in the grabber child: masked, named by camera and, under journald, with a
syslog priority like every line of the daemon (issue 32: 57 of 196 journal lines carried none)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

CHILD = """
import os, sys, time
from edgeagent.capture.grabber import _redact_native_stderr
_redact_native_stderr("north", [""])
# What FFmpeg's av_log does: raw writes to fd 2 from native code, password in the URL.
os.write(2, b"[rtsp @ 0x55d0] method DESCRIBE failed: 401 rtsp://admin:hunter2secret@127.0.0.1:9/x\\n")
os.write(2, b"[h264 @ 0x55d1] error while decoding MB 3 4\\n")
time.sleep(0.5)
os._exit(0)  # as the grabber child ends: no interpreter teardown of the redirected streams
"""


def _run(tmp_path: Path, journal: bool) -> list[str]:
    out = tmp_path / f"stderr-{journal}.txt"
    with out.open("wb") as f:
        env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
        if journal:  # journald hands the service a stream and names it in $JOURNAL_STREAM (dev:inode)
            st = os.fstat(f.fileno())
            env["JOURNAL_STREAM"] = f"{st.st_dev}:{st.st_ino}"
        else:
            env.pop("JOURNAL_STREAM", None)
        subprocess.run([sys.executable, "-c", CHILD], stderr=f, env=env, check=True, timeout=60)
    return [line for line in out.read_text().splitlines() if line]


def test_native_lines_carry_a_priority_under_journald_and_no_secret(tmp_path):
    lines = _run(tmp_path, journal=True)
    assert len(lines) == 2
    assert all(line.startswith("<4>capture[north]: ") for line in lines), lines
    assert "hunter2secret" not in "\n".join(lines)


def test_native_lines_without_journald_have_no_priority_prefix(tmp_path):
    lines = _run(tmp_path, journal=False)
    assert lines and all(line.startswith("capture[north]: ") for line in lines), lines
