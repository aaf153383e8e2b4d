"""The removed side's depth-noise band (edgeagent/sitemodel/changes.py, ``_in_line_noise``): a removed candidate is
the depth noise of geometry still standing only where that geometry lies along the line of a camera whose hits
made the candidate occupied, within the band (the carve margin). Two tiny scenes (tests/sitemodel/scene.py), with
a wide band (carve margin 0.25 m + 3 % of the ~15 m range: about 0.7 m, as at 45 m with the default 1 %): a wall
taken down between two columns on the slab, and standing geometry that one camera's frames saw half a metre off
along its rays (a pointmap's depth error) before they saw it where it is."""

from __future__ import annotations

import numpy as np

from edgeagent.sitemodel import ChangeParams, SiteModel, SiteModelParams, extract_changes
from tests.sitemodel.scene import AOI, see

PARAMS = SiteModelParams(voxel_m=0.25, z_max=6.0, carve_margin_rel=0.03)
V = PARAMS.voxel_m
#: A block wall between two standing columns, on the ground (the slab), and two cameras ~15 m away.
COLUMNS = [(np.array([-2.75, 0.0, 0.0]), np.array([-2.25, 0.5, 3.0])), (np.array([2.25, 0.0, 0.0]), np.array([2.75, 0.5, 3.0]))]
WALL = (np.array([-2.25, 0.05, 0.0]), np.array([2.25, 0.2, 2.0]))
CAMS = (((np.array([-8.0, -12.0, 8.0]), np.array([0.0, 0.0, 1.0])), "a"),
        ((np.array([8.0, -12.0, 8.0]), np.array([0.0, 0.0, 1.0])), "b"))


def _fuse(model: SiteModel, boxes, frames: int, t: float, cams=CAMS) -> float:
    for i in range(frames):
        for cam, name in cams:
            t += 1.0
            model.fuse(see(cam, boxes, noise_m=0.02, seed=int(t)), cam[0], t, name, seed=i)
    return t


def _removed(changes):
    return [r for r in changes.regions if r.kind == "removed"]


def test_a_wall_taken_down_between_columns_on_the_slab_is_removed_up_to_a_voxel_from_them():
    model = SiteModel.create(AOI, PARAMS)
    t = _fuse(model, [*COLUMNS, WALL], 5, 0.0)
    between = t + 0.5
    _fuse(model, COLUMNS, 10, t)
    removed = _removed(extract_changes(model, since=between))
    assert len(removed) == 1, [r.to_json() for r in removed]
    lo, hi = np.array(removed[0].bbox_min), np.array(removed[0].bbox_max)
    # Within the wall's bounds (one voxel of tolerance) ...
    assert np.all(lo >= WALL[0] - V - 1e-9) and np.all(hi <= WALL[1] + V + 1e-9), removed[0]
    # ... and all of it, up to one voxel from the columns and from the slab: they stand beside the wall and
    # under it, across the cameras' lines, so no hit of the wall can have been their depth noise. A band
    # around everything still standing, whatever the direction (the rule before), kept the region 0.7 m
    # (the band) off both: x from -1.75 to 1.75, z from 0.375.
    assert lo[0] <= WALL[0][0] + V + 1e-9 and hi[0] >= WALL[1][0] - V - 1e-9, removed[0]
    assert lo[2] <= WALL[0][2] + V / 2 + 1e-9, removed[0]  # the layer just above the ground's
    assert removed[0].voxels >= 0.8 * (4.5 / V) * (2.0 / V)  # 18 x 8 voxels of wall face


def _offset(camera, boxes, shift_m: float, t: float) -> np.ndarray:
    """What ``camera`` sees of ``boxes`` with every depth ``shift_m`` longer (a pointmap's depth error along
    its rays; negative: nearer)."""
    pts = see(camera, boxes, noise_m=0.02, seed=int(t))
    d = pts - camera[0]
    return camera[0] + d * (1.0 + shift_m / np.linalg.norm(d, axis=1, keepdims=True))


def test_standing_geometry_one_camera_saw_off_along_its_rays_is_not_removed():
    # Camera a's stage-0 frames see the wall and the ground 0.5 m nearer and farther along its rays (alternate
    # frames: within the band), b and c see them where they are; then every camera sees them where they are.
    # b's and c's rays cross the layer a put over the ground and carve it: without the band that is removed.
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
