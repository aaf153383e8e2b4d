"""The patchy profile of the simulated pointmap model: failures in patches a neighbour-support filter cannot
remove, a confidence from image cues (never the true depth edges), and the old profiles unchanged."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from edgeagent.registration.common import depth_consistency_mask
from edgeagent.sim.pointmap_model import ERROR_MODEL, OUTLIER_KINDS, PROFILES, SimulatedPointmap, visible_cues


def _rgb(path: Path) -> np.ndarray:
    return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)


def test_old_profiles_are_as_they_were():
    assert set(ERROR_MODEL["profiles"]) == {"site", "zero-shot"}  # sim.json records what it always did
    assert not any(k.startswith(("patch_", "thin_", "wet_", "sky_")) or k in ("conf_image_edges", "conf_w_saturation")
                   for k in PROFILES["site"])
    patchy = PROFILES["patchy"]
    assert {k: patchy[k] for k in PROFILES["site"]} == PROFILES["site"]


def test_edge_cue_comes_from_the_image_not_the_true_depth_edges():
    # A flat grey image over a depth step: no image edge, a depth edge down the middle.
    h, w = 40, 60
    z = np.where(np.arange(w)[None, :] < 30, 10.0, 20.0) * np.ones((h, 1))
    u, v = np.meshgrid(np.arange(w) - w / 2, np.arange(h) - h / 2)
    x = np.stack([u / 50 * z, v / 50 * z, z], -1)
    valid = np.ones((h, w), bool)
    flat = np.full((h, w, 3), 128, np.uint8)
    assert visible_cues(flat, x, valid, 0.05, image_edges=False).edge[:, 29:31].min() > 0.9
    assert visible_cues(flat, x, valid, 0.05, image_edges=True).edge.max() < 1e-3
    # An image edge where there is no depth edge is what the image cue sees.
    striped = flat.copy()
    striped[:, 10:] = 250
    img_cue = visible_cues(striped, x, valid, 0.05, image_edges=True)
    assert img_cue.edge[:, 9:11].max() > 0.9 and img_cue.saturation[:, 40:].mean() > 0.9


@pytest.fixture(scope="module")
def outcome(sim_tiny: Path):
    meta = json.loads((sim_tiny / "sim.json").read_text())
    cam = meta["cameras"][0]
    names = [im["name"] for im in meta["survey"]["images"]]
    model = SimulatedPointmap(sim_tiny, profile="patchy", seed=0)
    counts = {name: [0, 0] for name in OUTLIER_KINDS.values()}
    sizes: dict[str, list[int]] = {name: [] for name in OUTLIER_KINDS.values()}
    for k in range(3):
        frame = _rgb(sim_tiny / "cameras" / cam["name"] / cam["frames"][2 * k]["file"])
        name = names[3 * k + 1]
        out, t = model.infer_with_truth(frame, _rgb(sim_tiny / "survey" / "images" / name), survey_name=name)
        for pts, conf, kinds in ((out.pts_frame, out.conf_frame, t.outlier_kind_frame),
                                 (out.pts_survey, out.conf_survey, t.outlier_kind_survey)):
            confident = conf > 3.0
            keep, _ = depth_consistency_mask(pts, confident)
            for code, kind in OUTLIER_KINDS.items():
                sel = (kinds == code) & confident
                counts[kind][0] += int(sel.sum())
                counts[kind][1] += int((sel & keep).sum())
                _, _, stats, _ = cv2.connectedComponentsWithStats((kinds == code).astype(np.uint8))
                sizes[kind] += stats[1:, cv2.CC_STAT_AREA].tolist()
    return counts, sizes


def test_patch_failures_come_in_patches_the_filter_keeps(outcome):
    counts, sizes = outcome
    for kind in ("object", "thin", "reflective"):
        assert counts[kind][0] > 0, kind
    # Random outliers are isolated pixels: the neighbour-support filter removes (nearly) all of them ...
    assert counts["random"][1] <= 0.01 * counts["random"][0]
    # ... a patch agrees with itself: most of its confident pixels survive the filter.
    for kind in ("object", "reflective"):
        assert counts[kind][1] >= 0.5 * counts[kind][0], (kind, counts[kind])
        assert np.median(sizes[kind]) >= 20, (kind, np.median(sizes[kind]))
