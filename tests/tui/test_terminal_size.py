"""A terminal too small to draw in (0 x 0: a detached pty) is refused with a clear message naming the size
found and needed, never "division by zero": in the app (Textual Pilot at that size) and in the command,
whose check runs before the image widget's import probes the cell size (a real pty of 0 x 0)."""

from __future__ import annotations

import fcntl
import os
import pty
import select
import struct
import sys
import termios
import time
from pathlib import Path

import pytest

from edgeagent.config import load_config
from edgeagent.tui.app import DashboardApp
from edgeagent.tui.terminal import MIN_COLUMNS, MIN_LINES, too_small
from tests.tui.sample_db import NOW, make_sample_db, write_config

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.anyio


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"


def _config(tmp_path):
    db = tmp_path / "edgeagent.db"
    make_sample_db(db)
    return write_config(tmp_path, db)


@pytest.mark.parametrize("size", [(0, 0), (MIN_COLUMNS - 1, 40), (140, MIN_LINES - 1)])
async def test_the_app_refuses_a_terminal_too_small(tmp_path, size):
    app = DashboardApp(load_config(_config(tmp_path)), clock=lambda: NOW, refresh_s=None)
    async with app.run_test(size=size) as pilot:
        await pilot.pause()
    assert app.return_code == 2
    message = app.refused or ""
    assert f"the terminal is {size[0]} x {size[1]} characters" in message
    assert f"needs at least {MIN_COLUMNS} x {MIN_LINES}" in message


async def test_the_smallest_allowed_terminal_draws(tmp_path):
    app = DashboardApp(load_config(_config(tmp_path)), clock=lambda: NOW, refresh_s=None)
    async with app.run_test(size=(MIN_COLUMNS, MIN_LINES)) as pilot:
        await app.workers.wait_for_complete()
        await pilot.pause()
        assert app.is_running
    assert app.return_code in (None, 0)
    assert too_small(MIN_COLUMNS, MIN_LINES) is None


def test_the_command_in_a_0x0_pty_exits_2_with_the_message(tmp_path):
    cfg = _config(tmp_path)
    pid, fd = pty.fork()
    if pid == 0:  # the child: a terminal of 0 x 0, as a detached pty reports
        fcntl.ioctl(0, termios.TIOCSWINSZ, struct.pack("HHHH", 0, 0, 0, 0))
        os.chdir(ROOT)
        os.environ["PYTHONPATH"] = str(ROOT)
        os.execv(sys.executable, [sys.executable, "-m", "edgeagent", "dashboard", "--config", str(cfg)])
    out, rc, deadline = b"", None, time.monotonic() + 60
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([fd], [], [], 0.2)
            if ready:
                try:
                    data = os.read(fd, 65536)
                except OSError:
                    data = b""
                out += data
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                rc = os.waitstatus_to_exitcode(status)
                break
    finally:
        if rc is None:
            os.kill(pid, 9)
            os.waitpid(pid, 0)
        os.close(fd)
    text = out.decode(errors="replace")
    assert rc == 2, text[-2000:]
    assert "the terminal is 0 x 0 characters" in text and "division by zero" not in text, text[-2000:]
