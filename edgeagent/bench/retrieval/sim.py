"""``edgeagent bench retrieval --sim DIR``: recall@k of the global descriptor on the synthetic site.

Synthetic site (``--sim DIR``, output of ``edgeagent sim generate``): the survey images are the database,
every crane-camera frame is a query. Ground truth is geometric, from the simulator's GT poses and depth
maps: a survey image's *overlap score* with a frame is the smaller of (a) the fraction of the frame's
back-projected depth points it sees unoccluded (checked against its own depth map) from a viewing
direction within 30 degrees of the frame's, and (b) the fraction of its own back-projected points that
the frame sees. (a) alone saturates (a 50 m survey view sees all of a crane frame); (b) penalises views
that see the frame's area only as a small part of a much larger footprint. Positives are the survey
images scoring at least 80 % of the frame's best; ``recall_at_k`` is the fraction of frames with a
positive in the top k, ``recall_at_k_best`` the strict "the best-scoring image is in the top k".
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from edgeagent.bench.retrieval.metrics import recall_at_k
from edgeagent.console import say
from edgeagent.manifest import write_manifest

if TYPE_CHECKING:
    from edgeagent.sim.render import Intrinsics

__all__ = ["overlap_fractions", "backproject_depth", "bench_sim", "view_cache_figures"]


def overlap_fractions(
    pts_world: np.ndarray,
    cams: list[tuple[Intrinsics, np.ndarray]],
    depths: list[np.ndarray | None] | None = None,
    depth_tol: float = 0.05,
    view_from: np.ndarray | None = None,
    max_angle_deg: float = 180.0,
) -> np.ndarray:
    """Fraction of site-frame points (P, 3) visible in each camera.

    ``cams``: per camera (intrinsics, with any lens distortion; cam_from_world (3, 4)); ``depths``: optional
    z-depth maps (metres, any size) for an occlusion test with relative tolerance ``depth_tol``. With
    ``view_from`` (3,) (the querying camera's centre, site frame) a point counts only if the two viewing
    rays meet at it within ``max_angle_deg``: beyond ~40 degrees of viewpoint change SIFT-class features
    stop matching, so such overlap is of no use to registration. Returns (n_cams,) in [0, 1].
    """
    out = np.zeros(len(cams))
    if len(pts_world) == 0:
        return out
    ph = np.c_[pts_world, np.ones(len(pts_world))]
    for j, (cam, cfw) in enumerate(cams):
        w, h = cam.width, cam.height
        pc = ph @ np.asarray(cfw).T
        z = pc[:, 2]
        front = z > 1e-6
        uv = cam.project(pc[front])
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        vis = np.zeros(len(z), bool)
        fi = np.where(front)[0][inside]
        vis[fi] = True
        if depths is not None and depths[j] is not None and len(fi):
            d = depths[j]
            col = np.clip((uv[inside, 0] * d.shape[1] / w).astype(int), 0, d.shape[1] - 1)
            row = np.clip((uv[inside, 1] * d.shape[0] / h).astype(int), 0, d.shape[0] - 1)
            dz = d[row, col]
            ok = np.isfinite(dz) & (dz > 0) & (z[fi] <= dz * (1 + depth_tol))
            vis[fi[~ok]] = False
        if view_from is not None and max_angle_deg < 180.0:
            c_j = -np.asarray(cfw)[:, :3].T @ np.asarray(cfw)[:, 3]
            a = np.asarray(view_from, float) - pts_world
            b = c_j - pts_world
            cos = (a * b).sum(1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-12)
            vis &= cos >= np.cos(np.radians(max_angle_deg))
        out[j] = vis.mean()
    return out


# -- synthetic site ----------------------------------------------------------------------------------


def backproject_depth(
    depth: np.ndarray, cam: Intrinsics, cam_from_world: np.ndarray, stride: int = 8
) -> np.ndarray:
    """Site-frame points (P, 3) of every ``stride``-th pixel of a z-depth map (metres; 0/inf = no hit) at
    the camera's image size, through the camera (with its lens distortion). Pixel (row v, column u) is
    taken at image coordinates (u, v), half a pixel from its centre: well below this overlap measure's
    resolution."""
    h, w = depth.shape
    v, u = np.mgrid[stride // 2 : h : stride, stride // 2 : w : stride]
    z = depth[v, u].astype(np.float64)
    ok = np.isfinite(z) & (z > 0)
    u, v, z = u[ok], v[ok], z[ok]
    xc = cam.backproject(u, v, z)
    R, t = cam_from_world[:, :3], cam_from_world[:, 3]
    return (xc - t) @ R


def _sim_cameras(gt: Path) -> tuple[list[str], list[tuple[Intrinsics, np.ndarray]]]:
    from edgeagent.sim.colmap_text import read_model

    intr, images = read_model(gt)
    return [im.name for im in images], [(intr[im.camera_id], im.pose.matrix) for im in images]


def _load_depth(path: Path, stride: int = 1) -> np.ndarray | None:
    if not path.is_file():
        return None
    d = np.load(path)
    return d[::stride, ::stride] if stride > 1 else d


#: A survey point counts as seen "like the frame" only within this viewing-angle change (degrees).
MAX_VIEW_ANGLE_DEG = 30.0
#: Positives: survey images whose overlap score is at least this fraction of the frame's best.
POSITIVE_FRACTION = 0.8


def _proxy_bundle(root: Path, sim_dir: Path, names: list[str], desc, db: np.ndarray) -> Path:
    """A bundle folder without SfM for measuring re-ranking: every full-resolution survey SIFT keypoint
    (OpenCV, 4000 per image) stands in for a tie point (a real bundle keeps only those with a 3D point,
    so this proxy has more distractors, not fewer)."""
    import cv2

    from edgeagent.retrieval.methods import STATE_DIR

    root.mkdir(parents=True, exist_ok=True)
    sift = cv2.SIFT_create(nfeatures=4000)
    kps, ds, offs = [], [], [0]
    for n in names:
        grey = cv2.imread(str(sim_dir / "survey" / "images" / n), cv2.IMREAD_GRAYSCALE)
        k, d = sift.detectAndCompute(grey, None)
        kps.append(np.array([p.pt for p in k], np.float32).reshape(-1, 2))
        ds.append(np.clip(d, 0, 255).astype(np.uint8).reshape(-1, 128))
        offs.append(offs[-1] + len(k))
    np.savez(
        root / "features.npz",
        keypoints=np.concatenate(kps),
        point3d_ids=np.arange(offs[-1], dtype=np.int64),
        descriptors=np.concatenate(ds),
        offsets=np.array(offs, np.int64),
        names=np.array(names, dtype=str),
    )
    np.save(root / "descriptors.npy", db)
    info = {"method": desc.method, **desc.save(root / STATE_DIR)}
    manifest = {"images": [{"name": n} for n in names], "descriptor": info, "features": {"normalization": "L2"}}
    write_manifest(root, manifest)
    return root


def bench_sim(
    sim_dir: Path, k: int = 32, pca: int = 0, ref: Path | None = None, rerank_proxy_dir: Path | None = None
) -> dict:
    """recall@1/@3 of crane frames against the survey on a simulator output (see the module docstring).

    Without ``ref`` the VLAD codebook is trained on the survey images downscaled as a bundle stores them
    (long side 512); with ``ref`` (a bundle built from this sim's survey) its stored descriptors are used
    and the geometric re-ranking is measured as well.
    """
    from edgeagent.retrieval.base import load_image_rgb, resize_long_side
    from edgeagent.retrieval.retriever import Retriever
    from edgeagent.retrieval.vlad import VladDescriptor

    survey_gt = sim_dir / "survey" / "gt"
    s_names, s_cams = _sim_cameras(survey_gt)
    s_depth = [_load_depth(survey_gt / "depth" / f"{Path(n).stem}.npy", 4) for n in s_names]
    if any(d is None for d in s_depth):
        missing = s_names[[d is None for d in s_depth].index(True)]
        raise RuntimeError(f"{survey_gt / 'depth'}: no depth map for {missing}; overlap needs survey depth")
    # Survey points (every 4th depth pixel of the quarter-size map) for the reverse overlap.
    s_pts = [
        backproject_depth(d, cam.scaled(d.shape[1], d.shape[0]), cfw, stride=4)
        for (cam, cfw), d in zip(s_cams, s_depth, strict=True)
    ]
    retriever = None
    if ref is not None:
        retriever = Retriever(ref, top_k=3, rerank=True)
        db_names = retriever.names
        desc = retriever.descriptor
        db = retriever.matrix
    else:
        imgs = [resize_long_side(load_image_rgb(sim_dir / "survey" / "images" / n), 512)[0] for n in s_names]
        desc = VladDescriptor(k=k, pca_dim=pca)
        t = time.perf_counter()
        desc.train(imgs)
        say(f"sim: codebook on {len(imgs)} survey images in {time.perf_counter() - t:.1f} s")
        db = np.stack([desc.describe(i) for i in imgs])
        db_names = s_names
        if rerank_proxy_dir is not None:
            retriever = Retriever(
                _proxy_bundle(rerank_proxy_dir, sim_dir, s_names, desc, db), top_k=3, rerank=True, descriptor=desc
            )
    col = {n: i for i, n in enumerate(db_names)}
    order = [col[n] for n in s_names]  # GT survey order -> database rows
    ranked, reranked, best, good, times, overlaps, seq = [], [], [], [], [], [], []
    frames = sorted((sim_dir / "cameras").glob("*/frames/*.png"))
    if not frames:
        raise RuntimeError(f"{sim_dir / 'cameras'}: no crane-camera frames (*/frames/*.png)")
    gt_cache: dict[Path, dict] = {}
    for fi, fpath in enumerate(frames):
        cam_dir = fpath.parent.parent
        if cam_dir not in gt_cache:
            names, cams = _sim_cameras(cam_dir / "gt")
            gt_cache[cam_dir] = dict(zip(names, cams, strict=True))
        cam, cfw = gt_cache[cam_dir][fpath.name]
        depth = np.load(cam_dir / "gt" / "depth" / f"{fpath.stem}.npy")
        centre = -cfw[:, :3].T @ cfw[:, 3]
        pts = backproject_depth(depth, cam, cfw, stride=12)
        fwd = overlap_fractions(pts, s_cams, s_depth, view_from=centre, max_angle_deg=MAX_VIEW_ANGLE_DEG)
        frame_cam = [(cam, cfw)]
        small = depth[::4, ::4]
        back = np.array([overlap_fractions(p, frame_cam, [small])[0] for p in s_pts])
        ov = np.minimum(fwd, back)
        overlaps.append(ov)
        gt_rows = [order[j] for j in np.argsort(-ov)]
        best.append({gt_rows[0]} if ov.max() > 0 else set())
        good.append({order[j] for j in np.where(ov >= POSITIVE_FRACTION * ov.max())[0]} if ov.max() > 0 else set())
        frame = load_image_rgb(fpath)
        t = time.perf_counter()
        q = desc.describe(frame)
        times.append(time.perf_counter() - t)
        ranked.append(np.argsort(-(db @ q), kind="stable")[:10])
        seq.append((cam_dir.name, q, cfw))
        if retriever is not None:
            c = retriever.query(frame, q)
            reranked.append(np.array([x.index for x in c]))
        sys.stderr.write(f"\rsim: {fi + 1}/{len(frames)} frames")
    sys.stderr.write("\n")
    ranked = np.stack(ranked)
    out = {
        "frames": len(frames),
        "survey_images": len(s_names),
        "recall_at_1": recall_at_k(ranked, good, 1),
        "recall_at_3": recall_at_k(ranked, good, 3),
        "recall_at_1_best": recall_at_k(ranked, best, 1),
        "recall_at_3_best": recall_at_k(ranked, best, 3),
        "positives_per_frame": float(np.mean([len(g) for g in good])),
        "best_overlap_median": float(np.median([o.max() for o in overlaps])),
        "frame_describe_s": float(np.median(times)),
    }
    if reranked:
        rr = np.stack(reranked)
        out["reranked_recall_at_1"] = recall_at_k(rr, good, 1)
        out["reranked_recall_at_1_best"] = recall_at_k(rr, best, 1)
    out["view_cache"] = view_cache_figures(seq, db, [db_names[int(r[0])] for r in ranked], db_names)
    return out


def view_cache_figures(
    seq, db: np.ndarray, top1: list[str], names: list[str], below: float = 0.85, view_below: float = 0.85
) -> dict:
    """Replay each camera's frames through ViewCache and compare its triggers with GT view changes.

    ``seq``: per frame (camera name, descriptor, GT cam_from_world) in frame order. A GT view change is
    a rotation of more than 2 degrees or a move of more than 0.5 m since the frame of the cached choice.
    """
    from edgeagent.geometry import rotation_angle_deg
    from edgeagent.retrieval.retriever import ViewCache

    vc = ViewCache(db, names, below, view_below)
    anchor: dict[str, np.ndarray] = {}
    tp = fp = fn = retrieved = 0
    for (cam, q, cfw), choice in zip(seq, top1, strict=True):
        dec = vc.check(cam, q)
        moved = False
        if cam in anchor:
            a = anchor[cam]
            rot = rotation_angle_deg(cfw[:, :3] @ a[:, :3].T)
            dc = np.linalg.norm(-cfw[:, :3].T @ cfw[:, 3] + a[:, :3].T @ a[:, 3])
            moved = rot > 2.0 or dc > 0.5
            tp += int(dec.view_changed and moved)
            fp += int(dec.view_changed and not moved)
            fn += int(moved and not dec.view_changed)
        if dec.retrieve:
            retrieved += 1
            vc.choose(cam, choice, q)
            anchor[cam] = cfw
    return {
        "reretrieve_below": below,
        "view_change_below": view_below,
        "retrieved_fraction": retrieved / max(1, len(seq)),
        "view_change_precision": tp / (tp + fp) if tp + fp else float("nan"),
        "view_change_recall": tp / (tp + fn) if tp + fn else float("nan"),
    }
