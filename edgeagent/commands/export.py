"""edgeagent export: the latest site cloud as PLY or LAS.

Exit status: 0 written, 1 nothing to export or the database/file cannot be read or written, 2 for a bad
argument (voxel, unknown camera, ``--out`` a folder / in a missing folder / an existing file without
``--force``).
"""

from __future__ import annotations

import argparse

from edgeagent.commands._common import add_config, add_json

HELP = "export the latest site cloud (PLY or LAS) from the newest clouds"


def configure(p: argparse.ArgumentParser) -> None:
    add_config(p)
    p.add_argument("--out", required=True, metavar="FILE", help="output file (.ply or .las); its folder must exist")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument("--parents", action="store_true", help="create --out's folder (and its parents) if missing")
    p.add_argument("--format", choices=["ply", "las"], default=None, help="default: from the file name")
    p.add_argument("--voxel", type=float, default=None, metavar="M", help="voxel size for downsampling (m, finite and > 0)")
    p.add_argument("--camera", action="append", default=None, metavar="NAME", help="only these cameras (repeatable)")
    p.add_argument("--max-age", type=float, default=None, metavar="S", help="skip clouds older than S seconds")
    p.add_argument("--with-reference", action="store_true", help="add the survey's sparse cloud")
    add_json(p)


def main(args: argparse.Namespace) -> int:
    from edgeagent.commands._common import print_json, say
    from edgeagent.config import load_config
    from edgeagent.export import export_site_cloud

    cfg = load_config(args.config)
    say("exporting the newest clouds ...")
    result = export_site_cloud(
        cfg,
        args.out,
        fmt=args.format,
        voxel=args.voxel,
        cameras=args.camera,
        max_age_s=args.max_age,
        with_reference=args.with_reference,
        force=args.force,
        parents=args.parents,
    )
    if args.json:
        print_json(result.to_json())
    else:
        say(f"{result.path}: {result.point_count} points from {len(result.cameras)} camera(s)"
            + (f" + {result.reference_points} survey points" if result.reference_points else ""))
    return 0
