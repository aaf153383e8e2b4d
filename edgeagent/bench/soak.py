"""edgeagent bench soak: the daemon on several cameras: missed ticks, end-to-end latency, CPU per frame, RSS.

The real daemon (:class:`edgeagent.daemon.Agent`, in this process) runs for ``--minutes`` on ``--cameras``
streams of the simulated site's camera videos, served by the loopback RTSP server
(:class:`edgeagent.capture.loopback.LoopbackRTSP`) exactly as a site PC would receive them: one mount
per sim camera (one ffmpeg pusher each, standing in for the cameras), and camera ``cam<i>`` reads mount
``i mod <sim cameras>`` (the server shares a mount between its clients), so that eight cameras do not
need eight 1080p encoders on the machine under test. Every
``--sample-s`` seconds it records the resident memory of the daemon and of its grabber processes (the
loopback server and ffmpeg pushers, which stand in for the cameras, are not counted), the
database size (file + WAL) and the registration count. Retention runs every ``--retention-s`` with
``--keep-clouds``, so a flat database size means retention keeps up.

Figures: ticks due and missed (skipped by the scheduler, by reason: ``busy``, ``stale``, ``late``), the
end-to-end latency per frame (tick due to stored row, p50/p95), the achieved interval per camera, CPU
seconds per registered frame (daemon plus its grabber processes), RSS growth after warm-up (goal < 50 MB),
database size at the end vs its maximum, ticks that found no new frame, per-stage latency percentiles
(ms), registrations per status; with ``--densify mvs`` (the daemon's default) the dense queue's figures:
capture to stored dense cloud (p50/p95), the achieved and longest interval between a camera's dense
clouds, CPU seconds per densified frame and the frames it skipped by reason. ``--json F`` writes the headline figures with exactly the keys
:data:`JSON_KEYS`; ``--details F`` everything. ``--find-capacity`` raises the camera count from
``--cameras`` by one per run until a run misses a tick (or, densifying, leaves a camera without a dense
cloud for longer than ``--dense-every``), and reports the largest count that kept up.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from edgeagent.bench.methods import daemon_path
from edgeagent.config import RegistrationConfig

HELP = "the daemon on several cameras: missed ticks, end-to-end latency, CPU per frame, RSS; --find-capacity"

#: The keys of ``--json``'s object (``latency_ms`` holds ``p50`` and ``p95``).
JSON_KEYS = ("cameras", "interval_s", "minutes", "densify", "ticks", "missed", "latency_ms", "cpu_s_per_frame",
             "rss_growth_mb", "rss_anon_growth_mb", "dense_latency_ms", "dense_per_camera_s", "densify_cpu_s_per_frame")


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--minutes", type=float, default=10.0, help="how long the daemon runs (default 10)")
    p.add_argument("--cameras", type=int, default=3, help="camera streams (the sim's videos, reused round-robin)")
    p.add_argument("--interval", type=float, default=10.0, metavar="S", help="seconds between registrations of a camera")
    p.add_argument("--preset", choices=["tiny", "small"], default="tiny", help="simulator preset (generated and cached)")
    p.add_argument("--sim", metavar="DIR", help="an existing simulated site instead of the cached preset")
    p.add_argument("--reference", metavar="REF", help="its reference bundle (default: built from the sim and cached)")
    p.add_argument("--keep-clouds", type=int, default=5, help="storage.keep_clouds during the soak")
    p.add_argument("--retention-s", type=float, default=60.0, help="storage.retention_interval_s during the soak")
    p.add_argument("--sample-s", type=float, default=10.0, help="seconds between RSS/database samples")
    p.add_argument("--warmup-s", type=float, default=120.0, help="RSS growth is measured from this point on")
    p.add_argument("--state-dir", metavar="DIR", help="where the soak's database goes (default: a fresh temp folder)")
    p.add_argument("--cache", metavar="DIR", help="cache of generated sites and bundles (as bench registration)")
    p.add_argument("--densify", choices=["none", "mvs"], default=RegistrationConfig.densify,
                   help=f"registration.densify during the soak (default {RegistrationConfig.densify!r}, the daemon's)")
    p.add_argument("--dense-every", type=float, default=60.0, metavar="S",
                   help="--find-capacity, densifying: a count keeps up only while every camera gets a dense cloud "
                        "at least every S seconds (default 60)")
    p.add_argument("--workers", type=int, default=0, help="registration.workers (0 = one per CPU)")
    p.add_argument("--keyframes", type=int, default=RegistrationConfig.keyframes, metavar="N",
                   help=f"registration.keyframes during the soak (default {RegistrationConfig.keyframes}, the daemon's; 0 = off)")
    p.add_argument("--find-capacity", action="store_true",
                   help="repeat the soak with one more camera each time until ticks are missed; report the largest count that kept up")
    p.add_argument("--max-cameras", type=int, default=16, help="--find-capacity stops here (default 16)")
    p.add_argument("--json", metavar="FILE", help="write the headline figures as JSON (keys: " + ", ".join(JSON_KEYS) + ")")
    p.add_argument("--details", metavar="FILE", help="write every figure (samples, per camera, per stage) as JSON")


def build_parser_defaults() -> dict[str, Any]:
    """The command's option defaults (``--densify`` follows the daemon's config default)."""
    p = argparse.ArgumentParser()
    configure(p)
    return vars(p.parse_args([]))


def rss_mb(pid: int, field: str = "VmRSS") -> float:
    """Resident memory of process ``pid`` (MB, from /proc/PID/status): ``VmRSS`` (all of it), ``RssAnon``
    (anonymous: the heap, what a leak grows) or ``RssFile`` (file-backed pages: the bundle's memory-mapped
    ``features.npz`` and the libraries, which the kernel can drop and read again); 0 when it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(f"{field}:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def child_pids(pid: int) -> list[int]:
    """Direct children of ``pid`` (the grabber processes of the daemon)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (from /proc); 0 when it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def db_size_mb(db: Path) -> float:
    """Size of the database file plus its WAL (MB)."""
    total = 0
    for suffix in ("", "-wal"):
        p = Path(str(db) + suffix)
        if p.exists():
            total += p.stat().st_size
    return total / 1e6


def _mount_toml(cam: dict[str, Any], georef: Any = None) -> str:
    """The sim camera's mount as [[cameras]] keys (crane cameras: mast position and radius, carried into the
    bundle's frame through ``georef`` (:func:`~edgeagent.bench.georef.crane_in_bundle`; a GPS bundle sits
    tens of metres off the simulator's frame, and the mast there raised a false ``pose_drift``); a ``ptz``
    camera stays ``ptz``: as ``fixed`` its panning raised a false ``pose_drift``)."""
    from edgeagent.bench.georef import crane_in_bundle

    mount = cam.get("mount", "fixed")
    radius = cam.get("radius_m", cam.get("radius"))
    if mount == "crane" and "mast_xy" in cam and radius:
        (x, y), r = crane_in_bundle(cam["mast_xy"], float(cam.get("height_m", 0.0)), float(radius), georef)
        return f'mount = "crane"\nmast_xy = [{x:.4f}, {y:.4f}]\njib_radius_m = {r:.4f}\n'
    if mount == "ptz":
        return 'mount = "ptz"\n'
    return 'mount = "fixed"\n'


def summarise(samples: list[dict[str, float]], warmup_s: float) -> dict[str, Any]:
    """RSS and database-size figures from the samples (pure: tested without a daemon).

    ``samples``: dicts with ``t`` (s since start), ``rss_mb`` (daemon), ``children_rss_mb``, ``db_mb``, and
    optionally ``rss_anon_mb`` / ``rss_file_mb`` (the daemon's RSS split, :func:`rss_mb`).
    After ``warmup_s`` (bundle, descriptors, libraries and every thread's allocator arenas are in by
    then) RSS growth is the median of the last quarter of the samples minus the median of the first
    quarter: a registration in flight adds ~100 MB for a few seconds, and a single sample would measure
    that instead of a leak. The slope (MB per hour, least squares) covers the same samples. The same
    growth of the anonymous and the file-backed parts says which grew: the bundle's ``features.npz`` is
    memory-mapped, so each survey image a camera matches for the first time adds its descriptors' pages
    to RSS (up to the file's size, 75 MB on the small site) without a byte of heap.
    """
    import numpy as np

    if not samples:
        return {}
    after = [s for s in samples if s["t"] >= warmup_s] or samples[-1:]
    t = np.array([s["t"] for s in after])
    rss = np.array([s["rss_mb"] for s in after])
    total = np.array([s["rss_mb"] + s["children_rss_mb"] for s in after])
    slope = float(np.polyfit(t / 3600.0, total, 1)[0]) if len(after) >= 3 and np.ptp(t) > 0 else 0.0
    q = max(1, len(after) // 4)
    parts = {}
    for part in ("rss_anon", "rss_file"):
        if all(f"{part}_mb" in s for s in after):
            v = np.array([s[f"{part}_mb"] for s in after])
            parts[f"{part}_growth_mb"] = round(float(np.median(v[-q:]) - np.median(v[:q])), 1)
    dbs = [s["db_mb"] for s in samples]
    half = dbs[len(dbs) // 2 :]
    return {
        "rss_start_mb": round(samples[0]["rss_mb"], 1),
        "rss_after_warmup_mb": round(float(rss[0]), 1),
        "rss_end_mb": round(float(rss[-1]), 1),
        "rss_max_mb": round(max(s["rss_mb"] for s in samples), 1),
        "rss_growth_mb": round(float(np.median(rss[-q:]) - np.median(rss[:q])), 1),
        "rss_with_grabbers_growth_mb": round(float(np.median(total[-q:]) - np.median(total[:q])), 1),
        **parts,
        "rss_with_grabbers_slope_mb_per_h": round(slope, 1),
        "db_mb_max": round(max(dbs), 3),
        "db_mb_end": round(dbs[-1], 3),
        "db_mb_second_half_range": round(max(half) - min(half), 3) if half else 0.0,
    }


def run_soak(
    minutes: float,
    cameras: int,
    sim_dir: Path,
    reference: Path,
    state_dir: Path,
    *,
    interval_s: float = 10.0,
    keep_clouds: int = 5,
    retention_s: float = 60.0,
    sample_s: float = 10.0,
    warmup_s: float = 120.0,
    densify: str = "none",
    workers: int = 0,
    keyframes: int = RegistrationConfig.keyframes,
    progress: bool = True,
) -> dict[str, Any]:
    """Run the daemon for ``minutes`` on ``cameras`` loopback streams; return the figures (see module doc)."""
    from edgeagent.capture.loopback import LoopbackRTSP
    from edgeagent.config import parse_config
    from edgeagent.daemon import Agent
    from edgeagent.store.db import Store

    meta = json.loads((sim_dir / "sim.json").read_text())
    sim_cams = meta["cameras"]
    n_mounts = min(cameras, len(sim_cams))
    streams = {sim_cams[j]["name"]: sim_dir / "cameras" / sim_cams[j]["name"] / "video.mp4" for j in range(n_mounts)}
    source = {f"cam{i + 1}": sim_cams[i % len(sim_cams)] for i in range(cameras)}
    state_dir.mkdir(parents=True, exist_ok=True)
    db = state_dir / "edgeagent.db"
    for suffix in ("", "-wal", "-shm"):
        Path(str(db) + suffix).unlink(missing_ok=True)
    samples: list[dict[str, float]] = []
    cpu: dict[int, float] = {}  # pid -> CPU seconds at its last sample (grabbers come and go)
    from edgeagent.bench.georef import site_georef

    georef = site_georef(reference, sim_dir)  # the masts are the simulator's, the config the bundle's frame
    with LoopbackRTSP(streams, log_dir=state_dir / "rtsp-logs") as rtsp:
        cams = "".join(
            f'\n[[cameras]]\nname = "{name}"\nurl = "{rtsp.url(sc["name"], user="soak", password="soak-password")}"\n'
            f"interval_s = {interval_s}\n{_mount_toml(sc, georef)}"
            for name, sc in source.items()
        )
        text = (
            f'[site]\nname = "soak"\nstate_dir = "{state_dir}"\nreference = "{reference}"\n'
            f'[registration]\nmethod = "pnp"\nmin_inliers = 20\ndensify = "{densify}"\nworkers = {int(workers)}\n'
            f"keyframes = {int(keyframes)}\n"
            f"[storage]\nkeep_clouds = {keep_clouds}\nretention_interval_s = {retention_s}\n{cams}"
        )
        cfg = parse_config(text, "<soak>")
        agent = Agent(cfg)
        t_start = time.monotonic()
        agent.initialise()
        pid = os.getpid()
        cpu0 = cpu_s(pid)
        t_run = time.monotonic()
        agent.start()
        try:
            end = t_run + minutes * 60.0
            next_sample = t_start
            while time.monotonic() < end:
                now = time.monotonic()
                if now >= next_sample:
                    # The daemon's own children are its grabbers; the loopback server and pushers stand in
                    # for the cameras and are not counted.
                    kids = [k for k in child_pids(pid) if k not in set(rtsp.pids)]
                    for k in kids:
                        cpu[k] = max(cpu.get(k, 0.0), cpu_s(k))
                    regs = sum(sum(c["registrations"].values()) for c in agent.camera_counters().values())
                    sample = {
                        "t": round(now - t_start, 1),
                        "rss_mb": round(rss_mb(pid), 1),
                        "rss_anon_mb": round(rss_mb(pid, "RssAnon"), 1),
                        "rss_file_mb": round(rss_mb(pid, "RssFile"), 1),
                        "children_rss_mb": round(sum(rss_mb(k) for k in kids), 1),
                        "grabbers": len(kids),
                        "db_mb": round(db_size_mb(db), 3),
                        "registrations": regs,
                    }
                    samples.append(sample)
                    if progress:
                        left = max(0, int(end - now))
                        sys.stderr.write(
                            f"\rsoak {cameras} cams {left:5d}s left | rss {sample['rss_mb']:.0f} MB (+{sample['children_rss_mb']:.0f} MB in "
                            f"{len(kids)} grabbers) | db {sample['db_mb']:.2f} MB | {regs} registrations   "
                        )
                        sys.stderr.flush()
                    next_sample = now + sample_s
                time.sleep(0.5)
            for k in child_pids(pid):
                if k not in set(rtsp.pids):
                    cpu[k] = max(cpu.get(k, 0.0), cpu_s(k))
            daemon_cpu = cpu_s(pid) - cpu0
            counters = agent.camera_counters()
        finally:
            if progress:
                sys.stderr.write("\n")
            t0 = time.monotonic()
            agent.stop()
            stop_s = time.monotonic() - t0
    with Store.open(db, readonly=True) as store:
        counts = store.counts()
    statuses: dict[str, int] = {}
    skipped: dict[str, int] = {}
    for c in counters.values():
        for k, v in c["registrations"].items():
            statuses[k] = statuses.get(k, 0) + v
        for k, v in c.get("skipped", {}).items():
            skipped[k] = skipped.get(k, 0) + v
    frames = sum(statuses.values())
    lat = agent.metrics.latencies_ms
    e2e = list(lat.get("e2e", []))
    memory = summarise(samples, warmup_s)
    grabbers_cpu = sum(cpu.values())
    return {
        "minutes": minutes,
        "cameras": cameras,
        "interval_s": interval_s,
        "densify": densify,
        "keyframes": int(keyframes),
        "path": daemon_path("pnp", densify),  # the label of bench/methods.py
        "workers": agent.ticks.workers if agent.ticks is not None else None,
        "keep_clouds": keep_clouds,
        "retention_interval_s": retention_s,
        "sim": str(sim_dir),
        "memory_and_db": memory,
        # Ticks that came due; missed = skipped by the scheduler (busy, stale, late), never run.
        "ticks": sum(c["ticks"] for c in counters.values()) + sum(skipped.values()),
        "ticks_run": sum(c["ticks"] for c in counters.values()),
        "missed_ticks": sum(c["missed"] for c in counters.values()),
        "missed_by_reason": skipped,
        "no_frame_ticks": sum(c["no_frame"] for c in counters.values()),
        "registrations": statuses,
        "e2e_ms": _percentiles(e2e),
        "achieved_interval_s": {n: c.get("achieved_interval_s") for n, c in counters.items()},
        "cpu_s": {"daemon": round(daemon_cpu, 1), "grabbers": round(grabbers_cpu, 1)},
        "cpu_s_per_frame": round((daemon_cpu + grabbers_cpu) / frames, 3) if frames else None,
        "rows_at_end": counts,
        "store_failures": agent.metrics.store_failures,
        "registrations_lost": agent.metrics.registrations_lost,
        "watchdog_skipped": agent.metrics.watchdog_skipped,
        "latency_ms": agent.metrics.percentiles(),
        "dense": _dense_figures(agent, counters),
        "stop_s": round(stop_s, 2),
        "per_camera": counters,
        "samples": samples,
    }


def _dense_figures(agent: Any, counters: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """The dense queue's figures (None when the soak did not densify)."""
    if agent.dense is None:
        return None
    fig = agent.dense.figures()
    skipped: dict[str, int] = {}
    for c in counters.values():
        for k, v in c.get("dense", {}).get("skipped", {}).items():
            skipped[k] = skipped.get(k, 0) + v
    return {
        "latency_ms": fig["latency_ms"],
        "cpu_s_per_frame": fig["cpu_s_per_frame"],
        "clouds": sum(c.get("dense", {}).get("done", 0) for c in counters.values()),
        "per_camera_s": {n: {"achieved": c.get("dense", {}).get("achieved_interval_s"),
                             "max": c.get("dense", {}).get("max_interval_s")} for n, c in counters.items()},
        "skipped": skipped,
    }


def _percentiles(values: list[float]) -> dict[str, float | None]:
    import numpy as np

    if not values:
        return {"p50": None, "p95": None, "max": None, "n": 0}
    a = np.asarray(values, np.float64)
    return {"p50": round(float(np.percentile(a, 50)), 1), "p95": round(float(np.percentile(a, 95)), 1),
            "max": round(float(a.max()), 1), "n": len(a)}


def headline(doc: dict[str, Any]) -> dict[str, Any]:
    """The ``--json`` object: exactly :data:`JSON_KEYS` (``latency_ms`` = end-to-end p50/p95, ms)."""
    e2e = doc.get("e2e_ms", {})
    dense = doc.get("dense")
    return {
        "cameras": doc["cameras"],
        "interval_s": doc["interval_s"],
        "minutes": doc["minutes"],
        "densify": doc.get("densify"),
        "ticks": doc["ticks"],
        "missed": doc["missed_ticks"],
        "latency_ms": {"p50": e2e.get("p50"), "p95": e2e.get("p95")},
        "cpu_s_per_frame": doc.get("cpu_s_per_frame"),
        "rss_growth_mb": doc.get("memory_and_db", {}).get("rss_growth_mb"),
        "rss_anon_growth_mb": doc.get("memory_and_db", {}).get("rss_anon_growth_mb"),
        "dense_latency_ms": (dense or {}).get("latency_ms"),
        "dense_per_camera_s": (dense or {}).get("per_camera_s"),
        "densify_cpu_s_per_frame": (dense or {}).get("cpu_s_per_frame"),
    }


def kept_up(doc: dict[str, Any], dense_every_s: float | None = None) -> bool:
    """Whether a soak run kept up: no missed sparse tick and, when ``dense_every_s`` is given and the run
    densified, every camera had dense clouds no further apart than that (and at least two). Pure."""
    if doc["missed_ticks"] > 0:
        return False
    dense = doc.get("dense")
    if dense_every_s is None or not dense:
        return True
    return all(v.get("max") is not None and v["max"] <= dense_every_s for v in dense["per_camera_s"].values())


def capacity(runs: list[dict[str, Any]], dense_every_s: float | None = None) -> int:
    """The largest camera count among ``runs`` that kept up (:func:`kept_up`) while every smaller count kept
    up too (0 when the first did not). Pure."""
    best = 0
    for doc in sorted(runs, key=lambda d: d["cameras"]):
        if not kept_up(doc, dense_every_s):
            break
        best = doc["cameras"]
    return best


def format_report(doc: dict[str, Any]) -> str:
    """Human-readable summary of :func:`run_soak`'s figures."""
    m = doc.get("memory_and_db", {})
    e2e = doc.get("e2e_ms", {})
    ach = ", ".join(f"{n} {v:.2f} s" if v is not None else f"{n} -" for n, v in doc.get("achieved_interval_s", {}).items())
    lines = [
        f"soak: {doc['minutes']:g} min, {doc['cameras']} cameras every {doc['interval_s']:g} s, {doc.get('workers')} workers, "
        f"densify {doc.get('densify')}, keyframes {doc.get('keyframes', '-')}, keep_clouds {doc['keep_clouds']}",
        f"  ticks {doc['ticks']}, missed {doc['missed_ticks']} {doc.get('missed_by_reason', {})}, without a new frame "
        f"{doc['no_frame_ticks']}; registrations {doc['registrations']}",
        f"  end-to-end per frame (tick due -> stored row): p50 {e2e.get('p50')} ms, p95 {e2e.get('p95')} ms, max {e2e.get('max')} ms",
        f"  achieved interval: {ach}",
        f"  CPU {doc.get('cpu_s_per_frame')} s per frame (daemon {doc.get('cpu_s', {}).get('daemon')} s + grabbers "
        f"{doc.get('cpu_s', {}).get('grabbers')} s)",
        f"  RSS daemon {m.get('rss_start_mb')} MB at start, {m.get('rss_after_warmup_mb')} -> {m.get('rss_end_mb')} MB after "
        f"warm-up (max {m.get('rss_max_mb')}); growth {m.get('rss_growth_mb')} MB (median last vs first quarter: "
        f"anonymous {m.get('rss_anon_growth_mb')} MB, file-backed {m.get('rss_file_growth_mb')} MB), "
        f"with grabbers {m.get('rss_with_grabbers_growth_mb')} MB, slope {m.get('rss_with_grabbers_slope_mb_per_h')} MB/h",
        f"  database max {m.get('db_mb_max')} MB, end {m.get('db_mb_end')} MB, range over the second half {m.get('db_mb_second_half_range')} MB",
        f"  store failures {doc['store_failures']}, registrations lost {doc.get('registrations_lost', 0)}, watchdog skipped {doc['watchdog_skipped']}, stop took {doc['stop_s']} s",
        "  latency ms (p50 / p90 / p99 / max, n):",
    ]
    dense = doc.get("dense")
    if dense:
        per = ", ".join(f"{n} {v['achieved']:.1f}/{v['max']:.1f} s" if v.get("max") is not None else f"{n} -"
                        for n, v in dense["per_camera_s"].items())
        lines[5:5] = [
            f"  dense: {dense['clouds']} clouds; capture -> stored dense cloud {dense['latency_ms']}; "
            f"{dense['cpu_s_per_frame']} CPU-s per densified frame; skipped {dense['skipped']}",
            f"  dense interval per camera (median/longest): {per}",
        ]
    for stage, p in doc.get("latency_ms", {}).items():
        lines.append(f"    {stage:14s} {p['p50']:9.1f} {p['p90']:9.1f} {p['p99']:9.1f} {p['max']:9.1f}  {p['n']}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    import tempfile

    from edgeagent.bench.registration import _cache_dir, ensure_reference, ensure_sim
    from edgeagent.errors import BadInputError
    from edgeagent.logs import setup_logging

    if args.minutes <= 0 or args.cameras < 1:
        raise BadInputError("--minutes must be > 0 and --cameras >= 1")
    if args.interval <= 0:
        raise BadInputError(f"--interval must be > 0 seconds, got {args.interval!r}")
    if args.find_capacity and args.max_cameras < args.cameras:
        raise BadInputError(f"--max-cameras ({args.max_cameras}) must be >= --cameras ({args.cameras})")
    cache = _cache_dir(args.cache)
    sim_dir = Path(args.sim) if args.sim else ensure_sim(args.preset, 0, cache)
    reference = Path(args.reference) if args.reference else ensure_reference(sim_dir, cache)
    state = Path(args.state_dir) if args.state_dir else Path(tempfile.mkdtemp(prefix="edgeagent-soak-"))
    # The daemon's per-frame INFO lines would bury the progress line.
    setup_logging("WARNING")
    command = "edgeagent bench soak " + " ".join(sys.argv[3:]) if len(sys.argv) > 3 else "edgeagent bench soak"
    kw = dict(interval_s=args.interval, keep_clouds=args.keep_clouds, retention_s=args.retention_s,
              sample_s=args.sample_s, warmup_s=args.warmup_s, densify=args.densify, workers=args.workers,
              keyframes=args.keyframes)
    if not args.find_capacity:
        doc = run_soak(args.minutes, args.cameras, sim_dir, reference, state, **kw)
        doc["command"] = command
        print(format_report(doc), file=sys.stderr)
        out, details = headline(doc), doc
    else:
        runs: list[dict[str, Any]] = []
        for n in range(args.cameras, args.max_cameras + 1):
            doc = run_soak(args.minutes, n, sim_dir, reference, state / f"cams{n}", **kw)
            print(format_report(doc), file=sys.stderr)
            runs.append(doc)
            if not kept_up(doc, args.dense_every):
                break
        best = capacity(runs, args.dense_every)
        rule = f" and a dense cloud per camera at least every {args.dense_every:g} s" if args.densify != "none" else ""
        print(f"capacity at {args.interval:g} s: {best} camera(s) with no missed tick{rule} "
              f"(tried {', '.join(str(d['cameras']) for d in runs)})", file=sys.stderr)
        out = {"interval_s": args.interval, "minutes": args.minutes, "capacity": best,
               "runs": [headline(d) for d in runs], "command": command}
        details = {"capacity": best, "runs": runs, "command": command}
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
        print(f"soak: figures written to {args.json}", file=sys.stderr)
    if args.details:
        Path(args.details).write_text(json.dumps(details, indent=2, default=str) + "\n")
    return 0
