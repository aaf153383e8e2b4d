"""edgeagent bench progress: the as-planned IFC of a simulated site judged against the site model after each
construction stage, scored against the simulator's ground truth.

For each stage, in order, that stage's frames are fused through each source exactly as ``bench changes`` fuses
them (:class:`~edgeagent.bench.changes.StageFusion`: ``pnp+densify``, the daemon's weights-free default and the
headline; ``2dfm-ransac``; ``gt-pose``, ground-truth pose and scale, flagged ``uses_ground_truth``), then every
element of the plan is judged against each model (:func:`edgeagent.progress.status.element_statuses`, its
default :class:`~edgeagent.progress.status.ProgressParams`).

The plan: ``SIM/gt/plan.ifc``; a site generated before that file existed gets it written on the fly from its
scene (:func:`edgeagent.sim.scene.build_site` with the sim's seed and preset, :func:`edgeagent.sim.plan_ifc.
write_plan_ifc`, into a temporary folder: the sim folder is never written), and the JSON says so.

Ground truth per element and stage: built when its ``Pset_EdgeagentSim.PlannedStage`` <= the stage and its box
(by label) is still present in the scene at that stage (``Box.present``); the plan holds only permanent
elements, so for it presence is "planned stage reached". Scored over the SEEN elements (status != unseen):
``built`` precision / recall with "partly built" counted as built, ``not_built`` precision / recall; unseen
elements are counted apart, never scored.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from edgeagent.bench.changes import SOURCE_LABELS, SOURCES, headline_source
from edgeagent.bench.methods import ground_truth_flag
from edgeagent.jsonio import json_default

HELP = "progress against the BIM model: the sim's plan judged after each stage vs the ground truth (precision, recall)"

#: The sources this bench runs by default: the daemon's default path, its 2dfm-ransac path, the GT-pose floor.
DEFAULT_SOURCES = "pnp+densify,2dfm-ransac,gt-pose"
#: Statuses counted as "built" by the scoring (partly built counts as built).
BUILT_LIKE = ("built", "partly built")


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sim", metavar="SIM", required=True, help="a simulated site (sim generate)")
    p.add_argument("--reference", metavar="REF", required=True, help="its reference bundle")
    p.add_argument("--sources", default=DEFAULT_SOURCES,
                   help=f"comma list of {', '.join(SOURCES)} (default {DEFAULT_SOURCES})")
    p.add_argument("--voxel", type=float, default=0.25, metavar="M", help="the model's voxel size (m, default 0.25)")
    p.add_argument("--frames", type=int, default=0, metavar="N", help="at most N frames per stage, spread over the cameras (0: all)")
    p.add_argument("--profile", choices=["site", "zero-shot", "patchy"], default="site", help="simulated pointmap error profile")
    p.add_argument("--size", default="512x384", metavar="WxH", help="network input size (default 512x384)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")


# ------------------------------------------------------------------------------------------- scoring (pure)


def _frac(num: int, den: int) -> float | None:
    return num / den if den else None


def score_stage(statuses: list[str], truth: list[bool]) -> dict[str, Any]:
    """One stage's figures for one source: ``statuses`` (per element) against ``truth`` (built at that stage),
    in the same order. Precision and recall over the seen elements (status != unseen), "partly built" counted
    as built; a figure with nothing to count is None."""
    if len(statuses) != len(truth):
        raise ValueError(f"{len(statuses)} statuses for {len(truth)} truths")
    seen = [(s, t) for s, t in zip(statuses, truth, strict=True) if s != "unseen"]
    said_built = [t for s, t in seen if s in BUILT_LIKE]
    said_not = [t for s, t in seen if s == "not built"]
    n_true = sum(1 for _, t in seen if t)
    n_false = len(seen) - n_true
    return {"elements": len(statuses), "seen": len(seen), "unseen": len(statuses) - len(seen),
            "truth_built_seen": n_true, "truth_not_built_seen": n_false,
            "counts": {s: statuses.count(s) for s in ("built", "partly built", "not built", "unseen")},
            "built": {"precision": _frac(sum(said_built), len(said_built)), "recall": _frac(sum(said_built), n_true)},
            "not_built": {"precision": _frac(len(said_not) - sum(said_not), len(said_not)),
                          "recall": _frac(len(said_not) - sum(said_not), n_false)}}


# ------------------------------------------------------------------------------------------- plan and truth


def sim_scene(sim_dir: Path) -> Any:
    """The sim's scene rebuilt from its ``sim.json`` (seed, preset's removals), as ``sim generate`` built it."""
    from edgeagent.errors import BadInputError
    from edgeagent.sim.presets import PRESETS
    from edgeagent.sim.scene import build_site

    meta = json.loads((sim_dir / "sim.json").read_text())
    preset = meta.get("preset")
    if preset not in PRESETS:
        raise BadInputError(f"{sim_dir / 'sim.json'}: preset {preset!r} unknown (expected one of {', '.join(PRESETS)})")
    return build_site(int(meta.get("seed", 0)), removals=bool(PRESETS[preset].get("removals", False)))


def sim_plan(sim_dir: Path, scratch: Path) -> tuple[Path, str]:
    """The sim's plan: ``gt/plan.ifc``, or one written into ``scratch`` from its scene; with how it was had."""
    path = sim_dir / "gt" / "plan.ifc"
    if path.exists():
        return path, "gt/plan.ifc"
    from edgeagent.sim.plan_ifc import write_plan_ifc

    out = scratch / "plan.ifc"
    write_plan_ifc(out, sim_scene(sim_dir))
    return out, "written on the fly from the scene (the sim predates gt/plan.ifc)"


