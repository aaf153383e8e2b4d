"""The removed side's depth-noise band (edgeagent/sitemodel/changes.py, ``_standing``, ``_within_noise``): a removed
candidate within the band (the carve margin) of geometry that the frames show standing since the baseline is that
geometry's depth noise, not a removal; geometry that nothing has seen since (what was taken away and that no ray
has crossed since) or that one noisy frame hit shows nothing standing. Two tiny scenes (tests/sitemodel/scene.py),
with a wide band (carve margin 0.25 m + 3 % of the ~15 m range: about 0.7 m, as at 45 m with the default 1 %): a
wall taken down whose lower half no later ray crosses, and standing geometry that one camera's frames saw half a
metre off along its rays (a pointmap's depth error) before they saw it where it is."""

from __future__ import annotations

import numpy as np

from edgeagent.sitemodel import ChangeParams, SiteModel, SiteModelParams, extract_changes
from tests.sitemodel.scene import AOI, see

PARAMS = SiteModelParams(voxel_m=0.25, z_max=6.0, carve_margin_rel=0.03)
V = PARAMS.voxel_m
#: A block wall on the ground (the slab) beside a standing column, and two cameras ~15 m away.
COLUMN = (np.array([2.25, 1.9, 0.0]), np.array([2.75, 2.4, 3.0]))
WALL = (np.array([-2.25, 2.05, 0.0]), np.array([2.25, 2.2, 2.0]))
CAMS = (((np.array([-8.0, -12.0, 8.0]), np.array([0.0, 2.0, 1.0])), "a"),
        ((np.array([8.0, -12.0, 8.0]), np.array([0.0, 2.0, 1.0])), "b"))
#: Below this height no stage-1 ray crosses the wall's place (m).
HIDDEN_Z = 1.0


def _removed(changes):
    return [r for r in changes.regions if r.kind == "removed"]


def _not_through_the_lower_wall(camera, pts: np.ndarray, hidden_z: float = HIDDEN_Z) -> np.ndarray:
    """``pts`` less those whose ray from ``camera`` crosses the wall's plane inside the wall below ``hidden_z``: the
    pixels that found no depth there, so that no ray carves the wall's lower half (as rays to the slab stop the
    carve margin short of the lowest layers of a wall taken down)."""
    c = camera[0]
    y = 0.5 * (WALL[0][1] + WALL[1][1])
    s = (y - c[1]) / (pts[:, 1] - c[1])
    x = c[0] + s * (pts[:, 0] - c[0])
    z = c[2] + s * (pts[:, 2] - c[2])
    through = (s > 0) & (s < 1) & (x > WALL[0][0]) & (x < WALL[1][0]) & (z < hidden_z)
    return pts[~through]


def _wall_taken_down(hidden_z: float = HIDDEN_Z) -> tuple[SiteModel, float]:
    """The column and the wall seen by both cameras, then the column alone with no ray through the wall's place
    below ``hidden_z``; the model and a time between the two."""
    model = SiteModel.create(AOI, PARAMS)
    t = 0.0
    for i in range(5):
        for cam, name in CAMS:
            t += 1.0
            model.fuse(see(cam, [COLUMN, WALL], noise_m=0.02, seed=int(t)), cam[0], t, name, seed=i)
    between = t + 0.5
    for i in range(10):
        for cam, name in CAMS:
            t += 1.0
            pts = _not_through_the_lower_wall(cam, see(cam, [COLUMN], noise_m=0.02, seed=int(t)), hidden_z)
            model.fuse(pts, cam[0], t, name, seed=i)
    return model, between


