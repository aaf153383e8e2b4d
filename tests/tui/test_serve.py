"""The browser view (`edgeagent dashboard --serve`): textual-serve on loopback, driven by a real
websocket client as the page's script drives it (the page, the app started per connection, the cameras on
the screen, a view that changes nothing) and loaded in a real headless Chromium (Debian's, installed by
scripts/test.sh), whose screenshots of a running and a stopped agent are compared."""

from __future__ import annotations

import asyncio
import re
import subprocess
import sys
import time
import urllib.request

import pytest

from edgeagent.cli import main
from tests.notify.conftest import free_port
from tests.tui.sample_db import make_sample_db, write_config

ANSI = re.compile(r"\x1b\[[0-9;?]*[ -/]*[@-~]|\x1b[()][0-9A-B]|\x1b[=>]")


def _apps_of(cfg) -> list[str]:
    """The served dashboards (``--read-only`` apps) still running on ``cfg``."""
    out = subprocess.run(["ps", "-ww", "-eo", "pid,args"], capture_output=True, text=True).stdout.splitlines()
    return [line for line in out if f"--config {cfg}" in line and "--read-only" in line]


def _no_app_left(cfg) -> None:
    deadline = time.monotonic() + 15
    while _apps_of(cfg) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _apps_of(cfg), _apps_of(cfg)  # none orphaned when the server ends (one spun at 80 % CPU)


def _start(cfg, port):
    proc = subprocess.Popen([sys.executable, "-m", "edgeagent", "dashboard", "--config", str(cfg), "--serve", f"127.0.0.1:{port}"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2) as r:
                return proc, r.read().decode()
        except OSError:
            if proc.poll() is not None:
                raise AssertionError(proc.stdout.read().decode()) from None
            time.sleep(0.3)
    proc.kill()
    raise AssertionError("the dashboard server did not answer within 60 s")


async def _screen(port: int, keys: str = "", seconds: float = 25.0, want: tuple[str, ...] = ()) -> str:
    """Connect as the page's script does, optionally type ``keys``, and return the text drawn."""
    import aiohttp

    out: list[str] = []
    async with aiohttp.ClientSession() as session, session.ws_connect(f"http://127.0.0.1:{port}/ws?width=160&height=45") as ws:
        deadline = time.monotonic() + seconds
        sent = False
        while time.monotonic() < deadline:
            try:
                msg = await ws.receive(timeout=1.0)
            except TimeoutError:
                msg = None
            if msg is not None and msg.type == aiohttp.WSMsgType.BINARY:
                out.append(msg.data.decode("utf-8", "replace"))
            elif msg is not None and msg.type == aiohttp.WSMsgType.TEXT:
                out.append(msg.data)
            elif msg is not None and msg.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED, aiohttp.WSMsgType.ERROR):
                break
            text = ANSI.sub("", "".join(out))
            if keys and not sent and "crane-north" in text:
                await ws.send_json(["stdin", keys])
                sent = True
            if all(w in text for w in want) and (sent or not keys):
                break
    return ANSI.sub("", "".join(out))


def test_the_browser_view_serves_the_dashboard_read_only(tmp_path):
    db = tmp_path / "edgeagent.db"
    make_sample_db(db)
    cfg = write_config(tmp_path, db)
    import sqlite3

    con = sqlite3.connect(db)
    acked = con.execute("SELECT COUNT(*) FROM alarms WHERE acknowledged IS NOT NULL").fetchone()[0]
    con.close()
    port = free_port()
    proc, page = _start(cfg, port)
    try:
        assert "textual.js" in page and "edgeagent" in page
        text = asyncio.run(_screen(port, keys="a", want=("crane-north", "gate-ptz", "read-only view")))
        assert "crane-north" in text and "gate-ptz" in text  # the cameras of the database, on the page
        assert "read-only view" in text  # 'a' acknowledges nothing here
    finally:
        proc.terminate()
        proc.wait(20)
    _no_app_left(cfg)
    # Nothing acknowledged: the alarms are as the sample wrote them.
    import sqlite3

    con = sqlite3.connect(db)
    assert con.execute("SELECT COUNT(*) FROM alarms WHERE acknowledged IS NOT NULL").fetchone()[0] == acked
    con.close()


def test_serving_beyond_loopback_needs_allow_remote(tmp_path, capsys):
    db = tmp_path / "edgeagent.db"
    make_sample_db(db)
    cfg = write_config(tmp_path, db)
    assert main(["dashboard", "--config", str(cfg), "--serve", "0.0.0.0:8080"]) == 2
    assert "0.0.0.0 is not a loopback address" in capsys.readouterr().err
    assert main(["dashboard", "--config", str(cfg), "--serve", "nonsense"]) == 2
    assert "--serve 'nonsense'" in capsys.readouterr().err


