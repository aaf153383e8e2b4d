"""The clouds ``edgeagent bench changes`` fuses, on one frame of the tiny simulated site with its real SfM
bundle: survey images from the retriever (GT overlap only without descriptors, and said so), and the
``2dfm-ransac`` source on pnp's pose (the daemon's ``pose_refine = "pnp"``) apart from the Sim3 alone."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from edgeagent.bench.changes import SOURCE_LABELS, SOURCES, FrameSources
from edgeagent.bench.registration import SURVEY_BY_GT_OVERLAP, SURVEY_BY_RETRIEVAL, Site, survey_picker
from edgeagent.config import Config
from edgeagent.oneshot import read_rgb
from edgeagent.survey.bundle import ReferenceBundle


@pytest.fixture(scope="module")
def site(sim_tiny) -> Site:
    return Site(Path(sim_tiny))


def test_survey_images_come_from_the_retriever_and_the_fallback_is_named(site, reference_tiny):
    from edgeagent.retrieval.retriever import Retriever

    bundle = ReferenceBundle.load(reference_tiny)
    cfg = Config()
    frame = site.frames[-1]
    rgb = read_rgb(frame["file"])
    pick, choice = survey_picker(bundle, cfg)
    assert choice == SURVEY_BY_RETRIEVAL
    want = [c.name for c in Retriever(bundle, top_k=cfg.retrieval.top_k, rerank=cfg.retrieval.rerank).query(rgb)]
    assert pick(rgb, frame) == want
    bundle.descriptors = None  # a bundle built without global descriptors
    pick, choice = survey_picker(bundle, cfg)
    assert choice == SURVEY_BY_GT_OVERLAP
    assert len(pick(rgb, frame)) == 3


def test_the_registration_source_is_the_daemons_pnp_pose_and_the_sim3_one_is_apart(sim_tiny, site, reference_tiny):
    assert set(SOURCE_LABELS) == set(SOURCES)
    bundle = ReferenceBundle.load(reference_tiny)
    feed = FrameSources(Path(sim_tiny), site, bundle, ["2dfm-ransac", "2dfm-ransac-sim3", "pnp"])
    assert feed.survey_choice == SURVEY_BY_RETRIEVAL
    assert feed.cfg.registration.pose_refine == "pnp" and feed.cfg_sim3.registration.pose_refine == "none"
    clouds = feed.clouds(site.frames[0], 1_000_000.0)
    assert set(clouds) == {"2dfm-ransac", "2dfm-ransac-sim3", "pnp"}, feed.counts
    assert feed.counts["2dfm-ransac"] == {"fed": 1, "pnp_pose_adopted": 1}
    # pnp ran as the daemon runs a camera's frame: its ok result went into the camera's self-calibration
    cam = site.frames[0]["camera"]
    assert feed.calibration.state(cam).collected == 1 and feed.calibration.frames == feed.cfg.registration.self_calibration_frames
    (xyz, centre, w, sight), (xyz3, centre3, _, _), (_, centre_pnp, _, _) = (
        clouds[s] for s in ("2dfm-ransac", "2dfm-ransac-sim3", "pnp"))
    # The frame's points beyond the AOI come as its sight points (counted with the cloud's for the JSON).
    assert feed.fed_points["2dfm-ransac"] == [(len(xyz), 0 if sight is None else len(sight))]
    assert w is None  # a sparse or pointmap cloud: every point weighs 1
    # On pnp's pose the camera centre is pnp's; the Sim3 alone lands elsewhere (by centimetres on this site).
    assert np.allclose(centre, centre_pnp, atol=1e-6)
    assert np.linalg.norm(centre3 - centre_pnp) > 1e-4
    assert len(xyz) > 1000 and len(xyz3) > 1000


def test_a_refused_frame_is_counted_with_its_camera_and_reason(sim_tiny, site, reference_tiny, tmp_path):
    import cv2

    bundle = ReferenceBundle.load(reference_tiny)
    feed = FrameSources(Path(sim_tiny), site, bundle, ["pnp"])
    dark = dict(site.frames[0], file=tmp_path / "dark.png")
    cv2.imwrite(str(dark["file"]), np.zeros((540, 960, 3), np.uint8))  # a night frame with the lights off
    assert feed.clouds(dark, 1_000_000.0) == {}
    assert feed.counts["pnp"] == {"rejected": 1}
    (why, n), = feed.rejected["pnp"].items()
    assert n == 1 and why.startswith(f"{dark['camera']}: ") and "dark" in why, why


def test_the_weights_free_source_is_densified_on_the_daemons_frame_path(sim_tiny, site, reference_tiny):
    bundle = ReferenceBundle.load(reference_tiny)
    feed = FrameSources(Path(sim_tiny), site, bundle, ["pnp", "pnp+densify"])
    cam = site.frames[0]["camera"]
    frames = [f for f in site.frames if f["camera"] == cam][:2]
    for i, frame in enumerate(frames):
        clouds = feed.clouds(frame, 1_000_000.0 + 600.0 * i)
    assert feed.counts["pnp+densify"].get("densified", 0) >= 1, feed.counts
    sparse, dense = clouds["pnp"], clouds["pnp+densify"]
    assert len(dense.xyz) > 10 * len(sparse.xyz)
    assert dense.weight is not None and len(dense.weight) == len(dense.xyz)
    # The camera's survey images are cached as the daemon's (CameraViews), best first.
    assert feed.views.names(cam)[0] in bundle.image_names
