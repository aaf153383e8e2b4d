"""One tick's stages on a simulated site, one camera at a time: the old path (retrieval re-ranking, then
``register_frame``) against the daemon's (one SIFT, cosine top-k, pnp ranks the views), with the camera-
centre error against the ground truth for both. The figures of docs/daemon.md "Throughput (issue 19)".

Usage: python scripts/profile_tick.py SIM_DIR REF_DIR [STEP]   (every STEP-th frame of each camera)
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from edgeagent.config import parse_config
from edgeagent.registration import pnp, register_frame, survey_view
from edgeagent.retrieval.retriever import Retriever, view_thumbnail
from edgeagent.sim.colmap_text import read_model
from edgeagent.survey.bundle import ReferenceBundle


def main(sim: Path, ref: Path, step: int) -> None:
    cfg = parse_config(f'[site]\nreference="{ref}"\n[registration]\nmethod="pnp"\nmin_inliers=20\ndensify="none"\n', "<p>")
    bundle = ReferenceBundle.load(ref)
    retriever = Retriever(bundle, top_k=3, rerank=True)
    frames = []
    for cam in sorted(p.name for p in (sim / "cameras").iterdir()):
        _, gts = read_model(sim / "cameras" / cam / "gt")
        gt = {g.name: -g.pose.R.T @ g.pose.t for g in gts}
        for p in sorted((sim / "cameras" / cam / "frames").glob("*.png"))[::step]:
            frames.append((cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB), gt[p.name]))
    times: dict[str, list[float]] = {}

    def timed(key: str, fn: Callable[[], Any]) -> Any:
        t0 = time.perf_counter()
        out = fn()
        times.setdefault(key, []).append(1e3 * (time.perf_counter() - t0))
        return out

    for fr, _ in frames[:2]:  # warm the caches (survey views, tie features, indices)
        register_frame(fr, bundle, [c.name for c in retriever.query(fr)], cfg)
    err_old, err_new = [], []
    for fr, centre in frames:
        timed("thumbnail", lambda fr=fr: view_thumbnail(fr))
        desc = timed("describe", lambda fr=fr: retriever.describe(fr))
        cands = timed("rank", lambda desc=desc: retriever.rank(desc))
        ranked = timed("old: re-rank", lambda fr=fr, cands=cands: retriever.verify(fr, cands))
        old = timed("old: register_frame", lambda fr=fr, ranked=ranked: register_frame(fr, bundle, [c.name for c in ranked], cfg))
        err_old.append(np.linalg.norm(old.camera_centre - centre) if old.ok else np.nan)
        feats = timed("new: sift", lambda fr=fr: pnp.sift_features(fr))
        views = [survey_view(bundle, c.name) for c in cands]
        new = timed("new: register_pnp", lambda fr=fr, views=views, feats=feats: pnp.register_pnp(
            fr, views, cfg.registration, frame_features=feats, rank_views=True))
        err_new.append(np.linalg.norm(new.camera_centre - centre) if new.ok else np.nan)
    eo, en = np.array(err_old), np.array(err_new)
    med = {k: float(np.median(v)) for k, v in times.items()}
    print(f"{len(frames)} frames; ok old {np.isfinite(eo).sum()}, new {np.isfinite(en).sum()}; centre error median "
          f"old {np.nanmedian(eo):.4f} m, new {np.nanmedian(en):.4f} m")
    for k, v in med.items():
        print(f"  {k:22s} median {v:8.1f} ms")
    print(f"  retrieving tick: old {med['describe'] + med['rank'] + med['old: re-rank'] + med['old: register_frame']:.0f} ms, "
          f"new {med['describe'] + med['rank'] + med['new: sift'] + med['new: register_pnp']:.0f} ms; same-view tick: old "
          f"{med['describe'] + med['old: register_frame']:.0f} ms, new {med['thumbnail'] + med['new: sift'] + med['new: register_pnp']:.0f} ms")


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3]) if len(sys.argv) > 3 else 5)
