"""Retrieval on a real reference bundle: the tiny synthetic site's survey, built by pycolmap SfM.

``survey build`` calls build_bundle_descriptors, so the bundle arrives with descriptors.npy and its
codebook; the crane frames of the same site must find survey images they can register against.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from edgeagent.retrieval.base import load_image_rgb
from edgeagent.retrieval.retriever import Retriever, ViewCache


def test_bundle_descriptors_and_reranked_query(reference_tiny, sim_tiny):
    from edgeagent.survey.bundle import ReferenceBundle

    bundle = ReferenceBundle.load(reference_tiny)
    assert bundle.descriptors is not None and bundle.descriptors.shape[0] == len(bundle.image_names)
    assert bundle.manifest["descriptor"]["method"] == "vlad"
    r = Retriever(bundle, top_k=3, rerank=True)
    frames = sorted(Path(sim_tiny, "cameras").glob("*/frames/*.png"))
    assert frames
    frame = load_image_rgb(frames[0])
    cands = r.query(frame)
    assert len(cands) == 3 and all(c.name in bundle.image_names for c in cands)
    # The chosen survey image shares geometrically verified tie points with the frame (COLMAP RootSIFT
    # in the bundle against OpenCV RootSIFT of the frame: one descriptor space).
    assert cands[0].n_verified >= 15, cands
    vc = ViewCache(r.matrix, r.names, 0.85)
    d = r.describe(frame)
    assert vc.check("jib", d).retrieve
    vc.choose("jib", cands[0].name, d)
    assert not vc.check("jib", d).retrieve
    assert np.isclose(vc.similarity("jib", d), r.similarity(d, cands[0].name))