def planned_stages(path: Path) -> dict[str, tuple[str, int]]:
    """GlobalId -> (Name, Pset_EdgeagentSim.PlannedStage) of each element of the plan; BadInputError naming the
    element when one has no PlannedStage."""
    import ifcopenshell
    import ifcopenshell.util.element

    from edgeagent.errors import BadInputError

    f = ifcopenshell.open(str(path))
    out = {}
    for el in f.by_type("IfcElement"):
        ps = ifcopenshell.util.element.get_psets(el).get("Pset_EdgeagentSim", {})
        if "PlannedStage" not in ps:
            raise BadInputError(f"{path}: element {el.GlobalId} ({el.Name}): no Pset_EdgeagentSim.PlannedStage")
        out[el.GlobalId] = (el.Name or "", int(ps["PlannedStage"]))
    return out


def element_truth(planned: dict[str, tuple[str, int]], boxes: dict[str, Any], stage: int) -> dict[str, bool]:
    """GlobalId -> built at ``stage`` (pure): planned stage reached and its box (by label) still present; an
    element with no box in the scene: planned stage reached."""
    out = {}
    for gid, (name, planned_stage) in planned.items():
        box = boxes.get(name)
        out[gid] = planned_stage <= stage and (box is None or box.present(stage))
    return out


# ------------------------------------------------------------------------------------------- the run


