"""edgeagent changes: what changed on site, from the live site model (docs/sitemodel.md).

Exit status: 0 done (changes or none), 1 the database cannot be read (or, with ``--reset``, a daemon is
running on it), 2 a bad argument (``--since``, ``--out``).
"""

from __future__ import annotations

import argparse

from edgeagent.commands._common import add_config, add_json

HELP = "what changed on site: voxels added and removed since a time or the survey, as regions"


def configure(p: argparse.ArgumentParser) -> None:
    add_config(p)
    p.add_argument("--since", default="survey", metavar="WHEN",
                   help="baseline: 'survey' (the survey's points, default), a duration back from now (7d, 12h, 30m) "
                        "or an ISO 8601 time (UTC unless it names a zone)")
    p.add_argument("--out", metavar="FILE", default=None,
                   help="also write the changed voxels: .ply / .las (green added, red removed; point_source_id 1 "
                        "added, 2 removed) or .png (a printable map: added green, removed red over what stands now; axes, scale bar, north, legend)")
    p.add_argument("--min-frames", type=int, default=None, metavar="N",
                   help="frames of evidence a change needs (default 3)")
    p.add_argument("--reset", action="store_true",
                   help="delete the stored site model and its change regions (the clouds stay), then exit: the "
                        "daemon starts a new model at its next start; stop the daemon first")
    add_json(p)


def main(args: argparse.Namespace) -> int:
    import dataclasses
    from pathlib import Path

    from edgeagent.commands._common import print_json, say
    from edgeagent.config import load_config
    from edgeagent.errors import BadInputError
    from edgeagent.sitemodel.changes import ChangeParams
    from edgeagent.sitemodel.report import parse_since, site_changes

    if args.reset:
        from edgeagent.sitemodel.report import reset_site_model

        done = reset_site_model(load_config(args.config))
        if args.json:
            print_json(done)
        else:
            what = "deleted the stored site model" if done["removed"] else "no stored site model to delete"
            say(f"{done['database']}: {what}; the daemon starts a new one at its next start")
        return 0
    since = parse_since(args.since)
    out = Path(args.out) if args.out else None
    if out is not None:
        if out.suffix.lower() not in (".ply", ".las", ".png"):
            raise BadInputError(f"--out {out}: expected a .ply, .las or .png file")
        if not out.parent.exists():
            raise BadInputError(f"--out {out}: folder {out.parent} does not exist")
    if args.min_frames is not None and args.min_frames < 1:
        raise BadInputError(f"--min-frames {args.min_frames}: must be 1 or more")
    cfg = load_config(args.config)
    cp = ChangeParams(min_persist_s=cfg.sitemodel.min_persist_s, min_occupied_share=cfg.sitemodel.min_occupied_share)
    if args.min_frames is not None:
        cp = dataclasses.replace(cp, min_frames=args.min_frames)
    result = site_changes(cfg, since, change_params=cp)
    doc = result.to_json()
    if out is not None:
        doc["out"] = str(write_changes(result, out, cfg.site.reference))
    if args.json:
        print_json(doc)
        return 0
    ch = result.changes
    say(f"site model ({result.how}, {result.model.n_clouds} clouds, {len(result.model)} voxels of "
        f"{ch.voxel_m:g} m): {len(ch.added_xyz)} voxels added, {len(ch.removed_xyz)} removed against {ch.baseline}")
    for r in ch.regions:
        lo = ", ".join(f"{v:.2f}" for v in r.bbox_min)
        hi = ", ".join(f"{v:.2f}" for v in r.bbox_max)
        say(f"  {r.kind:7s} {r.volume_m3:8.2f} m3 {r.voxels:6d} voxels  [{lo}] .. [{hi}]  cameras {', '.join(r.cameras)}")
    if out is not None:
        say(f"wrote {doc['out']}")
    return 0


def changes_map(result, out, reference: str = ""):
    """The printable top-down map of ``result`` (:class:`~edgeagent.sitemodel.report.SiteChanges`): what the
    model holds now in grey, added voxels green, removed red, in easting/northing when the bundle is
    georeferenced; the title says against what and the subtitle over which time span
    (:func:`edgeagent.maps.draw_site_map`)."""
    import time

    import numpy as np

    from edgeagent.export import _reference_origin
    from edgeagent.maps import MapLayer, draw_site_map, time_span

    model, ch = result.model, result.changes
    r = model.rows()
    occupied = model.grid.centres(r["keys"][r["logodds"] > 0]) if len(r["keys"]) else np.zeros((0, 3))
    seen = np.concatenate([r["first_seen"], r["last_seen"]]) if len(r["keys"]) else np.zeros(0)
    seen = seen[np.isfinite(seen)]
    span = time_span([seen.min(), seen.max()]) if len(seen) else ""
    origin = _reference_origin(reference) if reference else None
    since = ch.baseline if result.since is None else time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(result.since))
    subtitle = (f"{len(ch.added_xyz):,} voxels added ({len(ch.added_xyz) * ch.voxel_m ** 3:,.1f} m³), "
                f"{len(ch.removed_xyz):,} removed ({len(ch.removed_xyz) * ch.voxel_m ** 3:,.1f} m³); {ch.voxel_m:g} m voxels; "
                f"{model.n_clouds} clouds from {', '.join(model.cameras) or 'no camera'}" + (f"; seen {span}" if span else ""))
    layers = [MapLayer("occupied now", occupied, (0.72, 0.72, 0.72), 1.0, z=1),
              MapLayer("added", ch.added_xyz, (0.10, 0.62, 0.20), 3.0, z=3),
              MapLayer("removed", ch.removed_xyz, (0.85, 0.12, 0.12), 3.0, z=2)]
    return draw_site_map(out, layers, title=f"Site changes since {since}", subtitle=subtitle,
                         origin=None if origin is None else tuple(origin.origin),
                         crs="" if origin is None else origin.crs)


def write_changes(result, out, reference: str = ""):
    """Write the changed voxels' centres (PLY/LAS: added green, removed red) or the heat map (PNG)."""
    import numpy as np

    from edgeagent.errors import ExportError

    ch = result.changes
    suffix = out.suffix.lower()
    if suffix == ".png":
        try:
            return changes_map(result, out, reference)
        except OSError as exc:
            raise ExportError(f"{out}: could not write the PNG ({exc})") from None
    from edgeagent.export import _reference_origin, write_las, write_ply

    xyz = np.concatenate([ch.added_xyz, ch.removed_xyz]).astype(np.float64)
    rgb = np.concatenate([np.tile([[40, 200, 60]], (len(ch.added_xyz), 1)),
                          np.tile([[220, 40, 40]], (len(ch.removed_xyz), 1))]).astype(np.uint8)
    sid = np.concatenate([np.ones(len(ch.added_xyz)), np.full(len(ch.removed_xyz), 2)]).astype(np.uint16)
    sources = {1: "added", 2: "removed"}
    if suffix == ".ply":
        write_ply(out, xyz, rgb, source_id=sid, sources=sources)
    else:
        write_las(out, xyz, rgb, _reference_origin(reference), source_id=sid, sources=sources)
    return out
