"""edgeagent export: the latest site cloud as PLY, LAS 1.4 or LAZ, optionally with a PNG preview.

Exit status: 0 written, 1 nothing to export or the database/file cannot be read or written (a folder that
cannot be written in is found before anything is written), 2 for a bad argument (voxel, max age, unknown
camera, ``--out`` or ``--preview`` a folder / in a missing folder / an existing file without ``--force``, a
``--preview`` not ending in .png or equal to ``--out``). Every output path is checked before anything is
written.
"""

from __future__ import annotations

import argparse

from edgeagent.commands._common import add_config, add_json

HELP = "export the latest site cloud (PLY, LAS or LAZ) from the newest clouds"


def configure(p: argparse.ArgumentParser) -> None:
    add_config(p)
    p.add_argument("--out", required=True, metavar="FILE",
                   help="output file (.ply local frame, .las/.laz in the bundle's CRS); its folder must exist")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument("--parents", action="store_true", help="create --out's folder (and its parents) if missing")
    p.add_argument("--format", choices=["ply", "las", "laz"], default=None, help="default: from the file name")
    p.add_argument("--voxel", type=float, default=None, metavar="M", help="voxel size for downsampling (m, finite and > 0)")
    p.add_argument("--camera", action="append", default=None, metavar="NAME", help="only these cameras (repeatable)")
    p.add_argument("--max-age", type=float, default=None, metavar="S",
                   help="a camera whose newest cloud is older than S seconds is stale (default: export.max_age_s; 0: no limit)")
    p.add_argument("--stale", choices=["skip", "include"], default=None,
                   help="skip or include stale cameras' clouds, warned either way (default: export.stale)")
    p.add_argument("--with-reference", action="store_true", help="add the survey's sparse cloud (point_source_id 0)")
    p.add_argument("--preview", metavar="PNG", default=None,
                   help="also write a top-down + oblique rendering of the exported cloud to this PNG")
    p.add_argument("--colour-by", choices=["camera", "height", "rgb"], default="camera", help="preview colours (camera)")
    add_json(p)


def main(args: argparse.Namespace) -> int:
    from edgeagent.commands._common import print_json, say
    from edgeagent.config import load_config
    from edgeagent.export import export_site_cloud

    cfg = load_config(args.config)
    if args.preview:
        check_preview(args.preview, args.out, force=args.force, parents=args.parents)
    say("exporting the newest clouds ...")
    result = export_site_cloud(
        cfg,
        args.out,
        fmt=args.format,
        voxel=args.voxel,
        cameras=args.camera,
        max_age_s=args.max_age,
        stale=args.stale,
        with_reference=args.with_reference,
        force=args.force,
        parents=args.parents,
    )
    for warning in result.warnings:
        say(f"export: warning: {warning}")
    doc = result.to_json()
    if args.preview:
        doc["preview"] = str(write_export_preview(result, args.preview, args.colour_by, parents=args.parents))
    if args.json:
        print_json(doc)
    else:
        say(f"{result.path}: {result.point_count} points from {len(result.cameras)} camera(s)"
            + (f" + {result.reference_points} survey points" if result.reference_points else "")
            + f", CRS {result.origin.crs}, origin {list(result.origin.origin)}")
        if args.preview:
            say(f"preview: {doc['preview']}")
    return 0


def check_preview(png: str, out: str, *, force: bool, parents: bool) -> None:
    """Every check on ``--preview`` before anything is written (BadInputError, exit 2, naming it): a .png
    name, not ``--out`` itself, and the destination checks of ``--out`` (folder, existing file without
    ``--force``, missing folder without ``--parents``, a folder it cannot write in)."""
    from pathlib import Path

    from edgeagent.errors import BadInputError
    from edgeagent.export import check_destination

    path = Path(png)
    if path.resolve() == Path(out).resolve():
        raise BadInputError(f"--preview {png}: is the --out file itself; give another name")
    if path.suffix.lower() != ".png":
        raise BadInputError(f"--preview {png}: the preview is a PNG; give a file name ending in .png")
    check_destination(path, force=force, parents=parents, option="--preview", example="site.png")


def write_export_preview(result, png: str, colour_by: str = "camera", *, parents: bool = False):
    """Read the written export back (so the preview shows the file, not the data meant for it) and
    render it (:func:`draw_export_preview`)."""
    from pathlib import Path

    from edgeagent.errors import ExportError
    from edgeagent.export import read_cloud

    if parents:
        try:
            Path(png).parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ExportError(f"{png}: cannot create its folder ({exc})") from None
    cloud = read_cloud(result.path)
    try:
        return draw_export_preview(png, cloud, result, colour_by)
    except OSError as exc:
        raise ExportError(f"{png}: cannot write the preview ({exc})") from None


def draw_export_preview(png, cloud: dict, result, colour_by: str = "camera"):
    """The printable preview of a written export (:func:`edgeagent.maps.draw_site_map`): top-down in
    easting/northing (site-frame metres for a local CRS) with a side elevation, one legend entry per
    camera (``colour_by = "camera"``) or the points' height ramp / own colours; the title names the file,
    its point count and CRS, the subtitle the cameras and the time span of their clouds."""
    from pathlib import Path

    import numpy as np

    from edgeagent.maps import MapLayer, draw_site_map, time_span
    from edgeagent.sim.cloud_preview import point_colours, source_colour

    xyz, sid = cloud["xyz"], np.asarray(cloud["source_id"])
    names = cloud["sources"] or result.camera_ids
    if colour_by == "camera":
        layers = [MapLayer(names.get(int(i), "survey" if int(i) == 0 else f"source {int(i)}"), xyz[sid == i],
                           tuple(source_colour(int(i)) / 255.0), 1.0, z=2 if int(i) else 1) for i in np.unique(sid)]
    else:
        colours = point_colours(xyz, cloud["rgb"], sid, colour_by).astype(np.float64) / 255.0
        label = "points by height" if colour_by == "height" else "points (their colours)"
        if colour_by == "height" and len(xyz):
            lo, hi = np.percentile(xyz[:, 2], [1, 99])
            label = f"height {lo:.1f} m (blue) .. {hi:.1f} m (red)"
        layers = [MapLayer(label, xyz, colours, 1.0)]
    span = time_span([t for _c, _r, t, _n in result.clouds])
    cams = ", ".join(sorted({c for c, _r, _t, _n in result.clouds})) or "none"
    subtitle = f"clouds of {cams}" + (f", {span}" if span else "")
    title = f"{Path(result.path).name}: {result.point_count:,} points, CRS {result.origin.crs}"
    return draw_site_map(png, layers, title=title, subtitle=subtitle, origin=tuple(result.origin.origin),
                         crs=str(result.origin.crs), side_view=True)