def run_bench(sim_dir: Path, reference: Path, sources: list[str], voxel_m: float = 0.25, max_frames: int = 0,
              profile: str = "site", size: tuple[int, int] = (512, 384), seed: int = 0,
              progress: bool = True) -> dict[str, Any]:
    """Run the benchmark; return the JSON document (per source, per stage)."""
    from edgeagent.bench.changes import StageFusion
    from edgeagent.bench.registration import _progress
    from edgeagent.progress.ifc import read_ifc
    from edgeagent.progress.status import element_statuses

    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="edgeagent_bench_progress_") as scratch:
        plan_path, plan_how = sim_plan(sim_dir, Path(scratch))
        plan = read_ifc(plan_path)
        planned = planned_stages(plan_path)
    boxes = {b.label: b for b in sim_scene(sim_dir).boxes}
    missing = [e.global_id for e in plan.elements if e.global_id not in planned]
    if missing:
        from edgeagent.errors import BadInputError

        raise BadInputError(f"{plan_path}: elements without PlannedStage: {', '.join(missing[:5])}")
    fusion = StageFusion(sim_dir, reference, sources, voxel_m=voxel_m, profile=profile, size=size, seed=seed)
    per: dict[str, dict[str, Any]] = {s: {} for s in sources}
    t_run = time.perf_counter()
    for stage in fusion.stages:
        for f in fusion.stage_frames(stage, max_frames):
            if progress:
                _progress(f"bench progress: stage {stage}, frame {fusion.n_done + 1} ({f['camera']} {f['index']}), "
                          f"{time.perf_counter() - t_run:.0f} s")
            fusion.fuse(f, fusion.when(stage, f))
        truth = element_truth(planned, boxes, stage)
        for s in sources:
            t0 = time.perf_counter()
            st = element_statuses(fusion.models[s], plan.elements)
            dt = time.perf_counter() - t0
            figs = score_stage([e.status for e in st], [truth[e.global_id] for e in st])
            figs["update_s"] = round(dt, 3)
            figs["frames_fused"] = fusion.feed.counts[s].get("fed", 0)
            figs["misses"] = [{"name": e.name, "ifc_class": e.ifc_class, "status": e.status,
                               "truth": "built" if truth[e.global_id] else "not built",
                               "planned_stage": planned[e.global_id][1],
                               "observed_fraction": e.observed_fraction, "seen_fraction": round(e.seen_fraction, 3)}
                              for e in st if e.status != "unseen" and (e.status in BUILT_LIKE) != truth[e.global_id]]
            per[s][str(stage)] = figs
    out = {s: {"source": s, "label": SOURCE_LABELS[s], "uses_ground_truth": ground_truth_flag(s),
               "frame_counts": dict(fusion.feed.counts[s]), "stages": per[s]} for s in sources}
    return {"sim": str(sim_dir), "reference": str(reference), "preset": fusion.site.meta.get("preset"),
            "plan": {"path": str(plan_path), "how": plan_how, "elements": len(plan.elements),
                     "skipped": list(plan.skipped)},
            "stages": fusion.stages, "frames": fusion.n_done, "frames_per_stage": max_frames or None,
            "voxel_m": voxel_m, "profile": profile, "size": f"{size[0]}x{size[1]}",
            "survey_choice": fusion.feed.survey_choice, "scored_through": fusion.georef.info,
            "reference_georef": fusion.geo,
            "scoring": "over seen elements (status != unseen); partly built counts as built",
            "sources": out, "cpus": os.cpu_count(), "load_avg": list(load0), "load_avg_end": list(os.getloadavg())}


def format_report(doc: dict[str, Any]) -> str:
    def f(v: float | None) -> str:
        return "     -" if v is None else f"{v:6.3f}"

    lines = [f"bench progress: {doc['preset']} preset, {doc['plan']['elements']} plan elements ({doc['plan']['how']}), "
             f"{doc['frames']} frames, voxel {doc['voxel_m']:g} m; scored {doc['scoring']}",
             f"{'source':12s} {'stage':>5s} {'seen':>5s} {'unseen':>6s} {'bltP':>6s} {'bltR':>6s} {'notP':>6s} "
             f"{'notR':>6s} {'update s':>8s}"]
    for s, r in doc["sources"].items():
        for stage, g in r["stages"].items():
            lines.append(f"{s:12s} {stage:>5s} {g['seen']:5d} {g['unseen']:6d} {f(g['built']['precision'])} "
                         f"{f(g['built']['recall'])} {f(g['not_built']['precision'])} {f(g['not_built']['recall'])} "
                         f"{g['update_s']:8.3f}" + ("  (uses ground truth)" if r["uses_ground_truth"] else ""))
    lines.append(f"machine: {doc['cpus']} CPUs, load average {doc['load_avg'][0]:.1f} at the start, "
                 f"{doc['load_avg_end'][0]:.1f} at the end")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from edgeagent.bench.changes import stage_bench_args
    from edgeagent.bench.registration import parse_size

    sources, sim_dir = stage_bench_args(args)
    t0 = time.perf_counter()
    doc = run_bench(sim_dir, Path(args.reference), sources, voxel_m=args.voxel, max_frames=args.frames,
                    profile=args.profile, size=parse_size(args.size), seed=args.seed)
    doc["wall_s"] = round(time.perf_counter() - t0, 1)
    sys.stderr.write("\n")
    print(format_report(doc))
    if args.json:
        head = headline_source(sources)
        flat = {"headline": head, "uses_ground_truth": doc["sources"][head]["uses_ground_truth"],
                "stages": doc["sources"][head]["stages"]}
        Path(args.json).write_text(json.dumps({**flat, "all": doc}, indent=1, default=json_default) + "\n")
        sys.stderr.write(f"wrote {args.json}\n")
    return 0
