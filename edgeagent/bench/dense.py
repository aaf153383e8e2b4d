"""``edgeagent bench dense``: the weights-free dense cloud (pnp + multi-view stereo) against the
simulator's ground-truth depth of each frame.

The frames of every camera are fed in time order through the daemon's own path: retrieval, ``pnp``
registration, and the :class:`~edgeagent.densify.live.Densifier` (which remembers each registered frame
as a source for the later ones). Every ``--frames`` evaluated frame is densified and scored at the
stereo resolution against its GT z-depth: completeness (fraction of GT-valid pixels that got a depth),
median relative depth error, fractions within 1 % and 3 % of depth, points, wall and CPU time of the
stereo (``time_s``, ``cpu_s``: the process's CPU seconds, every thread, while that frame is densified).
The evaluated frames' clouds, merged as ``export`` would, are scored against the GT mesh of their
construction stage. A bundle not georeferenced exactly (``survey build --gps``) is scored through the survey
cameras' similarity onto the simulator's frame (:mod:`edgeagent.bench.georef`, as the other benches): its
scale multiplies the depths before they meet the GT, its full similarity carries the clouds onto the mesh.
Nothing the simulator knows reaches the method: poses come from pnp, focal lengths too.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from edgeagent.bench.methods import ground_truth_flag
from edgeagent.console import print_json, say
from edgeagent.densify.planesweep import EDGE_RULES

HELP = "dense cloud without a network (pnp + plane-sweep stereo) vs the sim's GT depth"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sim", required=True, metavar="DIR", help="simulator output (edgeagent sim generate)")
    p.add_argument("--reference", required=True, metavar="REF", help="reference bundle of that site")
    p.add_argument("--frames", type=int, default=9, help="frames to densify and score, spread over the run (9)")
    p.add_argument("--long-side", type=int, default=None, help="stereo resolution, long side in px (config default)")
    p.add_argument("--planes", type=int, default=None, help="depth planes (config default)")
    p.add_argument("--horizontal-planes", type=int, default=None, help="horizontal site planes (config default)")
    p.add_argument("--edge-band", type=int, default=None, metavar="PX",
                   help="judge depths this many px from an occluding edge by --edge-rule (config default; 0: none)")
    p.add_argument("--edge-rule", choices=EDGE_RULES, default=None,
                   help="what goes of the edge band: colour (those coloured like the far side) or drop (all); config default")
    p.add_argument("--sources", type=int, default=None, help="source views per frame (config default)")
    p.add_argument("--profile", type=int, default=0, metavar="N",
                   help="also print the N functions that took the most CPU in the scored frames' stereo (cProfile)")
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")


def _profile_report(prof, n: int, frames: int) -> list[dict]:
    """The ``n`` functions with the most own time over the profiled frames, per frame: what ``--profile``
    prints and stores. cProfile sees the calling thread only: the sweep's band threads (their share of
    ``_band``) are in ``cpu_s``, not here."""
    import pstats

    stats = pstats.Stats(prof).stats
    rows = sorted(((tt, ct, nc, f"{Path(fn).name}:{line}({name})") for (fn, line, name), (_, nc, tt, ct, _) in stats.items()),
                  reverse=True)[:n]
    return [{"function": f, "calls_per_frame": nc / frames, "own_s_per_frame": tt / frames, "cum_s_per_frame": ct / frames}
            for tt, ct, nc, f in rows]


def _frames(sim: Path) -> list[dict]:
    doc = json.loads((sim / "sim.json").read_text())
    out = []
    for cam in doc["cameras"]:
        for fr in cam["frames"]:
            out.append({"camera": cam["name"], "index": int(fr["index"]), "time_s": float(fr["time_s"]),
                        "stage": int(fr.get("stage", 0)), "png": sim / "cameras" / cam["name"] / fr["file"],
                        "depth": sim / "cameras" / cam["name"] / "gt" / "depth" / (Path(fr["file"]).stem + ".npy")})
    out.sort(key=lambda f: (f["time_s"], f["camera"]))
    return out


def depth_scores(depth: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """Completeness and accuracy of ``depth`` (NaN = none) against ``gt`` (0 = no surface), same size."""
    valid = gt > 0
    have = np.isfinite(depth) & valid
    rel = np.abs(depth[have] - gt[have]) / gt[have]
    n = int(valid.sum())
    return {
        "completeness": float(have.sum() / n) if n else float("nan"),
        "median_rel_err": float(np.median(rel)) if len(rel) else float("nan"),
        "within_1pct": float(np.mean(rel <= 0.01)) if len(rel) else float("nan"),
        "within_3pct": float(np.mean(rel <= 0.03)) if len(rel) else float("nan"),
        "outside": int((np.isfinite(depth) & ~valid).sum()),
    }


def run(args: argparse.Namespace) -> int:
    import cv2

    from edgeagent.bench.georef import bundle_to_site
    from edgeagent.bench.registration import _reference_georef
    from edgeagent.cloudops import voxel_downsample
    from edgeagent.config import Config, RegistrationConfig
    from edgeagent.densify.cloud import DenseParams
    from edgeagent.densify.live import Densifier
    from edgeagent.densify.planesweep import SweepParams
    from edgeagent.registration import register_frame
    from edgeagent.registration.metrics import cloud_errors
    from edgeagent.retrieval.retriever import Retriever
    from edgeagent.survey.bundle import ReferenceBundle
    from edgeagent.survey.evaluate import mesh_distances

    sim, ref = Path(args.sim), Path(args.reference)
    reg = RegistrationConfig(method="pnp")
    cfg = Config(registration=reg)
    base = DenseParams.from_config(reg)
    params = DenseParams(
        long_side=args.long_side or base.long_side,
        max_sources=args.sources or base.max_sources,
        min_overlap=base.min_overlap, min_angle_deg=base.min_angle_deg, max_angle_deg=base.max_angle_deg,
        sweep=SweepParams(**{**base.sweep.__dict__, **({"n_planes": args.planes} if args.planes else {}),
                             **({"horizontal_planes": args.horizontal_planes} if args.horizontal_planes is not None else {}),
                             **({"edge_band_px": args.edge_band} if args.edge_band is not None else {}),
                             **({"edge_rule": args.edge_rule} if args.edge_rule else {})}),
    )
    bundle = ReferenceBundle.load(ref)
    georef = bundle_to_site(bundle, sim, exact=bool(_reference_georef(ref)["uses_ground_truth"]))
    # Depths of the bundle's frame in the simulator's metres (1 for an exact georeference).
    depth_scale = 1.0 if georef.identity else float(np.cbrt(np.linalg.det(georef.site_from_bundle[:3, :3])))
    retriever = Retriever(bundle, top_k=cfg.retrieval.top_k, rerank=cfg.retrieval.rerank)
    densifier = Densifier(bundle, params, voxel_m=reg.voxel_m, max_points=reg.max_points)
    from edgeagent.densify.sweep_kernel import warm_up

    warm_up()  # the stereo kernel compiled or loaded before the first timed frame, as the daemon does at start
    frames = _frames(sim)
    picks = set(np.linspace(1, len(frames) - 1, min(args.frames, len(frames) - 1)).round().astype(int).tolist())
    last = max(picks)
    say(f"bench dense: {len(frames)} frames of {len({f['camera'] for f in frames})} cameras, scoring {len(picks)} "
        f"at {params.long_side} px, {params.sweep.n_planes} planes, up to {params.max_sources} sources")
    rows, clouds = [], []
    prof = None
    if args.profile > 0:
        import cProfile

        prof = cProfile.Profile(timer=time.process_time)
    for i, fr in enumerate(frames[: last + 1]):
        bgr = cv2.imread(str(fr["png"]), cv2.IMREAD_COLOR)
        rgb = np.ascontiguousarray(bgr[:, :, ::-1])
        names = [c.name for c in retriever.query(rgb, retriever.describe(rgb))]
        t0 = time.perf_counter()
        res = register_frame(rgb, bundle, names, cfg, method="pnp")
        t_reg = time.perf_counter() - t0
        made = densifier.frame(fr["camera"], rgb, res, fr["time_s"])
        if isinstance(made, str):
            if i in picks:
                rows.append({"camera": fr["camera"], "index": fr["index"], "reason": f"{res.status}: {res.reason or made}"})
                say(f"  {fr['camera']} {fr['index']:3d}: not densified ({res.reason or made})")
            continue
        view, colours = made
        if i in picks:
            c0 = time.process_time()
            if prof is not None:
                prof.enable()
            dense = densifier.dense_cloud(view, colours, fr["time_s"])
            if prof is not None:
                prof.disable()
            cpu_s = time.process_time() - c0
            gt = np.load(fr["depth"])
            gt = cv2.resize(gt, view.size, interpolation=cv2.INTER_NEAREST)
            depth = dense.depth.depth if dense.depth is not None else np.full(gt.shape, np.nan, np.float32)
            s = depth_scores(depth * depth_scale, gt)
            row = {"camera": fr["camera"], "index": fr["index"], **s, "points": dense.n, "time_s": dense.time_s,
                   "cpu_s": cpu_s, "pnp_s": t_reg, "sources": [f"{c.view.name} ({c.angle_deg:.1f} deg)" for c in dense.sources],
                   "reason": dense.reason}
            rows.append(row)
            if dense.n:
                clouds.append((fr["stage"], georef.points(dense.xyz), dense.rgb))
            say(f"  {fr['camera']} {fr['index']:3d}: completeness {s['completeness']:.3f}, median {100 * s['median_rel_err']:.2f} %, "
                f"within 3 % {s['within_3pct']:.3f}, {dense.n} points, {dense.time_s:.2f} s, {cpu_s:.2f} CPU-s "
                f"({len(dense.sources)} sources"
                f"{'; ' + dense.reason if dense.reason else ''})")
        densifier.remember(fr["camera"], view, fr["time_s"])

    scored = [r for r in rows if "completeness" in r]
    mean = lambda k: float(np.nanmean([r[k] for r in scored])) if scored else float("nan")  # noqa: E731
    site = {}
    if clouds:
        per_stage: dict[int, list[np.ndarray]] = {}
        for stage, xyz, _ in clouds:
            per_stage.setdefault(stage, []).append(xyz)
        dist = []
        for stage, parts in per_stage.items():
            xyz, _ = voxel_downsample(np.concatenate(parts), np.zeros((sum(len(p) for p in parts), 3), np.uint8), reg.voxel_m)
            dist.append(mesh_distances(xyz, sim / "gt" / f"mesh_{stage}.ply"))
        site = cloud_errors(np.concatenate(dist))
    doc = {
        "path": "pnp+densify", "uses_ground_truth": ground_truth_flag("pnp+densify"),  # bench/methods.py
        "frames": len(scored),
        "completeness": mean("completeness"),
        "median_rel_err": float(np.nanmedian([r["median_rel_err"] for r in scored])) if scored else float("nan"),
        "within_1pct": mean("within_1pct"),
        "within_3pct": mean("within_3pct"),
        "points_per_frame": mean("points"),
        "time_s": float(np.median([r["time_s"] for r in scored])) if scored else float("nan"),
        "cpu_s": float(np.median([r["cpu_s"] for r in scored])) if scored else float("nan"),
        "georef": georef.info,
        "site_cloud": site,
        "params": {"long_side": params.long_side, "planes": params.sweep.n_planes,
                   "horizontal_planes": params.sweep.horizontal_planes, "max_sources": params.max_sources,
                   "edge_band_px": params.sweep.edge_band_px, "edge_rule": params.sweep.edge_rule},
        "per_frame": rows,
        "load_average": list(os.getloadavg()),
    }
    if prof is not None and scored:
        doc["profile"] = _profile_report(prof, args.profile, len(scored))
        say("profile (the scored frames' stereo, per frame; the calling thread only, so the sweep's band threads are in"
            " cpu_s but not here):")
        for r in doc["profile"]:
            say(f"  {r['own_s_per_frame']:7.3f} s own {r['cum_s_per_frame']:7.3f} s cum {r['calls_per_frame']:8.1f} calls  {r['function']}")
    say(f"dense: {doc['frames']} frames, completeness {doc['completeness']:.3f}, median rel err "
        f"{100 * doc['median_rel_err']:.2f} %, within 1 % {doc['within_1pct']:.3f}, within 3 % {doc['within_3pct']:.3f}, "
        f"{doc['points_per_frame']:.0f} points per frame, {doc['time_s']:.2f} s and {doc['cpu_s']:.2f} CPU-s per frame (median); site cloud vs GT mesh: "
        f"median {site.get('median_m', float('nan')):.3f} m, RMSE {site.get('rmse_m', float('nan')):.3f} m; "
        f"load average {os.getloadavg()[0]:.1f}")
    print_json(doc)
    if args.json:
        from edgeagent.jsonio import dumps

        Path(args.json).write_text(dumps(doc, indent=1) + "\n")
    return 0
