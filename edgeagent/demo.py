"""The whole system on the synthetic site, in one command (``edgeagent demo``).

Steps, each cached under the demo's state directory so that a second run starts in seconds:

1. generate the synthetic site (``edgeagent sim generate``), once;
2. build the reference bundle from its UAV survey, georeferenced with the survey's GPS-like centres
   (``edgeagent survey build --georef``), once;
3. start a loopback RTSP server with one looping ffmpeg stream per crane camera;
4. start the daemon (``edgeagent run``) on a config rendered from ``configs/demo.toml``;
5. open the dashboard (or, ``--headless``, print a status line every few seconds) until the time is up
   or the user quits;
6. stop everything it started, export the site cloud and print the per-camera registration counts,
   the median inlier RMSE and the cloud's error against the ground truth.

The daemon and the dashboard run as child processes of the real CLI, exactly as a site PC runs them.

A bundle given with ``--reference`` need not sit in the simulator's frame (``survey build --gps`` puts its
origin at the GPS fixes' centroid, metres off): the site's area of interest and each crane camera's mast
and jib radius, which the simulator knows in its own frame, are carried into the bundle's frame, and the
exported cloud back, through the survey cameras' similarity (:mod:`edgeagent.bench.georef`), as an
installer measures the mast in the survey's frame. The demo's own bundle (built from the exact centres) is
in the simulator's frame: nothing moves.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import sqlite3
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from edgeagent.errors import BadInputError, EdgeAgentError

__all__ = ["DemoOptions", "DemoSummary", "run_demo", "render_config"]

log = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parents[1]
DEMO_TEMPLATE = REPO_ROOT / "configs" / "demo.toml"


@dataclass(frozen=True)
class DemoOptions:
    """What ``edgeagent demo`` was asked to do."""

    state_dir: Path = Path("state/demo")
    minutes: float = 2.0
    headless: bool = False
    pointmap: str = "none"  # none -> pnp; simulated -> 2dfm-ransac on the simulated pointmap model
    preset: str = "small"
    seed: int = 0
    status_every_s: float = 5.0
    #: A site made elsewhere (``sim generate``) instead of the cached preset, and its bundle.
    sim: Path | None = None
    reference: Path | None = None


@dataclass
class DemoSummary:
    """What the demo prints at the end (also its ``--json``)."""

    export_path: str = ""
    export_points: int = 0
    registrations: dict[str, dict[str, int]] = field(default_factory=dict)
    median_inlier_rmse_m: float | None = None
    cloud_error_vs_gt_m: dict[str, float] = field(default_factory=dict)
    method: str = "pnp"
    simulated_pointmap: bool = False
    timings_s: dict[str, float] = field(default_factory=dict)


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "edgeagent", *args]


def _run_step(title: str, argv: list[str]) -> None:
    print(f"demo: {title} ...", file=sys.stderr, flush=True)
    proc = subprocess.run(argv, stdin=subprocess.DEVNULL)
    if proc.returncode != 0:
        raise EdgeAgentError(f"demo: {title} failed (exit {proc.returncode}): {' '.join(argv[2:])}")


def ensure_site(opts: DemoOptions) -> Path:
    """Generate the synthetic site once (or take ``opts.sim``); return its folder."""
    if opts.sim is not None:
        if not (opts.sim / "sim.json").is_file():
            raise EdgeAgentError(f"--sim {opts.sim}: no sim.json there (make one with edgeagent sim generate --out {opts.sim})")
        return opts.sim
    sim_dir = opts.state_dir / f"sim-{opts.preset}-{opts.seed}"
    if not (sim_dir / "sim.json").is_file():
        tmp = sim_dir.with_name(sim_dir.name + ".partial")
        if tmp.exists():
            import shutil

            shutil.rmtree(tmp)
        _run_step(f"generating the synthetic site ({opts.preset} preset)", _cli("sim", "generate", "--out", str(tmp), "--preset", opts.preset, "--seed", str(opts.seed)))
        tmp.rename(sim_dir)
    else:
        print(f"demo: synthetic site cached in {sim_dir}", file=sys.stderr)
    return sim_dir


def ensure_reference(opts: DemoOptions, sim_dir: Path) -> Path:
    """Build the reference bundle once from the site's UAV survey (or take ``opts.reference``); return
    its folder."""
    if opts.reference is not None:
        if not (opts.reference / "reference.json").is_file():
            raise EdgeAgentError(f"--reference {opts.reference}: no reference.json there (build it with edgeagent survey build)")
        return opts.reference
    if opts.sim is not None:
        ref = opts.state_dir / f"reference-{opts.sim.resolve().name}"
    else:
        ref = opts.state_dir / f"reference-{opts.preset}-{opts.seed}"
    if not (ref / "reference.json").is_file():
        _run_step(
            "building the reference bundle from the UAV survey",
            # 4096 features without upsampling: ~5x faster extraction than COLMAP's defaults, and the
            # synthetic survey still registers every image (docs/survey.md).
            _cli("survey", "build", "--images", str(sim_dir / "survey" / "images"), "--out", str(ref), "--georef", str(sim_dir / "survey" / "gt" / "centres.csv"),
                 "--max-features", "4096", "--sift-first-octave", "0", "--overwrite"),
        )
    else:
        print(f"demo: reference bundle cached in {ref}", file=sys.stderr)
    return ref


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(value)


def site_georef(reference: Path, sim_dir: Path):
    """The :class:`~edgeagent.bench.georef.Georef` from the bundle's frame onto the simulator's
    (:func:`edgeagent.bench.georef.site_georef`; the identity for the demo's own bundle)."""
    from edgeagent.bench.georef import site_georef as georef_of

    return georef_of(reference, sim_dir)


def _in_bundle(cam: dict, georef) -> dict:
    """A crane camera entry's ``mast_xy`` (the axis at the camera's height) and ``jib_radius_m`` in the bundle's
    frame."""
    if georef is None or georef.identity or "mast_xy" not in cam:
        return cam
    from edgeagent.bench.georef import crane_in_bundle

    (x, y), radius = crane_in_bundle(cam["mast_xy"], float(cam.pop("_height_m", 0.0)), float(cam["jib_radius_m"]), georef)
    return {**cam, "mast_xy": [round(x, 4), round(y, 4)], "jib_radius_m": round(radius, 4)}


def render_config(template: dict, *, state_dir: Path, reference: Path, sim_dir: Path, cameras: list[dict], pointmap: str,
                  georef=None) -> str:
    """Render the demo's config: the template's settings with real paths, cameras and pointmap choice.
    ``georef``: the bundle -> simulator similarity (:func:`site_georef`; None: the same frame)."""
    table = {k: dict(v) for k, v in template.items() if isinstance(v, dict)}
    table.setdefault("site", {})
    table["site"]["state_dir"] = str(state_dir.resolve())
    table["site"]["reference"] = str(reference.resolve())
    # The synthetic site knows its own area of interest.
    sim_meta = json.loads((sim_dir / "sim.json").read_text())
    if sim_meta.get("site", {}).get("aoi"):
        aoi = tuple(float(v) for v in sim_meta["site"]["aoi"])
        if georef is not None and not georef.identity:
            from edgeagent.bench.georef import aoi_in_bundle

            aoi = tuple(round(float(v), 3) for v in aoi_in_bundle(aoi, georef))
        table["site"]["aoi"] = list(aoi)
    table.setdefault("pointmap", {})
    table.setdefault("registration", {})
    if pointmap == "simulated":
        table["pointmap"]["model"] = "simulated"
        table["pointmap"]["sim_dir"] = str(sim_dir.resolve())
        table["registration"]["method"] = "2dfm-ransac"
    else:
        table["pointmap"]["model"] = "none"
        table["registration"]["method"] = "pnp"
    lines = ["# Rendered by `edgeagent demo` from configs/demo.toml; edits are overwritten."]
    for section, values in table.items():
        lines.append(f"\n[{section}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in values.items()]
    for cam in cameras:
        cam = _in_bundle(dict(cam), georef)
        cam.pop("_height_m", None)
        lines.append("\n[[cameras]]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in cam.items()]
    return "\n".join(lines) + "\n"


def _demo_cameras(sim_dir: Path, urls: dict[str, str], interval_s: float) -> list[dict]:
    meta = json.loads((sim_dir / "sim.json").read_text())
    cams = []
    for cam in meta["cameras"]:
        name = cam["name"]
        entry = {"name": name, "url": urls[name], "mount": cam.get("mount", "fixed"), "interval_s": interval_s}
        if entry["mount"] == "crane":
            entry["mast_xy"] = list(cam["mast_xy"])
            entry["jib_radius_m"] = float(cam["radius_m"])
            entry["_height_m"] = float(cam.get("height_m", 0.0))  # where the axis is carried (render_config)
        cams.append(entry)
    return cams


def _status_line(db: Path) -> str:
    if not db.is_file():
        return "waiting for the daemon's database ..."
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=2)
        try:
            rows = con.execute(
                "SELECT camera, SUM(status = 'ok'), COUNT(*) FROM registrations GROUP BY camera ORDER BY camera"
            ).fetchall()
            states = dict(con.execute("SELECT camera, state FROM camera_state").fetchall())
            alarms = con.execute("SELECT COUNT(*) FROM alarms WHERE cleared IS NULL").fetchone()[0]
        finally:
            con.close()
    except sqlite3.Error as exc:
        return f"database busy ({exc})"
    parts = [f"{cam}: {states.get(cam, '?')} {ok}/{n} ok" for cam, ok, n in rows] or ["no registrations yet"]
    return " | ".join(parts) + f" | active alarms: {alarms}"


def _summarise(db: Path, summary: DemoSummary) -> None:
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5)
    try:
        for cam, ok, rejected, failed in con.execute(
            "SELECT camera, SUM(status='ok'), SUM(status='rejected'), SUM(status='failed') FROM registrations GROUP BY camera ORDER BY camera"
        ):
            summary.registrations[cam] = {"ok": ok or 0, "rejected": rejected or 0, "failed": failed or 0}
        rmse = sorted(r[0] for r in con.execute("SELECT inlier_rmse_m FROM registrations WHERE status='ok' AND inlier_rmse_m IS NOT NULL"))
    finally:
        con.close()
    if rmse:
        summary.median_inlier_rmse_m = float(rmse[len(rmse) // 2])


def cloud_error_vs_gt(cloud_path: Path, sim_dir: Path, georef=None) -> dict[str, float]:
    """Distances (m) from each exported point to the densest ground-truth cloud: mean, median, RMSE.
    ``georef``: the exported cloud's frame onto the simulator's (:func:`site_georef`; None: the same)."""
    import numpy as np
    from scipy.spatial import cKDTree

    from edgeagent.plyio import read_ply

    clouds = sorted((sim_dir / "gt").glob("cloud_*.ply"))
    if not clouds:
        return {}
    gt = read_ply(clouds[-1])[0].astype(np.float64)
    pts = read_ply(cloud_path)[0].astype(np.float64)
    if georef is not None:
        pts = georef.points(pts)
    if len(pts) == 0 or len(gt) == 0:
        return {}
    d, _ = cKDTree(gt).query(pts, workers=-1)
    return {"mean_m": float(d.mean()), "median_m": float(np.median(d)), "rmse_m": float(np.sqrt((d**2).mean())), "points": int(len(pts))}


def _stop(proc: subprocess.Popen | None, timeout: float = 15.0) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)


def run_demo(opts: DemoOptions) -> DemoSummary:
    """Run the demo end to end; every process it starts is stopped before it returns."""
    from edgeagent.capture.loopback import LoopbackRTSP

    if opts.pointmap not in ("none", "simulated"):
        raise BadInputError(f"--pointmap: expected 'none' or 'simulated', got {opts.pointmap!r}")
    summary = DemoSummary(method="2dfm-ransac" if opts.pointmap == "simulated" else "pnp", simulated_pointmap=opts.pointmap == "simulated")
    if summary.simulated_pointmap:
        print("demo: 2dfm-ransac on the SIMULATED pointmap model (ground truth + a documented error model, not a network)", file=sys.stderr)
    opts.state_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    sim_dir = ensure_site(opts)
    summary.timings_s["site"] = round(time.monotonic() - t0, 1)
    t1 = time.monotonic()
    ref = ensure_reference(opts, sim_dir)
    summary.timings_s["reference"] = round(time.monotonic() - t1, 1)
    georef = site_georef(ref, sim_dir)
    if not georef.identity:
        print(f"demo: {ref} is not in the simulator's frame ({georef.info.get('fit')}): the area of interest and the "
              "masts are carried into it, the exported cloud back for its error", file=sys.stderr)

    template = tomllib.loads(DEMO_TEMPLATE.read_text())
    run_dir = opts.state_dir / "run"
    run_dir.mkdir(exist_ok=True)
    db = run_dir / "edgeagent.db"
    with contextlib.suppress(FileNotFoundError):
        for suffix in ("", "-wal", "-shm"):
            Path(str(db) + suffix).unlink()
    meta = json.loads((sim_dir / "sim.json").read_text())
    videos = {c["name"]: sim_dir / "cameras" / c["name"] / "video.mp4" for c in meta["cameras"]}
    interval = float(template.get("demo", {}).get("interval_s", 10.0))
    template.pop("demo", None)
    agent = dashboard = None
    print(f"demo: starting the loopback RTSP server with {len(videos)} camera stream(s)", file=sys.stderr)
    with LoopbackRTSP(videos, log_dir=run_dir) as rtsp:
        urls = {name: rtsp.url(name, user="demo", password="demo-password") for name in videos}
        config = run_dir / "demo.toml"
        config.write_text(render_config(template, state_dir=run_dir, reference=ref, sim_dir=sim_dir, cameras=_demo_cameras(sim_dir, urls, interval), pointmap=opts.pointmap,
                                         georef=georef))
        os.chmod(config, 0o600)
        try:
            print(f"demo: starting the daemon: edgeagent run --config {config}", file=sys.stderr)
            agent_log = open(run_dir / "agent.log", "w")  # noqa: SIM115 - closed below
            agent = subprocess.Popen(_cli("run", "--config", str(config)), stdin=subprocess.DEVNULL, stdout=agent_log, stderr=subprocess.STDOUT, start_new_session=True)
            deadline = time.monotonic() + opts.minutes * 60
            if not opts.headless and sys.stdin.isatty() and sys.stdout.isatty():
                dashboard = subprocess.Popen(_cli("dashboard", "--config", str(config)))
                while time.monotonic() < deadline and dashboard.poll() is None and agent.poll() is None:
                    time.sleep(0.5)
            else:
                next_line = 0.0
                while time.monotonic() < deadline and agent.poll() is None:
                    if time.monotonic() >= next_line:
                        left = max(0, int(deadline - time.monotonic()))
                        tag = " [simulated pointmap]" if summary.simulated_pointmap else ""
                        print(f"demo{tag} {left:4d}s left | {_status_line(db)}", file=sys.stderr, flush=True)
                        next_line = time.monotonic() + opts.status_every_s
                    time.sleep(0.5)
            if agent.poll() is not None:
                raise EdgeAgentError(f"demo: the daemon exited with code {agent.returncode}; see {run_dir / 'agent.log'}")
        finally:
            _stop(dashboard)
            _stop(agent)
            if agent is not None:
                agent_log.close()
    if not db.is_file():
        raise EdgeAgentError(f"demo: the daemon wrote no database; see {run_dir / 'agent.log'}")
    _summarise(db, summary)
    out = opts.state_dir / "site_cloud.ply"
    proc = subprocess.run(_cli("export", "--config", str(config), "--out", str(out), "--json"), capture_output=True, text=True, stdin=subprocess.DEVNULL)
    if proc.returncode == 0:
        result = json.loads(proc.stdout)
        summary.export_path = str(out)
        summary.export_points = int(result.get("point_count", 0))
        summary.cloud_error_vs_gt_m = cloud_error_vs_gt(out, sim_dir, georef)
    else:
        print(f"demo: export failed: {proc.stderr.strip()}", file=sys.stderr)
    summary.timings_s["total"] = round(time.monotonic() - t0, 1)
    return summary


def format_summary(s: DemoSummary) -> str:
    lines = [f"method: {s.method}" + (" (SIMULATED pointmap model)" if s.simulated_pointmap else "")]
    for cam, counts in s.registrations.items():
        lines.append(f"  {cam}: {counts['ok']} ok, {counts['rejected']} rejected, {counts['failed']} failed")
    if not s.registrations:
        lines.append("  no registrations were made")
    if s.median_inlier_rmse_m is not None:
        lines.append(f"median inlier RMSE: {s.median_inlier_rmse_m:.3f} m")
    if s.export_path:
        lines.append(f"site cloud: {s.export_path} ({s.export_points} points)")
    if s.cloud_error_vs_gt_m:
        e = s.cloud_error_vs_gt_m
        lines.append(f"error against ground truth: mean {e['mean_m']:.3f} m, median {e['median_m']:.3f} m, RMSE {e['rmse_m']:.3f} m")
    lines.append("timings: " + ", ".join(f"{k} {v:.0f} s" for k, v in s.timings_s.items()))
    return "\n".join(lines)
