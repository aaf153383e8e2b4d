"""The ground-truth cloud sampler on hand-built sites: coverage tiles, contact hiding, stages, PLY."""

from __future__ import annotations

import numpy as np
import pytest

from edgeagent.errors import SimError
from edgeagent.sim.cloud import TILE_M, Coverage, box_faces, read_ply, write_stage_clouds
from edgeagent.sim.scene import SITE_HALF, Box, Site


def _site() -> Site:
    """Ground, a 2 m cube on it (stage 0 on), a 1 m slab on the cube's top from stage 1 on."""
    g = 400.0
    return Site(
        (
            Box((-g, -g, -1.0), (g, g, 0.0), "ground", (1.0, 1.0, 1.0), "ground"),
            Box((0.0, 0.0, 0.0), (2.0, 2.0, 2.0), "concrete", (1.0, 1.0, 1.0), "cube"),
            Box((0.5, 0.5, 2.0), (1.5, 1.5, 2.2), "timber", (0.8, 0.6, 0.3), "slab", 1),
        ),
        ("one", "two"),
    )


def _grey(p, n, box, step):
    return np.full((len(p), 3), 100 + 50 * box[:, None], np.uint8)


def test_faces_of_the_ground_stop_at_the_hoarding():
    faces = box_faces(_site(), [0])
    ground = [f for f in faces if f.box == 0]
    assert len(ground) == 1 and ground[0].axis == 2 and ground[0].side == 1
    assert (ground[0].u1, ground[0].v1) == SITE_HALF
    # Stage 0 has no slab; stages 0 and 1 together have it.
    assert {f.box for f in faces} == {0, 1}
    assert {f.box for f in box_faces(_site(), [0, 1])} == {0, 1, 2}


def test_coverage_marks_the_tile_of_each_hit_and_ignores_hits_outside():
    site = _site()
    cov = Coverage(site, box_faces(site, [0]))
    top = next(i for i, f in enumerate(cov.faces) if f.box == 1 and f.axis == 2 and f.side == 1)
    ground = next(i for i, f in enumerate(cov.faces) if f.box == 0)
    cov.mark(
        np.array([[0.1, 0.1, 2.0], [60.0, 0.0, 0.0], [10.0, 10.0, 0.0]]),
        np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]),
        np.array([1, 0, 0]),
    )
    seen = cov.tiles(top, margin=0)
    assert seen.shape == (int(2 / TILE_M), int(2 / TILE_M)) and seen.sum() == 1 and seen[0, 0]
    # The ground hit at x = 60 m lies beyond the hoarding: only the one at (10, 10) counts.
    g = cov.tiles(ground, margin=0)
    assert g.sum() == 1
    assert cov.tiles(ground, margin=1).sum() == 9
    # A hit on a box absent from the stages covered (the slab, at stage 0) marks nothing.
    before = cov.seen_fraction()
    cov.mark(np.array([[1.0, 1.0, 2.2]]), np.array([[0.0, 0.0, 1.0]]), np.array([2]))
    assert cov.seen_fraction() == before


def _everything(cov: Coverage) -> None:
    for f in cov.faces:
        us, vs = f.grid(TILE_M / 2)
        uu, vv = np.meshgrid(us, vs, indexing="ij")
        p = np.zeros((uu.size, 3))
        p[:, f.axis], p[:, f.ua], p[:, f.va] = f.c, uu.ravel(), vv.ravel()
        cov.mark(p, np.broadcast_to(f.normal, p.shape), np.full(len(p), f.box))


def test_stage_clouds_hide_contacts_and_follow_the_stages(tmp_path):
    site = _site()
    cov = Coverage(site, box_faces(site, [0, 1]))
    _everything(cov)
    paths = {0: tmp_path / "c0.ply", 1: tmp_path / "c1.ply"}
    counts = write_stage_clouds(paths, site, cov, 0.05, _grey, workers=2, block=5000)
    clouds = {s: read_ply(p) for s, p in paths.items()}
    for s, (pts, nrm, _) in clouds.items():
        assert len(pts) == counts[s]
        np.testing.assert_allclose(np.abs(nrm).sum(axis=1), 1.0)
    p0, _, c0 = clouds[0]
    p1, _, c1 = clouds[1]
    # No ground under the cube, no cube bottom face (it sits on the ground).
    under = (p0[:, 0] > 0.01) & (p0[:, 0] < 1.99) & (p0[:, 1] > 0.01) & (p0[:, 1] < 1.99)
    assert not (under & (p0[:, 2] < 1.99)).any()
    # The slab exists at stage 1 only, and hides the cube's top under it there.
    slab0 = (c0[:, 0] == 200).sum()
    assert slab0 == 0 and (c1[:, 0] == 200).sum() > 0
    top = (np.abs(p1[:, 2] - 2.0) < 1e-6) & (c1[:, 0] == 150)
    assert not (top & (np.abs(p1[:, 0] - 1.0) < 0.49) & (np.abs(p1[:, 1] - 1.0) < 0.49)).any()
    # Sampled on a grid of at most the spacing: the cube's +x face (2 m x 2 m at 5 cm) has 40 x 40 samples.
    side = (c0[:, 0] == 150) & (np.abs(p0[:, 0] - 2.0) < 1e-6)
    assert side.sum() == 40 * 40
    # Deterministic, whatever the thread timing.
    again = {0: tmp_path / "d0.ply", 1: tmp_path / "d1.ply"}
    write_stage_clouds(again, site, cov, 0.05, _grey, workers=2, block=3000)
    assert again[0].read_bytes() == paths[0].read_bytes()


def test_only_covered_tiles_are_sampled(tmp_path):
    site = _site()
    cov = Coverage(site, box_faces(site, [0]))
    cov.mark(np.array([[10.1, 10.1, 0.0]]), np.array([[0.0, 0.0, 1.0]]), np.array([0]))
    counts = write_stage_clouds({0: tmp_path / "c.ply"}, site, cov, 0.05, _grey)
    pts, _, _ = read_ply(tmp_path / "c.ply")
    # The tile [10, 10.25]^2 and its 8 neighbours: a 0.75 m square of ground.
    assert counts[0] == len(pts) == (3 * 5) ** 2
    assert pts[:, :2].min() >= 9.75 and pts[:, :2].max() <= 10.5


def test_read_ply_names_the_file(tmp_path):
    bad = tmp_path / "x.ply"
    bad.write_bytes(b"not a ply")
    with pytest.raises(SimError, match="x.ply"):
        read_ply(bad)
