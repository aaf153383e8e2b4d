"""edgeagent bench retrieval: recall@k of the global descriptor on the synthetic site and on real photos.

Synthetic site (``--sim DIR``, output of ``edgeagent sim generate``): the survey images are the database,
every crane-camera frame is a query. Ground truth is geometric: the frame's depth map is back-projected
through its GT camera, the points are projected into every survey camera (occlusion checked against the
survey depth map where the simulator wrote one) and the survey image seeing the largest fraction of
them is the frame's best match. ``recall_at_k`` is the fraction of frames whose best match is among the
top k retrieved; ``recall_at_k_top3`` is the laxer "any of the top k is among the 3 best".

Real photos (``--lund DIR``, a folder of overlapping photos): a pycolmap reconstruction (cached under
``--work``) gives the tie points; each image in turn is the query against all others, the codebook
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

import numpy as np

HELP = "recall@k of the global descriptor on the synthetic site and on real photos"

__all__ = [
    "HELP",
    "configure",
    "run",
    "recall_at_k",
    "overlap_fractions",
    "backproject_depth",
    "lund_reconstruction",
    "shared_tie_points",
    "bench_lund",
    "bench_sim",
    "bench_timing",
]


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    p.add_argument("--sim", metavar="DIR", help="simulator output (edgeagent sim generate)")
    p.add_argument("--lund", metavar="DIR", help="folder of overlapping photos, e.g. ../shared/data/lund/images")
    p.add_argument(
        "--work", metavar="DIR", default="/tmp/edgeagent-bench-retrieval", help="cache for the SfM model of --lund"
    )
    p.add_argument("--ref", metavar="REF", help="bundle built from --sim's survey: use its descriptors and re-rank")
    p.add_argument("--k", type=int, default=64, help="VLAD codebook size (default 64)")
    p.add_argument("--pca", type=int, default=0, help="VLAD PCA-whitened dimension (0 = off)")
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
    cams: list[tuple[np.ndarray, np.ndarray, int, int]],
    depths: list[np.ndarray | None] | None = None,
    depth_tol: float = 0.05,
) -> np.ndarray:
    """Fraction of site-frame points (P, 3) visible in each camera.

    ``cams``: per camera (K (3, 3) px, cam_from_world (3, 4), width, height); ``depths``: optional z-depth
    maps (metres) for an occlusion test with relative tolerance ``depth_tol``. Returns (n_cams,) in [0, 1].
    """
    out = np.zeros(len(cams))
    if len(pts_world) == 0:
        return out
    ph = np.c_[pts_world, np.ones(len(pts_world))]
    for j, (K, cfw, w, h) in enumerate(cams):
        pc = ph @ np.asarray(cfw).T
        z = pc[:, 2]
        front = z > 1e-6
        uv = (pc[front] @ np.asarray(K).T)[:, :2] / z[front, None]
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
        out[j] = vis.mean()
    return out


# -- real photos (lund) -------------------------------------------------------------------------------


def lund_reconstruction(images: Path, work: Path):
    """pycolmap SfM of ``images`` cached in ``work`` (database.db, sparse/); returns the largest model."""
    import pycolmap

    work.mkdir(parents=True, exist_ok=True)
    sparse = work / "sparse"
    if (sparse / "images.bin").is_file():
        return pycolmap.Reconstruction(str(sparse))
    db = work / "database.db"
    if db.exists():
        db.unlink()
    _say(f"lund: SIFT + exhaustive matching + incremental mapping of {images} (cached in {work}) ...")
    t = time.perf_counter()
    opts = pycolmap.FeatureExtractionOptions()
    opts.sift.max_num_features = 4000
    opts.num_threads = 2
    pycolmap.extract_features(str(db), str(images), extraction_options=opts, device=pycolmap.Device.cpu)
    pycolmap.match_exhaustive(str(db), device=pycolmap.Device.cpu)
    tmp = work / "sparse_tmp"
    tmp.mkdir(exist_ok=True)
    recs = pycolmap.incremental_mapping(str(db), str(images), str(tmp))
    if not recs:
        raise RuntimeError(f"{images}: pycolmap reconstructed no model")
    best = max(recs.values(), key=lambda r: r.num_reg_images())
    sparse.mkdir(exist_ok=True)
    best.write_binary(str(sparse))
    _say(f"lund: {best.num_reg_images()} images, {best.num_points3D()} points in {time.perf_counter() - t:.0f} s")
    return best


def shared_tie_points(rec) -> tuple[list[str], np.ndarray]:
    """Names (sorted) and the (n, n) matrix of 3D points each pair of registered images shares."""
    ims = sorted((rec.image(i) for i in rec.reg_image_ids()), key=lambda im: im.name)
    sets = [{p.point3D_id for p in im.points2D if p.has_point3D()} for im in ims]
    n = len(ims)
    s = np.zeros((n, n), np.int64)
    for a in range(n):
        for b in range(a + 1, n):
            s[a, b] = s[b, a] = len(sets[a] & sets[b])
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
    """Same protocol with pycolmap's VisualIndex built on the others' (RootSIFT) descriptors."""
    import pycolmap

    n = len(feats)
    ranked = []
    for q in range(n):
        others = [i for i in range(n) if i != q]
        vi = pycolmap.VisualIndex.create(128, 64)
        bo = pycolmap.VisualIndex.BuildOptions()
        bo.num_visual_words = words
        bo.num_threads = 2
        bo.num_iterations = 10
        bo.num_rounds = 1
        vi.build(bo, np.concatenate([feats[i] for i in others]).astype(np.float32))
        io = pycolmap.VisualIndex.IndexOptions()
        io.num_threads = 2
        for i in others:
            kp = np.zeros((len(feats[i]), 4), np.float32)
            vi.add(io, i, kp, feats[i].astype(np.float32))
        vi.prepare()
        qo = pycolmap.VisualIndex.QueryOptions()
        qo.num_threads = 2
        scores: list = []
        vi.query(qo, np.zeros((len(feats[q]), 4), np.float32), feats[q].astype(np.float32), scores)
        order = [s.image_id for s in sorted(scores, key=lambda s: -s.score)]
        rest = [i for i in others if i not in set(order)]
        ranked.append(np.array(order + rest))
    return np.stack(ranked)


def bench_lund(images: Path, work: Path, k: int = 64, pca: int = 0, visual_index: bool = True) -> dict:
    """Leave-one-out recall@1/@3 on a folder of real photos (see the module docstring)."""
    from edgeagent.retrieval.base import load_image_rgb
    from edgeagent.retrieval.vlad import VladParams, sift_features

    rec = lund_reconstruction(images, work)
    names, shared = shared_tie_points(rec)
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


def backproject_depth(depth: np.ndarray, K: np.ndarray, cam_from_world: np.ndarray, stride: int = 8) -> np.ndarray:
    """Site-frame points (P, 3) of every ``stride``-th pixel of a z-depth map (metres; 0/inf = no hit)."""
    h, w = depth.shape
    v, u = np.mgrid[stride // 2 : h : stride, stride // 2 : w : stride]
    z = depth[v, u].astype(np.float64)
    ok = np.isfinite(z) & (z > 0)
    u, v, z = u[ok], v[ok], z[ok]
    xc = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)
    R, t = cam_from_world[:, :3], cam_from_world[:, 3]
    return (xc - t) @ R


def _sim_cameras(gt: Path) -> tuple[list[str], list[tuple[np.ndarray, np.ndarray, int, int]]]:
    from edgeagent.sim.colmap_text import read_model

    intr, images = read_model(gt)
    names, cams = [], []
    for im in images:
        k = intr[im.camera_id]
        K = np.array([[k.fx, 0, k.cx], [0, k.fy, k.cy], [0, 0, 1.0]])
        names.append(im.name)
        cams.append((K, im.pose.matrix, k.width, k.height))
    return names, cams


def _load_depth(path: Path, stride: int = 1) -> np.ndarray | None:
    if not path.is_file():
        return None
    d = np.load(path)
    return d[::stride, ::stride] if stride > 1 else d


def bench_sim(sim_dir: Path, k: int = 64, pca: int = 0, ref: Path | None = None) -> dict:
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
    col = {n: i for i, n in enumerate(db_names)}
    order = [col[n] for n in s_names]  # GT survey order -> database rows
    ranked, reranked, best, top3, times = [], [], [], [], []
    frames = sorted((sim_dir / "cameras").glob("*/frames/*.png"))
    if not frames:
        raise RuntimeError(f"{sim_dir / 'cameras'}: no crane-camera frames (*/frames/*.png)")
    gt_cache: dict[Path, dict] = {}
    for fi, fpath in enumerate(frames):
        cam_dir = fpath.parent.parent
        if cam_dir not in gt_cache:
            names, cams = _sim_cameras(cam_dir / "gt")
            gt_cache[cam_dir] = dict(zip(names, cams, strict=True))
        K, cfw, _, _ = gt_cache[cam_dir][fpath.name]
        depth = np.load(cam_dir / "gt" / "depth" / f"{fpath.stem}.npy")
        pts = backproject_depth(depth, K, cfw, stride=12)
        ov = overlap_fractions(pts, s_cams, s_depth)
        gt_rows = [order[j] for j in np.argsort(-ov)]
        best.append({gt_rows[0]} if ov.max() > 0 else set())
        top3.append(set(gt_rows[:3]) if ov.max() > 0 else set())
        frame = load_image_rgb(fpath)
        t = time.perf_counter()
        q = desc.describe(frame)
        times.append(time.perf_counter() - t)
        ranked.append(np.argsort(-(db @ q), kind="stable")[:10])
        if retriever is not None:
            c = retriever.query(frame, q)
            reranked.append(np.array([x.index for x in c]))
        sys.stderr.write(f"\rsim: {fi + 1}/{len(frames)} frames")
    sys.stderr.write("\n")
    ranked = np.stack(ranked)
    out = {
        "frames": len(frames),
        "survey_images": len(s_names),
        "recall_at_1": recall_at_k(ranked, best, 1),
        "recall_at_3": recall_at_k(ranked, best, 3),
        "recall_at_1_top3": recall_at_k(ranked, top3, 1),
        "recall_at_3_top3": recall_at_k(ranked, top3, 3),
        "frame_describe_s": float(np.median(times)),
    }
    if reranked:
        rr = np.stack(reranked)
        out["reranked_recall_at_1"] = recall_at_k(rr, best, 1)
        out["reranked_recall_at_1_top3"] = recall_at_k(rr, top3, 1)
    return out


def bench_timing(dim: int, n_db: int = 1000, repeats: int = 200) -> dict:
    """Median describe time of a 1920x1080 frame (s) and top-3 query time over ``n_db`` descriptors (ms)."""
    import cv2

    from edgeagent.retrieval.retriever import top_k_cosine
    from edgeagent.retrieval.vlad import VladDescriptor

    rng = np.random.default_rng(0)
    # A textured 1080p frame: tiled real-looking noise so SIFT finds its full keypoint budget.
    base = rng.integers(0, 255, (135, 240, 3), dtype=np.uint8)
    frame = cv2.GaussianBlur(cv2.resize(base, (1920, 1080), interpolation=cv2.INTER_CUBIC), (0, 0), 2)
    v = VladDescriptor()
    v.train([frame])
    times = []
    for _ in range(7):
        t = time.perf_counter()
        v.describe(frame)
        times.append(time.perf_counter() - t)
    db = rng.standard_normal((n_db, dim)).astype(np.float32)
    db /= np.linalg.norm(db, axis=1, keepdims=True)
    q = db[0].copy()
    qt = []
    for _ in range(repeats):
        t = time.perf_counter()
        top_k_cosine(db, q, 3)
        qt.append(time.perf_counter() - t)
    return {"describe_s": float(np.median(times)), "query_ms": float(np.median(qt) * 1e3), "query_db": n_db, "dim": dim}


def run(args: argparse.Namespace) -> int:
    out: dict = {}
    timing = bench_timing(dim=args.k * 128 if not args.pca else args.pca)
    out.update(timing)
    if args.sim:
        sim = bench_sim(Path(args.sim), args.k, args.pca, Path(args.ref) if args.ref else None)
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
