"""Render the dashboard on the store fixture database to an SVG and a PNG (for the README).

    .venv/bin/python -m tests.tui.screenshot docs/img/dashboard.png

Needs ``rsvg-convert`` (Debian: librsvg2-bin) to turn Textual's SVG screenshot into the PNG.
"""

from __future__ import annotations

import asyncio
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from edgeagent.config import load_config
from edgeagent.tui.app import DashboardApp
from tests.fixtures.store import FILLED_NOW, build_filled_db
from tests.tui.sample_db import FILLED_CRANE_TOML, write_config


async def _render(app: DashboardApp, size: tuple[int, int]) -> str:
    async with app.run_test(size=size) as pilot:
        await app.workers.wait_for_complete()
        await pilot.pause()
        await pilot.press("down")
        await pilot.press("up")
        await pilot.pause()
        return app.export_screenshot()


def main(out: str = "docs/img/dashboard.png", size: tuple[int, int] = (140, 40)) -> Path:
    png = Path(out)
    png.parent.mkdir(parents=True, exist_ok=True)
    if shutil.which("rsvg-convert") is None:
        sys.exit("rsvg-convert not found: apt-get install librsvg2-bin")
    with tempfile.TemporaryDirectory() as tmp:
        db = build_filled_db(Path(tmp) / "edgeagent.db")
        app = DashboardApp(load_config(write_config(Path(tmp), db, cameras=FILLED_CRANE_TOML)),
                           clock=lambda: FILLED_NOW, refresh_s=None)
        svg = Path(tmp) / "dashboard.svg"
        svg.write_text(asyncio.run(_render(app, size)))
        subprocess.run(["rsvg-convert", "-w", "1600", str(svg), "-o", str(png)], check=True)
    return png


if __name__ == "__main__":
    print(main(*sys.argv[1:2]))