def test_a_wall_taken_down_is_removed_down_to_the_part_no_ray_crossed_since():
    model, between = _wall_taken_down()
    removed = _removed(extract_changes(model, since=between))
    assert len(removed) == 1, [r.to_json() for r in removed]
    lo, hi = np.array(removed[0].bbox_min), np.array(removed[0].bbox_max)
    assert np.all(lo >= WALL[0] - V - 1e-9) and np.all(hi <= WALL[1] + V + 1e-9), removed[0]
    # Down to the lowest layer that rays crossed, right above the lower half, which is still occupied (nothing
    # crossed it) but which nothing has seen standing since either. Taking every occupied voxel for standing
    # geometry (the rule before) kept the region's core the band (0.7 m) above it: z from 1.125, 48 voxels.
    assert lo[2] <= HIDDEN_Z - V / 2 + 1e-9, removed[0]
    assert removed[0].voxels >= 0.9 * (4.0 / V) * (1.0 / V)  # the 16 x 4 voxels crossed up to the band of the column
    # The column beside it was seen again: the wall's voxels within the band of it are not reported.
    assert hi[0] <= COLUMN[0][0] - 0.5 + 1e-9, removed[0]


def test_a_remnant_nothing_saw_since_keeps_no_band_off_what_was_carved_above_it():
    # After it came down no ray crosses the wall below its top layer: every carved voxel is within one voxel of the
    # uncarved rest below, which is occupied but seen by nothing since. That rest is no unchanged geometry, so
    # its keep-out band does not hold the carved layer out of the change (as it did while every occupied baseline
    # voxel counted: nothing was reported).
    top = WALL[1][2] - V / 2  # a layer boundary: one layer of the grid crossed
    model, between = _wall_taken_down(hidden_z=top)
    removed = _removed(extract_changes(model, since=between))
    assert len(removed) == 1, [r.to_json() for r in removed]
    lo, hi = np.array(removed[0].bbox_min), np.array(removed[0].bbox_max)
    # The crossed layer and the one below it, which oblique rays clip inside the wall's thickness; no lower.
    assert lo[2] >= top - V - 1e-9 and hi[2] <= WALL[1][2] + V / 2 + 1e-9, removed[0]
    assert removed[0].voxels >= 8, removed[0]
    # The column beside it was seen again: its band still applies.
    assert hi[0] <= COLUMN[0][0] - 0.5 + 1e-9, removed[0]


def _offset(camera, boxes, shift_m: float, t: float) -> np.ndarray:
    """What ``camera`` sees of ``boxes`` with every depth ``shift_m`` longer (a pointmap's depth error along
    its rays; negative: nearer)."""
    pts = see(camera, boxes, noise_m=0.02, seed=int(t))
    d = pts - camera[0]
    return camera[0] + d * (1.0 + shift_m / np.linalg.norm(d, axis=1, keepdims=True))


def test_standing_geometry_one_camera_saw_off_along_its_rays_is_not_removed():
    # Camera a's stage-0 frames see the wall and the ground 0.5 m nearer and farther along its rays (alternate
    # frames: within the band), b and c see them where they are; then every camera sees them where they are.
    # b's and c's rays cross the layer a put over the ground and carve it: without the band that is removed (the
    # ground and the wall, seen again by every camera, stand).
    wall = (np.array([-1.0, 2.05, 0.0]), np.array([4.0, 2.2, 2.0]))
    cams = (((np.array([1.5, -12.0, 6.0]), np.array([1.5, 2.0, 1.0])), "a"),
            ((np.array([-11.0, -4.0, 7.0]), np.array([1.5, 2.0, 0.5])), "b"),
            ((np.array([1.5, 14.0, 6.0]), np.array([1.5, 2.0, 1.0])), "c"))
    model = SiteModel.create(AOI, PARAMS)
    t = 0.0
    for i in range(8):
        for cam, name in cams:
            t += 1.0
            shift = (0.5 if i % 2 else -0.5) if name == "a" else 0.0
            model.fuse(_offset(cam, [wall], shift, t), cam[0], t, name, seed=i)
    between = t + 0.5
    for i in range(10):
        for cam, name in cams:
            t += 1.0
            model.fuse(_offset(cam, [wall], 0.0, t), cam[0], t, name, seed=i)
    changes = extract_changes(model, since=between)
    assert not _removed(changes) and len(changes.removed_xyz) == 0, [r.to_json() for r in _removed(changes)]
    no_band = extract_changes(model, since=between, params=ChangeParams(removed_band_m=0.0, removed_band_rel=0.0))
    assert len(_removed(no_band)) >= 3, "the scene must hold the false removals the band is there for"