@pytest.mark.parametrize("key", ["a", "e"])
def test_read_only_keys_say_why(tmp_path, key):
    from edgeagent.config import load_config
    from edgeagent.tui.app import DashboardApp
    from tests.tui.sample_db import NOW

    db = tmp_path / "edgeagent.db"
    make_sample_db(db)
    app = DashboardApp(load_config(write_config(tmp_path, db)), clock=lambda: NOW, refresh_s=None, read_only=True)

    async def run():
        async with app.run_test(size=(140, 40)) as pilot:
            await app.workers.wait_for_complete()
            await pilot.pause()
            await pilot.press(key)
            await pilot.pause()
            return str(app.query_one("#status-line").content)

    assert "read-only view" in asyncio.run(run())
    assert not (tmp_path / "state" / "exports").exists() or not any((tmp_path / "state" / "exports").iterdir())


async def _chromium_screenshot(url: str, out, tmp_path, wait_s: float = 12.0, on_shot=None) -> None:
    """Load ``url`` in headless Chromium (the probe's flags: no sandbox as root, no background networking)
    and save a screenshot after ``wait_s`` real seconds, through the DevTools protocol."""
    import base64
    import json
    from pathlib import Path

    import aiohttp

    port = free_port()
    chrome = subprocess.Popen(["chromium", "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                               "--disable-background-networking", "--disable-component-update", "--disable-sync",
                               f"--user-data-dir={tmp_path / 'chrome'}", "--window-size=1280,800",
                               f"--remote-debugging-port={port}", "--remote-allow-origins=*", url],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        pages = []
        for _ in range(150):
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/json", timeout=2) as r:
                    pages = [p for p in json.load(r) if p.get("type") == "page"]
                if pages:
                    break
            except OSError:
                pass
            await asyncio.sleep(0.2)
        assert pages, "Chromium's DevTools endpoint did not come up"
        await asyncio.sleep(wait_s)
        async with aiohttp.ClientSession() as session, session.ws_connect(pages[0]["webSocketDebuggerUrl"], max_msg_size=0) as ws:
            await ws.send_json({"id": 1, "method": "Page.captureScreenshot", "params": {"format": "png"}})
            while True:
                msg = json.loads((await ws.receive(timeout=30)).data)
                if msg.get("id") == 1:
                    Path(out).write_bytes(base64.b64decode(msg["result"]["data"]))
                    if on_shot is not None:
                        on_shot()  # while the page is still open
                    return
    finally:
        chrome.terminate()
        chrome.wait(20)


def test_the_page_in_chromium_draws_the_dashboard_and_tells_running_from_stopped(tmp_path):
    import cv2
    import numpy as np

    shots = {}
    for agent in ("running", "stopped"):
        folder = tmp_path / agent
        folder.mkdir()
        db = folder / "edgeagent.db"
        # The served app reads the real clock: the running agent's last beat a little ahead of it, so that it
        # is still fresh when Chromium has drawn the page; the stopped one's an hour old.
        make_sample_db(db, agent=agent, now=time.time() + (120.0 if agent == "running" else 0.0))
        port = free_port()
        cfg = write_config(folder, db)
        proc, _page = _start(cfg, port)
        def kill_server(cfg=cfg, proc=proc):
            assert len(_apps_of(cfg)) == 1  # the open page's own app
            proc.kill()  # even a server killed outright, its page still open, takes its apps with it
            proc.wait(20)

        try:
            asyncio.run(_chromium_screenshot(f"http://127.0.0.1:{port}/", folder / "shot.png", folder, on_shot=kill_server))
        finally:
            proc.kill()
            proc.wait(20)
        _no_app_left(cfg)
        shots[agent] = cv2.imread(str(folder / "shot.png"))[..., ::-1]
    for agent, img in shots.items():
        assert img is not None and img.shape[1] == 1280
        table = img[60:140, 10:1200].reshape(-1, 3)
        assert (table.max(axis=1) > 150).mean() > 0.02, agent  # the camera rows' text is drawn
    # The header bar says it in colour: green while the agent runs, red when it does not.
    run, stop = (np.median(shots[a][2:34].reshape(-1, 3), axis=0) for a in ("running", "stopped"))
    assert run[1] > run[0] + 40 and stop[0] > stop[1] + 40, (run, stop)
