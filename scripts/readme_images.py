"""Make the README's pictures from a real run: the dashboard on a live database and the exported cloud.

    .venv/bin/python scripts/readme_images.py --config state/demo/run/demo.toml \
        --cloud state/demo/site_cloud.ply --out docs/img

The dashboard picture is Textual's own SVG screenshot turned into PNG by ``rsvg-convert`` (Debian:
librsvg2-bin). The cloud picture is a z-buffered splat of the exported points seen from an oblique
virtual camera (no display needed).
"""

from __future__ import annotations

import argparse
import asyncio
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np


async def _dashboard_svg(config: Path, size: tuple[int, int]) -> str:
    from edgeagent.config import load_config
    from edgeagent.tui.app import DashboardApp

    app = DashboardApp(load_config(config), refresh_s=None)
    async with app.run_test(size=size) as pilot:
        await app.workers.wait_for_complete()
        await pilot.pause()
        await pilot.press("down")
        await pilot.press("up")
        await pilot.press("w", "w")  # plots over the last hour (24 h -> 7 d -> 1 h): a demo runs minutes
        # The selected camera's plots and view are read by the poll the selection asks for: wait for them.
        for _ in range(500):
            await app.workers.wait_for_complete()
            if app.detail is not None and app.detail.camera == app.selected and app.detail.window == "1 h":
                break
            await pilot.pause(0.02)
        await pilot.pause()
        return app.export_screenshot()


def dashboard_png(config: Path, out: Path, size: tuple[int, int] = (150, 42)) -> Path:
    if shutil.which("rsvg-convert") is None:
        raise SystemExit("rsvg-convert not found: apt-get install librsvg2-bin")
    with tempfile.TemporaryDirectory() as tmp:
        svg = Path(tmp) / "dashboard.svg"
        svg.write_text(asyncio.run(_dashboard_svg(config, size)))
        subprocess.run(["rsvg-convert", "-w", "1600", str(svg), "-o", str(out)], check=True)
    return out


def cloud_png(ply: Path, out: Path, width: int = 1600, height: int = 900) -> Path:
    """Render an exported site cloud (site frame, z up) from an oblique viewpoint to a PNG."""
    import cv2
    import open3d as o3d

    pcd = o3d.io.read_point_cloud(str(ply))
    pts = np.asarray(pcd.points)
    rgb = (np.asarray(pcd.colors) * 255).astype(np.uint8) if pcd.has_colors() else np.full((len(pts), 3), 200, np.uint8)
    if len(pts) == 0:
        raise SystemExit(f"{ply}: no points")
    centre = np.median(pts, axis=0)
    extent = np.percentile(np.linalg.norm(pts[:, :2] - centre[:2], axis=1), 95)
    eye = centre + np.array([-1.1, -1.3, 1.0]) * max(extent, 5.0)
    fwd = (centre - eye) / np.linalg.norm(centre - eye)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    cam = (pts - eye) @ np.stack([right, down, fwd], axis=1)
    f = 0.9 * width
    keep = cam[:, 2] > 0.5
    cam, col = cam[keep], rgb[keep]
    u = np.round(f * cam[:, 0] / cam[:, 2] + width / 2).astype(int)
    v = np.round(f * cam[:, 1] / cam[:, 2] + height / 2).astype(int)
    img = np.full((height, width, 3), 24, np.uint8)
    zbuf = np.full((height, width), np.inf)
    order = np.argsort(-cam[:, 2])  # far to near: nearer points overwrite
    for du in (0, 1):
        for dv in (0, 1):
            uu, vv = u[order] + du, v[order] + dv
            ok = (uu >= 0) & (uu < width) & (vv >= 0) & (vv < height)
            img[vv[ok], uu[ok]] = col[order][ok]
            zbuf[vv[ok], uu[ok]] = cam[order][ok, 2]
    cv2.imwrite(str(out), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", type=Path, required=True)
    p.add_argument("--cloud", type=Path, required=True)
    p.add_argument("--out", type=Path, default=Path("docs/img"))
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    print(dashboard_png(args.config, args.out / "dashboard.png"))
    print(cloud_png(args.cloud, args.out / "site_cloud.png"))


if __name__ == "__main__":
    main()
