"""What nothing holds up is no construction: a crane's load hanging in view (its cable too thin for any camera)
is neither added when it comes nor removed when it goes, while a box standing on the ground, or on another box,
is reported as before (docs/sitemodel.md "Moving and parked things")."""

from __future__ import annotations

import numpy as np

from edgeagent.sitemodel import ChangeParams, SiteModel, SiteModelParams, extract_changes
from edgeagent.sitemodel import changes as C
from tests.sitemodel.scene import AOI, BOX, CAM_A, CAM_B, see

#: A crane load: a 1.5 x 1.5 x 1 m box hanging 3.5 m above the ground.
LOAD = (np.array([-4.0, -2.0, 3.5]), np.array([-2.5, -0.5, 4.5]))
#: A box on top of the test box.
ON_TOP = (BOX[0] + [0.25, 0.25, 1.5], BOX[1] + [-0.25, -0.25, 1.0])


def _model(stages: list[list], frames: int = 4) -> tuple[SiteModel, list[float]]:
    """Both cameras see each stage's boxes ``frames`` times, 20 min apart; the times between the stages."""
    model = SiteModel.create(AOI, SiteModelParams(voxel_m=0.25, z_max=6.0))
    t, between = 0.0, []
    for boxes in stages:
        for i in range(frames):
            for cam, name in ((CAM_A, "a"), (CAM_B, "b")):
                t += 1200.0
                model.fuse(see(cam, boxes, noise_m=0.02, seed=int(t), size=(240, 180)), cam[0], t, name, seed=i)
        between.append(t + 0.5)
    return model, between


def _inside(xyz: np.ndarray, box: tuple[np.ndarray, np.ndarray], pad: float = 0.3) -> np.ndarray:
    return np.all((xyz >= box[0] - pad) & (xyz <= box[1] + pad), axis=1)


def test_a_hanging_load_is_neither_added_nor_removed_a_standing_box_is():
    model, (t0, _) = _model([[], [LOAD, BOX]])
    came = extract_changes(model, since=t0)
    added = [g for g in came.regions if g.kind == "added"]
    assert len(added) == 1 and not _inside(came.added_xyz, LOAD).any() and _inside(came.added_xyz, BOX).all()
    floating = [g for g in came.transient if g.kind == "floating"]
    assert len(floating) == 1 and floating[0].bbox_min[2] >= 3.0, floating
    # without the rule the load is added: the test above is the rule's
    off = extract_changes(model, since=t0, params=ChangeParams(support_gap_voxels=None))
    assert _inside(off.added_xyz, LOAD).sum() >= 10
    model, (t1, _, _) = _model([[LOAD, BOX], [], []])
    went = extract_changes(model, since=t1)
    assert not _inside(went.removed_xyz, LOAD).any() and _inside(went.removed_xyz, BOX).sum() >= 10
    assert [g.kind for g in went.transient] == ["floating"]
    off = extract_changes(model, since=t1, params=ChangeParams(support_gap_voxels=None))
    assert _inside(off.removed_xyz, LOAD).sum() >= 10


def test_a_box_on_a_box_is_held_up_by_it():
    model, (t0, _) = _model([[BOX], [BOX, ON_TOP]])
    ch = extract_changes(model, since=t0)
    assert _inside(ch.added_xyz, ON_TOP).sum() >= 10
    assert not [g for g in ch.transient if g.kind == "floating"]


def test_held_up_follows_solid_geometry_down_to_each_column_s_lowest_voxel():
    model, _ = _model([[LOAD, BOX]], frames=3)
    r = model.rows()
    solid = (r["logodds"] > 0) & (r["hits"] > 0)
    held = C.held_up(model, solid, 1)
    xyz = model.grid.centres(r["keys"])
    assert held[solid & _inside(xyz, BOX, 0.0)].all()
    assert not held[solid & _inside(xyz, LOAD, 0.0)].any()
    assert held[solid & (np.abs(xyz[:, 2]) < 0.2)].mean() > 0.99  # the ground
