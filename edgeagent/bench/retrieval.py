"""edgeagent bench retrieval: recall@k of the global descriptor on the synthetic site and on real photos.

Synthetic site (``--sim DIR``, output of ``edgeagent sim generate``): the survey images are the database,
every crane-camera frame is a query. Ground truth is geometric, from the simulator's GT poses and depth
maps: a survey image's *overlap score* with a frame is the smaller of (a) the fraction of the frame's
back-projected depth points it sees unoccluded (checked against its own depth map) from a viewing
direction within 30 degrees of the frame's, and (b) the fraction of its own back-projected points that
the frame sees. (a) alone saturates (a 50 m survey view sees all of a crane frame); (b) penalises views
that see the frame's area only as a small part of a much larger footprint. Positives are the survey
images scoring at least 80 % of the frame's best; ``recall_at_k`` is the fraction of frames with a
positive in the top k, ``recall_at_k_best`` the strict "the best-scoring image is in the top k".

Real photos (``--lund DIR``, a folder of overlapping photos): pycolmap SIFT matching with two-view
verification (cached under ``--work``) gives the tie points each pair shares; each image in turn is the query against all others, the codebook
trained on the others only (leave-one-out), and its best match is the image sharing the most tie points.
The same protocol is run for pycolmap's ``VisualIndex`` (vocabulary tree) for comparison.

Timings: ``describe_s`` is the median describe time of a 1920x1080 frame, ``query_ms`` the median
top-k time over 1000 random unit descriptors of the VLAD dimension.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from edgeagent.sim.render import Intrinsics

HELP = "recall@k of the global descriptor on the synthetic site and on real photos"

__all__ = [
    "HELP",
    "configure",
    "run",
    "recall_at_k",
    "overlap_fractions",
    "backproject_depth",
    "lund_matches",
    "bench_lund",
    "bench_sim",
    "bench_timing",
    "view_cache_figures",
]


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    p.add_argument("--sim", metavar="DIR", help="simulator output (edgeagent sim generate)")
    p.add_argument("--lund", metavar="DIR", help="folder of overlapping photos, e.g. ../shared/data/lund/images")
    p.add_argument(
        "--work", metavar="DIR", default="/tmp/edgeagent-bench-retrieval", help="cache for the SfM model of --lund"
    )
    p.add_argument("--ref", metavar="REF", help="bundle built from --sim's survey: use its descriptors and re-rank")
    p.add_argument("--k", type=int, default=32, help="VLAD codebook size (default 32, as VladParams)")
    p.add_argument("--pca", type=int, default=0, help="VLAD PCA-whitened dimension (0 = off)")
    p.add_argument("--no-rerank", action="store_true", help="skip the re-ranking figures on --sim")
    p.add_argument("--no-visual-index", action="store_true", help="skip the pycolmap VisualIndex comparison")


def _say(*parts) -> None:
    print(*parts, file=sys.stderr, flush=True)


# -- pure metrics -------------------------------------------------------------------------------------


def recall_at_k(ranked: np.ndarray, positives: list[set[int]], k: int) -> float:
    """Fraction of queries with a positive among their first ``k`` ranked database indices.

    ``ranked``: (q, >=k) int database indices, best first; ``positives``: per query the set of correct
    database indices. Queries with no positive are not counted.
    """
    hits = [bool(set(int(i) for i in r[:k]) & pos) for r, pos in zip(ranked, positives, strict=True) if pos]
    return float(np.mean(hits)) if hits else float("nan")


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


# -- real photos (lund) -------------------------------------------------------------------------------


def lund_matches(images: Path, work: Path) -> tuple[list[str], np.ndarray]:
    """Names (sorted) and the (n, n) matrix of verified tie points shared by each pair of photos.

    pycolmap SIFT (4000 per image) + exhaustive matching + two-view geometric verification, cached in
    ``work/database.db``. A pair's count is its number of inlier matches: the tie points the pair
    would contribute to an SfM model. (Incremental mapping of this set was tried and stalled for minutes
    in pycolmap's structure-less fallback on the shared 2-core box; the verified matches are the same
    evidence without the mapper.)
    """
    import pycolmap

    pycolmap.logging.minloglevel = 2  # glog INFO lines would drown the progress output
    work.mkdir(parents=True, exist_ok=True)
    db_path = work / "database.db"
    done = work / "matched.ok"
    if not done.is_file():
        for f in work.glob("database.db*"):
            f.unlink()
        _say(f"lund: SIFT + exhaustive matching of {images} (cached in {work}) ...")
        t = time.perf_counter()
        opts = pycolmap.FeatureExtractionOptions()
        opts.sift.max_num_features = 4000
        opts.num_threads = 2
        pycolmap.extract_features(str(db_path), str(images), extraction_options=opts, device=pycolmap.Device.cpu)
        pycolmap.match_exhaustive(str(db_path), device=pycolmap.Device.cpu)
        done.write_text("ok\n")
        _say(f"lund: matched in {time.perf_counter() - t:.0f} s")
    db = pycolmap.Database.open(str(db_path))
    try:
        ims = sorted(db.read_all_images(), key=lambda im: im.name)
        row = {im.image_id: i for i, im in enumerate(ims)}
        pair_ids, counts = db.read_two_view_geometry_num_inliers()
    finally:
        db.close()
    s = np.zeros((len(ims), len(ims)), np.int64)
    for pid, c in zip(pair_ids, counts, strict=True):
        a, b = pycolmap.pair_id_to_image_pair(pid)
        s[row[a], row[b]] = s[row[b], row[a]] = int(c)
    return [im.name for im in ims], s


def _loo_rank_vlad(feats: list[np.ndarray], k: int, pca: int) -> np.ndarray:
    """Leave-one-out ranking: for each query, codebook trained on the others; (n, n-1) ranked indices."""
    from edgeagent.retrieval.vlad import VladDescriptor

    n = len(feats)
    ranked = []
    for q in range(n):
        others = [i for i in range(n) if i != q]
        v = VladDescriptor(k=k, pca_dim=pca)
        v.train_features([feats[i] for i in others])
        db = np.stack([v.describe_features(feats[i]) for i in others])
        s = db @ v.describe_features(feats[q])
        ranked.append(np.array(others)[np.argsort(-s, kind="stable")])
    return np.stack(ranked)


def _loo_rank_visual_index(feats: list[np.ndarray], words: int) -> np.ndarray:
    """Same protocol with pycolmap's VisualIndex built on the others' (RootSIFT) descriptors.

    Raises RuntimeError when the bindings return no scores: in pycolmap 4.2.1 ``VisualIndex.query``
    returns None and leaves the list passed for the scores empty (measured here).
    """
    import pycolmap

    pycolmap.logging.minloglevel = 2
    sift = pycolmap.FeatureExtractorType.SIFT

    def fd(a: np.ndarray):
        return pycolmap.FeatureDescriptorsFloat(sift, np.ascontiguousarray(a, np.float32))

    def fk(n: int):
        return pycolmap.FeatureKeypoints([pycolmap.FeatureKeypoint(x=0.0, y=0.0) for _ in range(n)])

    n = len(feats)
    ranked = []
    for q in range(n):
        others = [i for i in range(n) if i != q]
        vi = pycolmap.VisualIndex.create(128, 64)
        bo = pycolmap.VisualIndex.BuildOptions()
        bo.num_visual_words, bo.num_threads, bo.num_iterations, bo.num_rounds = words, 2, 10, 1
        vi.build(bo, fd(np.concatenate([feats[i] for i in others])))
        io = pycolmap.VisualIndex.IndexOptions()
        io.num_threads = 2
        for i in others:
            vi.add(io, i + 1, fk(len(feats[i])), fd(feats[i]))
        vi.prepare()
        qo = pycolmap.VisualIndex.QueryOptions()
        qo.num_threads = 2
        scores: list = []
        vi.query(qo, fd(feats[q]), scores)
        if not scores:
            raise RuntimeError("VisualIndex.query returned no scores (the list passed for them stays empty)")
        order = [s.image_id - 1 for s in sorted(scores, key=lambda s: -s.score)]
        rest = [i for i in others if i not in set(order)]
        ranked.append(np.array(order + rest))
    return np.stack(ranked)


def bench_lund(images: Path, work: Path, k: int = 32, pca: int = 0, visual_index: bool = True) -> dict:
    """Leave-one-out recall@1/@3 on a folder of real photos (see the module docstring)."""
    from edgeagent.retrieval.base import load_image_rgb
    from edgeagent.retrieval.vlad import VladParams, sift_features

    names, shared = lund_matches(images, work)
    p = VladParams()
    feats = [sift_features(load_image_rgb(images / n), p.long_side, p.max_keypoints)[1] for n in names]
    positives = [{int(np.argmax(shared[i]))} if shared[i].max() > 0 else set() for i in range(len(names))]
    top3 = [set(np.argsort(-shared[i])[:3].tolist()) if shared[i].max() > 0 else set() for i in range(len(names))]
    t = time.perf_counter()
    ranked = _loo_rank_vlad(feats, k, pca)
    out = {
        "images": len(names),
        "vlad": {
            "recall_at_1": recall_at_k(ranked, positives, 1),
            "recall_at_3": recall_at_k(ranked, positives, 3),
            "recall_at_3_top3": recall_at_k(ranked, top3, 3),
            "s": round(time.perf_counter() - t, 2),
        },
    }
    if visual_index:
        t = time.perf_counter()
        try:
            r2 = _loo_rank_visual_index(feats, words=256)
            out["visual_index"] = {
                "recall_at_1": recall_at_k(r2, positives, 1),
                "recall_at_3": recall_at_k(r2, positives, 3),
                "recall_at_3_top3": recall_at_k(r2, top3, 3),
                "s": round(time.perf_counter() - t, 2),
            }
        except Exception as e:  # report, do not hide the VLAD figures
            out["visual_index"] = {"error": f"{type(e).__name__}: {e}"}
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
    (root / "reference.json").write_text(json.dumps(manifest))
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
        _say(f"sim: codebook on {len(imgs)} survey images in {time.perf_counter() - t:.1f} s")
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


def bench_timing(dim: int, n_db: int = 1000, repeats: int = 200, frame: np.ndarray | None = None) -> dict:
    """Median describe time of a 1920x1080 frame (s) and top-3 query time over ``n_db`` descriptors (ms).

    ``frame``: a real camera frame (e.g. the simulator's); default a blurred-noise frame, on which SIFT
    finds its whole keypoint budget (the worst case).
    """
    import cv2

    from edgeagent.retrieval.retriever import top_k_cosine
    from edgeagent.retrieval.vlad import VladDescriptor

    rng = np.random.default_rng(0)
    if frame is None:
        base = rng.integers(0, 255, (135, 240, 3), dtype=np.uint8)
        frame = cv2.GaussianBlur(cv2.resize(base, (1920, 1080), interpolation=cv2.INTER_CUBIC), (0, 0), 2)
    frame = cv2.resize(frame, (1920, 1080), interpolation=cv2.INTER_AREA) if frame.shape[:2] != (1080, 1920) else frame
    v = VladDescriptor()
    v.train([frame])
    v.describe(frame)  # warm-up: first SIFT call allocates its pyramids
    times = []
    for _ in range(7):
        t = time.perf_counter()
        v.describe(frame)
        times.append(time.perf_counter() - t)
    db = rng.standard_normal((n_db, dim)).astype(np.float32)
    db /= np.linalg.norm(db, axis=1, keepdims=True)
    q = db[0].copy()
    # Steady state, as in the daemon: the first calls pay for BLAS thread start-up and page faults.
    for _ in range(50):
        top_k_cosine(db, q, 3)
    qt = []
    for _ in range(repeats):
        t = time.perf_counter()
        top_k_cosine(db, q, 3)
        qt.append(time.perf_counter() - t)
    return {"describe_s": float(np.median(times)), "query_ms": float(np.median(qt) * 1e3), "query_db": n_db, "dim": dim}


def run(args: argparse.Namespace) -> int:
    out: dict = {}
    frame = None
    if args.sim:
        from edgeagent.retrieval.base import load_image_rgb

        first = sorted(Path(args.sim).glob("cameras/*/frames/*.png"))
        frame = load_image_rgb(first[0]) if first else None
    timing = bench_timing(dim=args.k * 128 if not args.pca else args.pca, frame=frame)
    timing["timing_frame"] = "simulator frame" if frame is not None else "blurred noise"
    out.update(timing)
    if args.sim:
        ref = Path(args.ref) if args.ref else None
        proxy = None if ref or args.no_rerank else Path(args.work) / "sim_proxy_ref"
        sim = bench_sim(Path(args.sim), args.k, args.pca, ref, proxy)
        out["sim"] = sim
        out["recall_at_1"], out["recall_at_3"] = sim["recall_at_1"], sim["recall_at_3"]
    if args.lund:
        out["lund"] = bench_lund(Path(args.lund), Path(args.work) / "lund", args.k, args.pca, not args.no_visual_index)
        out.setdefault("recall_at_1", out["lund"]["vlad"]["recall_at_1"])
        out.setdefault("recall_at_3", out["lund"]["vlad"]["recall_at_3"])
    _say(json.dumps(out, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0
