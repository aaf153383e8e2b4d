"""``edgeagent bench retrieval --lund DIR``: recall@k of the global descriptor on real photos.

Real photos (``--lund DIR``, a folder of overlapping photos): pycolmap SIFT matching with two-view
verification (cached under ``--work``) gives the tie points each pair shares; each image in turn is the query against all others, the codebook
trained on the others only (leave-one-out), and its best match is the image sharing the most tie points.
The same protocol is run for pycolmap's ``VisualIndex`` (vocabulary tree) for comparison.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from edgeagent.bench.retrieval.metrics import recall_at_k
from edgeagent.console import say

__all__ = ["lund_matches", "bench_lund"]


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
        say(f"lund: SIFT + exhaustive matching of {images} (cached in {work}) ...")
        t = time.perf_counter()
        opts = pycolmap.FeatureExtractionOptions()
        opts.sift.max_num_features = 4000
        opts.num_threads = 2
        pycolmap.extract_features(str(db_path), str(images), extraction_options=opts, device=pycolmap.Device.cpu)
        pycolmap.match_exhaustive(str(db_path), device=pycolmap.Device.cpu)
        done.write_text("ok\n")
        say(f"lund: matched in {time.perf_counter() - t:.0f} s")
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
        except Exception as e:  # noqa: BLE001 - reported with its type in the figures, next to the VLAD ones
            out["visual_index"] = {"error": f"{type(e).__name__}: {e}"}
    return out
